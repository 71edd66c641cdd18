"""The C floor: a hand-written C implementation of the framework, built and run here.

``floor/formation_floor.c`` (shipped with this package) integrates the
formation of Figure 4.3 with ideal links and without the correction QP: the
quadrotor (3.29)-(3.34), the cascaded PD (3.35)-(3.60) with the clipping of
ERRATA C3, the reference consensus with ideal links (4.4)-(4.5), the
maximum-distance consensus (4.6), the reference PD (4.16) and the
piecewise-constant trajectory (5.5)-(5.10), with RK4 at a fixed step. It is
what the arithmetic of the model costs when nothing else is paid for;
``formation-blocks bench`` reports the engine's times beside it, measured in
the same run, and ``tests/test_floor.py`` checks that its trajectories agree
with :func:`formation_blocks.simulate` (which is what makes the floor honest).

``floor/formation_floor_simd.c`` is the same floor with its vehicle loop in
structure-of-arrays form, vectorised by the compiler with glibc's vector sine
and cosine (``build(tmpdir, "simd")``): the floor a vectorising engine is
measured against.

Typical use::

    exe = build(tmpdir)                       # needs a C compiler
    case = floor_case(diagram)                # the diagram's own constants
    result = run(exe, case, steps=1200, every=10)
    states = result.states_in(diagram)        # the engine's state order
"""

from __future__ import annotations

import json
import os
import re
import shlex
import shutil
import subprocess
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np
import scipy.sparse as sp

__all__ = [
    "FLAGS",
    "SIMD_FLAGS",
    "FloorUnavailable",
    "FloorCase",
    "FloorResult",
    "compiler",
    "build",
    "floor_case",
    "run",
]

FLAGS = ("-O3", "-march=native", "-std=c11")
"""Compiler flags of the floor: optimised for this CPU, strict IEEE (no -ffast-math)."""

SIMD_FLAGS = (*FLAGS, "-fopenmp-simd", "-fno-builtin-sin", "-fno-builtin-cos")
"""Flags of the vectorised floor: the scalar ones, ``#pragma omp simd``, and sin/cos as calls.

Still no -ffast-math. Without ``-fno-builtin-sin/cos`` GCC merges each sin/cos
pair into a scalar ``sincos`` before it vectorises, and the loop stays scalar.
``-std=c11`` keeps ``-ffp-contract=off``: no fused multiply-adds in either floor,
so the two differ only where the vector sine and cosine do.
"""

SOURCE = "formation_floor.c"
SIMD_SOURCE = "formation_floor_simd.c"
VARIANTS = {  # variant: (source, flags, extra libraries)
    "scalar": (SOURCE, FLAGS, ()),
    "simd": (SIMD_SOURCE, SIMD_FLAGS, ("-lmvec",)),
}
VEHICLE_STATES = 18  # 12 quadrotor + 6 consensus states per vehicle, the C layout
_QUAD = ("x", "y", "z", "phi", "theta", "psi", "xdot", "ydot", "zdot")
_QUAD += ("phidot", "thetadot", "psidot")


class FloorUnavailable(RuntimeError):
    """No C compiler, or the floor did not build."""


def source_path(name: str = SOURCE) -> Path:
    """Where a floor's C source (``formation_floor.c`` by default) is installed."""
    return Path(str(resources.files("formation_blocks.analysis") / "floor" / name))


def compiler() -> list[str] | None:
    """The system C compiler (``$CC``, else ``cc``, ``gcc``, ``clang``), or None."""
    env = os.environ.get("CC")
    if env:
        cmd = shlex.split(env)
        if cmd and shutil.which(cmd[0]):
            return cmd
    for name in ("cc", "gcc", "clang"):
        path = shutil.which(name)
        if path:
            return [path]
    return None


def build(workdir, variant: str = "scalar", source=None) -> dict:
    """Compile a floor into ``workdir``.

    Parameters
    ----------
    workdir : path-like
        Where the executable is written.
    variant : {"scalar", "simd"}
        ``"scalar"``: ``formation_floor.c`` with :data:`FLAGS`. ``"simd"``:
        ``formation_floor_simd.c`` (the vehicle loop in structure-of-arrays
        form under ``#pragma omp simd``) with :data:`SIMD_FLAGS`, linked with
        glibc's vector maths (libmvec) where it exists.
    source : path-like, optional
        Another C file reading and writing the same files (a second
        implementation to check the floor against); built with the variant's
        flags.

    Returns
    -------
    dict
        ``{"exe", "compiler", "flags", "variant", "vector_calls"}``;
        ``vector_calls`` lists the libmvec entry points (``_ZGV...``) the
        executable calls, empty when the loop was not vectorised.

    Raises
    ------
    FloorUnavailable
        If there is no C compiler or it rejects the source (stderr quoted).
    ValueError
        For an unknown variant.
    """
    if variant not in VARIANTS:
        raise ValueError(f"variant must be one of {sorted(VARIANTS)}, got {variant!r}")
    cc = compiler()
    if cc is None:
        raise FloorUnavailable("no C compiler found (set CC, or install gcc or clang)")
    name, flags, libs = VARIANTS[variant]
    src = source_path(name) if source is None else Path(source)
    exe = Path(workdir) / src.stem
    errors = ""
    attempts = [(flags, libs), (tuple(f for f in flags if not f.startswith("-march")), libs)]
    if libs:  # no libmvec (not glibc): without -fopenmp-simd the loop stays scalar
        attempts.append((tuple(f for f in attempts[1][0] if f != "-fopenmp-simd"), ()))
    for flags_now, libs_now in attempts:
        cmd = [*cc, *flags_now, str(src), "-o", str(exe), *libs_now, "-lm"]
        done = subprocess.run(cmd, capture_output=True, text=True, check=False)
        if done.returncode == 0:
            version = subprocess.run(
                [*cc, "--version"], capture_output=True, text=True, check=False
            ).stdout.splitlines()
            return {
                "exe": str(exe),
                "compiler": version[0] if version else cc[0],
                "flags": " ".join(flags_now),
                "variant": variant,
                "vector_calls": sorted(
                    {m.decode() for m in re.findall(rb"_ZGV\w+", exe.read_bytes())}
                ),
            }
        errors = done.stderr.strip()
    raise FloorUnavailable(f"the C floor did not build with {cc[0]}: {errors[-2000:]}")


@dataclass(frozen=True)
class FloorCase:
    """Everything the floor reads: the constants of one formation diagram."""

    n: int
    numbers: tuple  # the scalars, in the order formation_floor.c reads them
    trajectory: tuple  # xi0 (6), xi_dot0 (6), then (component, t_start, t_end, value) rows
    r_rel: np.ndarray  # (n, 3)
    w_vl: np.ndarray  # (n,)
    weights: sp.csr_matrix  # w_ij = a_ij / eta_i

    @property
    def nstates(self) -> int:
        return 12 + VEHICLE_STATES * self.n


def floor_case(diagram, trajectory=None) -> FloorCase:
    """The floor's input for a formation diagram with ideal links.

    Parameters
    ----------
    diagram : Diagram
        From :func:`formation_blocks.formation_diagram` with ``links="ideal"``
        and the thesis vehicle; the correction setting is ignored (the floor
        has no QP).
    trajectory : PiecewiseConstantTrajectory, optional
        The trajectory the diagram was built with (the thesis trajectory by
        default; the diagram does not record it).

    Raises
    ------
    ValueError
        For networked links or a trajectory that is not piecewise constant.
    """
    from formation_blocks.blocks.trajectory import THESIS_TRAJECTORY, PiecewiseConstantTrajectory

    info = diagram.info
    if info.get("links") != "ideal":
        raise ValueError(
            f"the C floor models ideal links only; this diagram has links={info.get('links')!r}"
        )
    trajectory = THESIS_TRAJECTORY if trajectory is None else trajectory
    if not isinstance(trajectory, PiecewiseConstantTrajectory):
        raise ValueError(
            "the C floor evaluates piecewise-constant trajectories only, got "
            f"{type(trajectory).__name__}"
        )
    q, g, c = info["vehicle"], info["gains"], info["controller"]
    numbers = (
        q.m, q.g, q.k_aer_x, q.k_aer_y, q.k_aer_z, q.theta_max, q.phi_max, q.ft_max,
        g.k1z, g.k2z, g.k1psi, g.k2psi, g.k1theta, g.k2theta, g.k1phi, g.k2phi,
        g.k1x, g.k2x, g.k1y, g.k2y, c.kp, c.kd, info["kappa"],
    )  # fmt: skip
    rows = [tuple(trajectory.xi0), tuple(trajectory.xi_dot0)]
    rows += [(s.component, s.t_start, s.t_end, s.value) for s in trajectory.segments]
    graph = info["graph"]
    adjacency = graph.sparse_adjacency
    weights = sp.csr_matrix(sp.diags(1.0 / graph.eta) @ adjacency)  # w_ij = a_ij / eta_i
    weights.sort_indices()
    return FloorCase(
        n=int(info["n"]),
        numbers=tuple(float(v) for v in numbers),
        trajectory=tuple(rows),
        r_rel=np.asarray(info["shape"], dtype=float).reshape(-1, 3),
        w_vl=np.asarray(graph.vl_links / graph.eta, dtype=float),
        weights=weights,
    )


@dataclass
class FloorResult:
    """One run of the floor."""

    cpu_s: float
    """Best CPU time of one simulation over the repeats [s]."""
    wall_s: float
    """Best wall time [s]."""
    repeats: int
    rhs_per_run: int
    states: np.ndarray
    """(nstates, nout) in the floor's layout (see ``formation_floor.c``)."""
    zeta: np.ndarray
    """(6, nout): the maximum-distance consensus (4.6) at the output instants."""

    def state_index(self, diagram) -> np.ndarray:
        """For each of the diagram's state labels, its row in :attr:`states`."""
        return _engine_order(diagram.state_labels)

    def states_in(self, diagram) -> np.ndarray:
        """The floor's states in the engine's order (``diagram.state_labels``)."""
        return self.states[self.state_index(diagram)]


_LABEL = re.compile(
    r"^(?:reference_controller_(?P<ref>xi_c|dxi_c)\[(?P<rk>\d)\]"
    r"|vehicle(?P<vi>\d+)_quadrotor_(?P<qs>\w+)"
    r"|consensus(?P<ci>\d+)_xi\[(?P<ck>\d)\])$"
)


def _engine_order(labels) -> np.ndarray:
    quad = {s: k for k, s in enumerate(_QUAD)}
    index = np.empty(len(labels), dtype=int)
    for row, label in enumerate(labels):
        m = _LABEL.match(label)
        if m is None or (m["qs"] is not None and m["qs"] not in quad):
            raise ValueError(f"the C floor has no state {label!r}: thesis vehicles only")
        if m["ref"] is not None:
            index[row] = (0 if m["ref"] == "xi_c" else 6) + int(m["rk"])
        elif m["vi"] is not None:
            index[row] = 12 + VEHICLE_STATES * (int(m["vi"]) - 1) + quad[m["qs"]]
        else:
            index[row] = 12 + VEHICLE_STATES * (int(m["ci"]) - 1) + 12 + int(m["ck"])
    return index


def _write_input(path: Path, case: FloorCase, dt, steps, every, repeats, seconds) -> None:
    W = case.weights
    parts = [
        " ".join(repr(v) for v in case.numbers),
        f"{dt!r} {steps} {every} {repeats} {seconds!r}",
        " ".join(repr(float(v)) for v in case.trajectory[0]),
        " ".join(repr(float(v)) for v in case.trajectory[1]),
        str(len(case.trajectory) - 2),
    ]
    parts += [f"{int(k)} {t0!r} {t1!r} {a!r}" for k, t0, t1, a in case.trajectory[2:]]
    parts.append(f"{case.n} {W.nnz}")
    for array, fmt in (
        (case.r_rel.reshape(-1), "%.17g"),
        (case.w_vl, "%.17g"),
        (W.indptr, "%d"),
        (W.indices, "%d"),
        (W.data, "%.17g"),
    ):
        parts.append(" ".join(fmt % v for v in array))
    path.write_text("\n".join(parts) + "\n")


def run(
    built: dict,
    case: FloorCase,
    *,
    dt: float = 0.01,
    steps: int = 1200,
    every: int = 1,
    repeats: int = 3,
    min_seconds: float = 0.2,
    workdir=None,
) -> FloorResult:
    """Run the floor: ``steps`` RK4 steps of ``dt``, states kept every ``every`` steps.

    The whole simulation is repeated at least ``repeats`` times and until
    ``min_seconds`` of wall time have passed; the best CPU time is reported
    (``CLOCK_PROCESS_CPUTIME_ID``, so load from other processes does not count).
    """
    if steps < 1 or every < 1 or steps % every:
        raise ValueError(f"steps = {steps} must be a positive multiple of every = {every}")
    workdir = Path(built["exe"]).parent if workdir is None else Path(workdir)
    inp, out = workdir / f"floor_{case.n}.in", workdir / f"floor_{case.n}.out"
    _write_input(inp, case, float(dt), int(steps), int(every), int(repeats), float(min_seconds))
    done = subprocess.run(
        [built["exe"], str(inp), str(out)], capture_output=True, text=True, check=False
    )
    if done.returncode != 0:
        raise FloorUnavailable(f"the C floor failed: {done.stderr.strip()}")
    report = json.loads(done.stdout.strip().splitlines()[-1])
    nout = steps // every + 1
    data = np.fromfile(out, dtype=float).reshape(nout, case.nstates + 6).T
    inp.unlink(missing_ok=True)
    out.unlink(missing_ok=True)
    return FloorResult(
        cpu_s=float(report["cpu_s"]),
        wall_s=float(report["wall_s"]),
        repeats=int(report["repeats"]),
        rhs_per_run=int(report["rhs_per_run"]),
        states=data[: case.nstates],
        zeta=data[case.nstates :],
    )
