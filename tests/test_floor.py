"""The C floor of the benchmark agrees with the engine: what makes its ratios honest.

``analysis/floor/formation_floor.c`` retypes the equations of the blocks in
plain C. Built here with the real system compiler and run as its own process,
its RK4 trajectories must match ``fb.simulate`` on the same diagram (no QP:
correction off) to rounding: any equation typed differently, a wrong sign, a
missing clip or a different step would show up as a difference far above it.
"""

import dataclasses
import shlex
from pathlib import Path

import numpy as np
import pytest

import formation_blocks as fb
from formation_blocks.analysis import cfloor
from formation_blocks.blocks.trajectory import FunctionTrajectory

TOL = 1e-9  # [m, rad, m/s, ...]: the two agree to ~1e-13; a wrong term differs by > 1e-3
# Two C implementations of the same equations, same step, same libm: they differ
# by the order of rounding only. Absolute, in the states' own units: the largest
# state of these runs is about 25 (m), so 1e-12 is some 200 ulp of it, and the
# two were measured 4e-14 (thesis) to 2e-13 (n = 1000) apart.
C_TOL = 1e-12
INDEPENDENT = Path(__file__).parent / "floor" / "independent_floor.c"


@pytest.fixture(scope="module")
def floor(tmp_path_factory):
    if cfloor.compiler() is None:
        pytest.skip("no C compiler on this machine: the floor cannot be built")
    return cfloor.build(tmp_path_factory.mktemp("floor"))


def _zeta(resp):
    return resp.outputs[[resp.output_labels.index(f"zeta[{k}]") for k in range(6)]]


@pytest.fixture(scope="module")
def independent(floor, tmp_path_factory):
    return cfloor.build(tmp_path_factory.mktemp("independent"), source=INDEPENDENT)


@pytest.fixture(scope="module")
def simd(floor, tmp_path_factory):
    return cfloor.build(tmp_path_factory.mktemp("simd"), "simd")


def _cases():
    thesis = cfloor.floor_case(fb.formation_diagram(correction=False))
    graph = fb.CommunicationGraph.erdos_renyi_tree(23, rng=5)
    swarm = cfloor.floor_case(
        fb.formation_diagram(shape=fb.grid(23), graph=graph, correction=False, kappa=50.0)
    )  # an odd size: the vectorised loop's remainder runs too
    return {"thesis, 12 s": (thesis, 1200, 10), "random swarm n = 23, 3 s": (swarm, 300, 10)}


def _side_by_side(built, case, steps, every):
    return [cfloor.run(b, case, steps=steps, every=every, repeats=3, min_seconds=0) for b in built]


def test_floor_equals_an_independent_implementation(floor, independent):
    """The bench's floor against a second C implementation written from the thesis."""
    for name, (case, steps, every) in _cases().items():
        ours, theirs = _side_by_side([floor, independent], case, steps, every)
        assert np.ptp(ours.states, axis=1).max() > 1.0  # the run moves
        diff = np.abs(ours.states - theirs.states).max()
        print(
            f"{name}: floor {1e3 * ours.cpu_s:.2f} ms CPU, independent "
            f"{1e3 * theirs.cpu_s:.2f} ms CPU, max state difference {diff:.1e}"
        )
        assert diff < C_TOL
        np.testing.assert_allclose(ours.zeta, theirs.zeta, rtol=0, atol=C_TOL)


def test_the_independent_comparison_can_fail(floor, independent):
    """A gain 10 % off in one of the two: far outside the tolerance."""
    case, steps, every = _cases()["thesis, 12 s"]
    numbers = list(case.numbers)
    numbers[17] *= 1.1  # k2x, in the order formation_floor.c reads them
    other = dataclasses.replace(case, numbers=tuple(numbers))
    ours, theirs = _side_by_side([floor, independent], case, steps, every)
    _, changed = _side_by_side([floor, independent], other, steps, every)
    assert np.abs(ours.states - changed.states).max() > 1e3 * C_TOL
    assert np.abs(theirs.states - changed.states).max() > 1e3 * C_TOL


def test_vectorised_floor_agrees_with_the_scalar_floor(floor, simd):
    """The same equations with glibc's vector sine and cosine: rounding apart."""
    import platform

    if platform.machine() == "x86_64" and platform.libc_ver()[0] == "glibc":
        assert any(s.startswith("_ZGV") and "sin" in s for s in simd["vector_calls"])
    for name, (case, steps, every) in _cases().items():
        scalar, vector = _side_by_side([floor, simd], case, steps, every)
        diff = np.abs(scalar.states - vector.states).max()
        print(
            f"{name}: scalar floor {1e3 * scalar.cpu_s:.2f} ms CPU, vectorised "
            f"{1e3 * vector.cpu_s:.2f} ms CPU ({', '.join(simd['vector_calls'])}), "
            f"max state difference {diff:.1e}"
        )
        # libmvec's sin/cos are within 4 ulp of the scalar ones: measured 5e-14
        # (thesis) and 2e-13 (n = 1000) after 1200 steps
        assert diff < C_TOL
        np.testing.assert_allclose(scalar.zeta, vector.zeta, rtol=0, atol=C_TOL)


def test_vectorised_floor_builds_without_libmvec(floor, tmp_path, monkeypatch):
    """A C library without vector maths: the same floor, scalar, and it says so."""
    wrapper = tmp_path / "cc-no-libmvec"
    wrapper.write_text(
        '#!/bin/sh\nfor a in "$@"; do [ "$a" = -lmvec ] && exit 1; done\n'
        f'exec {shlex.join(cfloor.compiler())} "$@"\n'
    )
    wrapper.chmod(0o755)
    monkeypatch.setenv("CC", str(wrapper))
    built = cfloor.build(tmp_path, "simd")
    assert built["vector_calls"] == [] and "-fopenmp-simd" not in built["flags"]
    case, steps, every = _cases()["random swarm n = 23, 3 s"]
    scalar, fallback = _side_by_side([floor, built], case, steps, every)
    assert np.abs(scalar.states - fallback.states).max() < C_TOL


def test_build_refuses_an_unknown_variant(tmp_path):
    with pytest.raises(ValueError, match="variant must be one of"):
        cfloor.build(tmp_path, "avx9")


def test_floor_matches_the_engine_on_the_thesis_run(floor):
    diagram = fb.formation_diagram(correction=False)
    timepts = np.linspace(0.0, 12.0, 1201)
    resp = fb.simulate(diagram, timepts, initial_state=diagram.info["initial_state"])
    result = cfloor.run(floor, cfloor.floor_case(diagram), steps=1200, every=1, repeats=1)
    assert result.rhs_per_run == 4 * 1200
    states = result.states_in(diagram)
    assert states.shape == resp.states.shape
    # the run really moves: 3 m climb, a quarter turn of alpha and back
    assert np.ptp(resp.states, axis=1).max() > 3.0
    np.testing.assert_allclose(states, resp.states, rtol=0, atol=TOL)
    np.testing.assert_allclose(result.zeta, _zeta(resp), rtol=0, atol=TOL)
    assert result.cpu_s > 0 and result.repeats >= 1


@pytest.mark.parametrize("simd", [False, True])
@pytest.mark.slow  # over 10 s
def test_floor_matches_the_engine_on_a_random_swarm(floor, simd):
    n = 40  # above the engine's SIMD batch size, so simd=True runs its vectorised kernels
    graph = fb.CommunicationGraph.erdos_renyi_tree(n, rng=3)
    diagram = fb.formation_diagram(shape=fb.grid(n), graph=graph, correction=False, kappa=50.0)
    timepts = np.linspace(0.0, 6.0, 61)
    resp = fb.simulate(diagram, timepts, simd=simd, initial_state=diagram.info["initial_state"])
    result = cfloor.run(floor, cfloor.floor_case(diagram), steps=600, every=10, repeats=1)
    np.testing.assert_allclose(result.states_in(diagram), resp.states, rtol=0, atol=TOL)
    np.testing.assert_allclose(result.zeta, _zeta(resp), rtol=0, atol=TOL)


def test_floor_differs_when_a_constant_differs(floor):
    """The comparison can fail: another gain gives another trajectory."""
    base = fb.formation_diagram(correction=False)
    other = fb.formation_diagram(correction=False, gains=fb.VehicleGains(k2x=1.1))
    resp = fb.simulate(base, np.linspace(0.0, 12.0, 121), initial_state=base.info["initial_state"])
    result = cfloor.run(floor, cfloor.floor_case(other), steps=1200, every=10, repeats=1)
    assert np.abs(result.states_in(base) - resp.states).max() > 1e-4


def test_floor_refuses_what_it_does_not_model():
    with pytest.raises(ValueError, match="ideal links only"):
        cfloor.floor_case(fb.formation_diagram(links="networked", correction=False))
    diagram = fb.formation_diagram(correction=False)
    with pytest.raises(ValueError, match="piecewise-constant"):
        cfloor.floor_case(diagram, trajectory=FunctionTrajectory(_still))
    with pytest.raises(ValueError, match="multiple of every"):
        cfloor.run({"exe": "unused"}, cfloor.floor_case(diagram), steps=100, every=7)


def _still(t):
    return np.zeros(6), np.zeros(6), np.zeros(6)


def test_bench_reports_the_engine_beside_the_floor(floor, tmp_path):
    from formation_blocks.analysis import bench

    thesis = {"engine_cpu_s": 0.05}
    out = bench.floor_benchmark(tmp_path, thesis, repeat=1, qp=False)
    assert out["available"] and out["flags"] == " ".join(cfloor.FLAGS)
    assert out["thesis_no_correction_max_state_difference"] < TOL
    assert thesis["engine_over_floor"] == pytest.approx(0.05 / out["thesis_floor_cpu_s"])
    # both floors, measured in the same call, and the report states both ratios
    vec = out["thesis_simd_floor_cpu_s"]
    assert thesis["engine_over_simd_floor"] == pytest.approx(0.05 / vec)
    assert out["thesis_simd_max_state_difference_vs_floor"] < C_TOL
    report = bench.format_floor_report({"floor": out, "thesis": thesis, "swarm": []})
    assert f"{0.05 / vec:.0f}x" in report and "vectorised floor" in report
    # a swarm point runs both floors on its own diagram
    graph = fb.CommunicationGraph.erdos_renyi_tree(9, rng=2)
    swarm = fb.formation_diagram(shape=fb.grid(9), graph=graph, correction=False)
    resp = fb.simulate(swarm, np.linspace(0.0, 1.0, 11), initial_state=swarm.info["initial_state"])
    point = bench._floor_beside(out["exe"], swarm, resp, 1.0, steps=100, nout=10)
    assert point["max_state_difference_vs_floor"] < TOL
    assert point["simd_max_state_difference_vs_floor"] < C_TOL
    assert point["simulate_over_simd_floor"] == pytest.approx(1.0 / point["simd_floor_cpu_s"])
    result = {
        "thesis": thesis,
        "swarm": [
            {"n": 1000, "simulate_cpu_s": 1.0, "floor_cpu_s": 0.5, "simulate_over_floor": 2.0,
             "setup_cpu_s": 1.5, "peak_rss_mib": 600.0},
            {"n": 3000, "simulate_cpu_s": 3.0 * 3.0**0.05, "floor_cpu_s": 1.5,
             "simulate_over_floor": 4.0, "setup_cpu_s": 2.0, "peak_rss_mib": 900.0},
        ],
    }  # fmt: skip
    targets = bench.floor_targets(result)
    assert targets["n1000_simulate_over_floor"]["met"]
    assert not targets["n3000_simulate_over_floor"]["met"]
    assert targets["exponent_1000_3000"]["measured"] == pytest.approx(1.05)
    assert not targets["n1000_setup_cpu_s"]["met"] and targets["n3000_setup_cpu_s"]["met"]
    assert result["floor"]["exponent_1000_3000"] == pytest.approx(1.0)


@pytest.mark.slow  # compiles the QP floor and runs it beside the engine: a bench run
def test_the_qp_floor_is_the_engines_step_in_a_c_loop(tmp_path):
    """The QP floor chains the engine's own output interval (correction QPs through DAQP's
    C library) in C: the trajectory and the outputs are fb.simulate's bit for bit, and
    its time is the chained intervals' alone."""
    from formation_blocks.analysis import qpfloor

    diagram = fb.formation_diagram(correction=True)
    timepts = np.linspace(0.0, 1.5, 151)  # the QP acts from the start of the manoeuvre
    try:
        built = qpfloor.build(tmp_path, diagram, timepts)
    except qpfloor.QPFloorUnavailable as err:
        pytest.skip(str(err))
    result = qpfloor.run(built, diagram, timepts, repeats=2)
    resp = fb.simulate(diagram, timepts, initial_state=diagram.info["initial_state"], simd=False)
    c_a = [k for k, label in enumerate(resp.output_labels) if label.startswith("c_a[")]
    assert np.any(resp.outputs[c_a] != 0)  # the correction acted: the QP is in the loop
    assert np.array_equal(result.states, resp.states)
    assert np.array_equal(result.outputs, resp.outputs[:, :-1])
    assert result.cpu_s > 0
    moved = qpfloor.run(built, diagram, timepts, diagram.info["initial_state"] + 0.01, repeats=1)
    assert not np.array_equal(moved.states, result.states)  # it follows its start
