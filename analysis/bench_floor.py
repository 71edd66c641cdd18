"""The C floor of the benchmarks: the engine beside hand-written C of the same equations.

:func:`floor_benchmark` builds ``analysis/floor/formation_floor.c`` (and its vectorised
twin) with the system C compiler and times them on the thesis run; :func:`_floor_beside`
runs them on a swarm point's own diagram; :func:`floor_targets` and
:func:`format_floor_report` set the measured ratios beside the targets. Part of
``formation-blocks bench`` (:mod:`formation_blocks.analysis.bench`).
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

__all__ = ["floor_benchmark", "floor_targets", "format_floor_report", "TARGETS"]


def floor_benchmark(workdir, thesis: dict | None = None, repeat: int = 3, qp: bool = True) -> dict:
    """Build the C floors and time them on the thesis run (n = 6, 1201 output points).

    The scalar and the vectorised floor run interleaved, ``repeat`` times
    each; the engine runs ``repeat`` times on the same run without correction
    (the floors have no QP). Checks that the trajectories agree and, given
    the thesis item's result, adds ``floor_cpu_s``, ``engine_over_floor``
    and ``engine_over_simd_floor`` to it. Returns ``{"available": False,
    "reason": ...}`` without a C compiler; the vectorised keys are absent if
    only the scalar floor builds.
    ``qp``: also the QP floor of the run with correction
    (:func:`qp_floor_benchmark`).
    """
    import formation_blocks as fb

    from . import cfloor

    try:
        built = cfloor.build(workdir)
    except cfloor.FloorUnavailable as err:
        return {"available": False, "reason": str(err)}
    try:
        simd = cfloor.build(workdir, "simd")
    except cfloor.FloorUnavailable:
        simd = None
    timepts = np.linspace(0.0, 12.0, 1201)
    diagram = fb.formation_diagram(correction=False)
    case = cfloor.floor_case(diagram)
    runs = {"scalar": [], "simd": []}
    for _ in range(repeat):  # the two floors interleaved, so load hits both alike
        for key, exe in (("scalar", built), ("simd", simd)):
            if exe is not None:
                runs[key].append(cfloor.run(exe, case, steps=1200, every=1, repeats=5))
    floor = min(runs["scalar"], key=lambda r: r.cpu_s)
    x0 = diagram.info["initial_state"]
    fb.simulate(diagram, timepts, initial_state=x0)  # compile and warm up
    cpus = []
    for _ in range(repeat):
        cpu = time.process_time()
        resp = fb.simulate(diagram, timepts, initial_state=x0)
        cpus.append(time.process_time() - cpu)
    diff = float(np.abs(floor.states_in(diagram) - resp.states).max())
    out = {
        "available": True,
        "exe": built["exe"],
        "compiler": built["compiler"],
        "flags": built["flags"],
        "thesis_floor_cpu_s": floor.cpu_s,
        "thesis_floor_wall_s": floor.wall_s,
        "thesis_floor_repeats": floor.repeats,
        "thesis_no_correction_engine_cpu_s": min(cpus),
        "thesis_no_correction_over_floor": min(cpus) / floor.cpu_s,
        "thesis_no_correction_max_state_difference": diff,
    }
    if runs["simd"]:
        vec = min(runs["simd"], key=lambda r: r.cpu_s)
        out.update(
            simd_flags=simd["flags"],
            simd_vector_calls=simd["vector_calls"],
            thesis_simd_floor_cpu_s=vec.cpu_s,
            thesis_no_correction_over_simd_floor=min(cpus) / vec.cpu_s,
            thesis_simd_max_state_difference_vs_floor=float(
                np.abs(vec.states - floor.states).max()
            ),
        )
    if thesis is not None and "engine_cpu_s" in thesis:
        thesis["floor_cpu_s"] = floor.cpu_s
        thesis["engine_over_floor"] = thesis["engine_cpu_s"] / floor.cpu_s
        if runs["simd"]:
            thesis["engine_over_simd_floor"] = (
                thesis["engine_cpu_s"] / out["thesis_simd_floor_cpu_s"]
            )
    if qp:  # the QP floor of the run with correction
        out.update(qp_floor_benchmark(workdir, repeat=repeat))
    return out


def qp_floor_benchmark(workdir, repeat: int = 3) -> dict:
    """The thesis run with correction against its QP floor (:mod:`~formation_blocks.analysis.qpfloor`).

    ``fb.simulate`` with the compiled step loaded (built first if need be, as a warm
    cache has it) and the floor's chained C intervals, interleaved ``repeat`` times,
    CPU; their trajectories must agree (``qp_floor_max_state_difference``, 0 when
    the floor is the engine's step bit for bit). ``{"qp_floor_available": False,
    "qp_floor_reason": ...}`` without a compiler or CasADi's DAQP.
    """
    import formation_blocks as fb
    from formation_blocks.engine.model import compile_model

    from . import qpfloor

    timepts = np.linspace(0.0, 12.0, 1201)
    diagram = fb.formation_diagram(correction=True)
    x0 = diagram.info["initial_state"]
    try:
        built = qpfloor.build(Path(workdir) / "qp_floor", diagram, timepts)
    except qpfloor.QPFloorUnavailable as err:
        return {"qp_floor_available": False, "qp_floor_reason": str(err)}
    compile_model(diagram, simd=True).simulate(timepts, initial_state=x0)  # the step's library
    fb.simulate(diagram, timepts, initial_state=x0)
    floors, engine = [], []
    for _ in range(repeat):
        floors.append(qpfloor.run(built, diagram, timepts, x0, repeats=5))
        cpu = time.process_time()
        resp = fb.simulate(diagram, timepts, initial_state=x0)
        engine.append(time.process_time() - cpu)
    floor = min(floors, key=lambda r: r.cpu_s)
    return {
        "qp_floor_available": True,
        "qp_floor_flags": built["flags"],
        "thesis_qp_floor_cpu_s": floor.cpu_s,
        "thesis_correction_simulate_cpu_s": min(engine),
        "thesis_simulate_over_qp_floor": min(engine) / floor.cpu_s,
        "qp_floor_max_state_difference": float(np.abs(floor.states - resp.states).max()),
        "target_simulate_over_qp_floor": 2.0,
    }


def _floor_beside(exe: str, diagram, resp, engine_cpu: float, steps: int, nout: int) -> dict:
    """The floors on a swarm point's own diagram, with the same step and output instants.

    The vectorised floor, when :func:`floor_benchmark` built it beside ``exe``,
    runs interleaved with the scalar one.
    """
    from . import cfloor

    case = cfloor.floor_case(diagram)
    builds = {"floor": {"exe": exe}}
    simd = Path(exe).with_name(Path(cfloor.SIMD_SOURCE).stem)
    if simd.exists():
        builds["simd_floor"] = {"exe": str(simd)}
    runs = {key: [] for key in builds}
    for _ in range(2):  # interleaved; in each process the best of 2 (the first touches pages)
        for key, built in builds.items():
            runs[key].append(cfloor.run(built, case, steps=steps, every=steps // nout, repeats=2))
    floor = min(runs["floor"], key=lambda r: r.cpu_s)
    c_a = [k for k, label in enumerate(resp.output_labels) if label.startswith("c_a[")]
    out = {
        "floor_cpu_s": floor.cpu_s,
        "floor_wall_s": floor.wall_s,
        "simulate_over_floor": engine_cpu / floor.cpu_s,
        # equal to rounding while the QP stays inactive (c_a = 0 exactly, the floor's model)
        "qp_active": bool(np.any(resp.outputs[c_a] != 0)),
        "max_state_difference_vs_floor": float(
            np.abs(floor.states_in(diagram) - resp.states).max()
        ),
    }
    if runs.get("simd_floor"):
        vec = min(runs["simd_floor"], key=lambda r: r.cpu_s)
        out.update(
            simd_floor_cpu_s=vec.cpu_s,
            simulate_over_simd_floor=engine_cpu / vec.cpu_s,
            simd_max_state_difference_vs_floor=float(np.abs(vec.states - floor.states).max()),
        )
    return out


TARGETS = {  # (what, limit)
    "thesis_engine_over_floor": ("thesis run (n = 6, correction) CPU / floor", 30.0),
    "thesis_simulate_over_qp_floor": (
        "thesis fb.simulate (n = 6, correction, warm cache) CPU / QP floor",
        2.0,
    ),
    "n1000_simulate_over_floor": ("n = 1000 simulate CPU / floor", 3.0),
    "n3000_simulate_over_floor": ("n = 3000 simulate CPU / floor", 3.5),
    "exponent_1000_3000": ("simulate CPU exponent, n = 1000 -> 3000", 1.1),
    "n1000_setup_cpu_s": ("n = 1000 build + compile + integrator, CPU [s]", 1.0),
    "n3000_setup_cpu_s": ("n = 3000 build + compile + integrator, CPU [s]", 3.0),
    "n3000_peak_rss_mib": ("n = 3000 peak RSS [MiB]", 1024.0),
}


def floor_targets(result: dict) -> dict:
    """Each target beside what this run measured (absent when not measured)."""
    good = {p["n"]: p for p in result.get("swarm", []) if "error" not in p}
    measured = {}
    if "engine_over_floor" in result.get("thesis", {}):
        measured["thesis_engine_over_floor"] = result["thesis"]["engine_over_floor"]
    if result.get("floor", {}).get("qp_floor_available"):
        measured["thesis_simulate_over_qp_floor"] = result["floor"][
            "thesis_simulate_over_qp_floor"
        ]
    for n in (1000, 3000):
        if n in good:
            p = good[n]
            if "simulate_over_floor" in p:
                measured[f"n{n}_simulate_over_floor"] = p["simulate_over_floor"]
            measured[f"n{n}_setup_cpu_s"] = p["setup_cpu_s"]
            if n == 3000:
                measured["n3000_peak_rss_mib"] = p["peak_rss_mib"]
    if 1000 in good and 3000 in good:
        ratio = good[3000]["simulate_cpu_s"] / good[1000]["simulate_cpu_s"]
        measured["exponent_1000_3000"] = float(np.log(ratio) / np.log(3.0))
        if "floor_cpu_s" in good[1000] and "floor_cpu_s" in good[3000]:
            floor_ratio = good[3000]["floor_cpu_s"] / good[1000]["floor_cpu_s"]
            result.setdefault("floor", {})["exponent_1000_3000"] = float(
                np.log(floor_ratio) / np.log(3.0)
            )
    return {
        key: {"what": what, "target": limit, "measured": measured[key],
              "met": bool(measured[key] <= limit)}
        for key, (what, limit) in TARGETS.items()
        if key in measured
    }  # fmt: skip


def format_floor_report(result: dict) -> str:
    """The engine beside the C floor, and the targets, as markdown."""
    floor = result.get("floor", {})
    if not floor.get("available"):
        return f"C floor: not measured ({floor.get('reason', 'no C compiler')})."
    t = result["thesis"]
    lines = [
        f"C floor (`analysis/floor/formation_floor.c`, ideal links, no QP, RK4 at the engine's "
        f"step), {floor['compiler']} `{floor['flags']}`; CPU times, same run:",
        "",
        "| run | engine CPU [s] | C floor CPU [s] | engine / floor | state difference |",
        "|---|---|---|---|---|",
        f"| thesis n = 6, correction | {t['engine_cpu_s']:.4f} | "
        f"{floor['thesis_floor_cpu_s']:.5f} | {t['engine_over_floor']:.0f}x | (QP active) |",
        f"| thesis n = 6, no correction | {floor['thesis_no_correction_engine_cpu_s']:.4f} | "
        f"{floor['thesis_floor_cpu_s']:.5f} | {floor['thesis_no_correction_over_floor']:.0f}x | "
        f"{floor['thesis_no_correction_max_state_difference']:.1e} |",
    ]
    if "thesis_simd_floor_cpu_s" in floor:
        vec = floor["thesis_simd_floor_cpu_s"]
        lines += [
            f"| thesis n = 6, correction, vectorised floor | {t['engine_cpu_s']:.4f} | "
            f"{vec:.5f} | {t['engine_over_simd_floor']:.0f}x | (QP active) |",
            f"| thesis n = 6, no correction, vectorised floor | "
            f"{floor['thesis_no_correction_engine_cpu_s']:.4f} | {vec:.5f} | "
            f"{floor['thesis_no_correction_over_simd_floor']:.0f}x | "
            f"{floor['thesis_simd_max_state_difference_vs_floor']:.1e} vs scalar floor |",
        ]
    for p in result["swarm"]:
        if "floor_cpu_s" not in p:
            continue
        diff = p["max_state_difference_vs_floor"]
        note = f"{diff:.1e}" + (" (QP active)" if p["qp_active"] else "")
        lines.append(
            f"| swarm n = {p['n']}, correction | {p['simulate_cpu_s']:.3f} | "
            f"{p['floor_cpu_s']:.4f} | {p['simulate_over_floor']:.1f}x | {note} |"
        )
        if "simd_floor_cpu_s" in p:
            lines.append(
                f"| swarm n = {p['n']}, correction, vectorised floor | "
                f"{p['simulate_cpu_s']:.3f} | {p['simd_floor_cpu_s']:.4f} | "
                f"{p['simulate_over_simd_floor']:.1f}x | "
                f"{p['simd_max_state_difference_vs_floor']:.1e} vs scalar floor |"
            )
    if "thesis_simd_floor_cpu_s" in floor:
        calls = ", ".join(floor["simd_vector_calls"]) or "none: the loop stayed scalar"
        lines += [
            "",
            f"Vectorised floor (`analysis/floor/formation_floor_simd.c`, `{floor['simd_flags']}`, "
            f"vector calls: {calls}): {floor['thesis_floor_cpu_s'] / vec:.2f}x faster than the "
            "scalar floor on the thesis run, same run.",
        ]
    if floor.get("qp_floor_available"):
        lines += [
            "",
            f"QP floor (`analysis/qpfloor.py`: the engine's own output interval, correction "
            f"QPs through DAQP's C library, chained in one C loop, `{floor['qp_floor_flags']}`): "
            f"thesis n = 6 with correction, fb.simulate {floor['thesis_correction_simulate_cpu_s']:.4f} s "
            f"CPU against {floor['thesis_qp_floor_cpu_s']:.4f} s, "
            f"{floor['thesis_simulate_over_qp_floor']:.2f}x (target <= "
            f"{floor['target_simulate_over_qp_floor']:g}); state difference "
            f"{floor['qp_floor_max_state_difference']:.1e}.",
        ]
    elif "qp_floor_reason" in floor:
        lines += ["", f"QP floor: not measured ({floor['qp_floor_reason']})."]
    if "exponent_1000_3000" in floor:
        lines += ["", f"Floor exponent n = 1000 -> 3000: {floor['exponent_1000_3000']:.2f}."]
    if result.get("targets"):
        lines += ["", "| target | limit | measured | met |", "|---|---|---|---|"]
        for v in result["targets"].values():
            lines.append(
                f"| {v['what']} | {v['target']:g} | {v['measured']:.3g} | "
                f"{'yes' if v['met'] else 'no'} |"
            )
    return "\n".join(lines)
