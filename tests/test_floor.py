"""The C floor of the benchmark agrees with the engine: what makes its ratios honest.

``analysis/floor/formation_floor.c`` retypes the equations of the blocks in
plain C. Built here with the real system compiler and run as its own process,
its RK4 trajectories must match ``fb.simulate`` on the same diagram (no QP:
correction off) to rounding: any equation typed differently, a wrong sign, a
missing clip or a different step would show up as a difference far above it.
"""

import numpy as np
import pytest

import formation_blocks as fb
from formation_blocks.analysis import cfloor
from formation_blocks.blocks.trajectory import FunctionTrajectory

TOL = 1e-9  # [m, rad, m/s, ...]: the two agree to ~1e-13; a wrong term differs by > 1e-3


@pytest.fixture(scope="module")
def floor(tmp_path_factory):
    if cfloor.compiler() is None:
        pytest.skip("no C compiler on this machine: the floor cannot be built")
    return cfloor.build(tmp_path_factory.mktemp("floor"))


def _zeta(resp):
    return resp.outputs[[resp.output_labels.index(f"zeta[{k}]") for k in range(6)]]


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
    out = bench.floor_benchmark(tmp_path, thesis, repeat=1)
    assert out["available"] and out["flags"] == " ".join(cfloor.FLAGS)
    assert out["thesis_no_correction_max_state_difference"] < TOL
    assert thesis["engine_over_floor"] == pytest.approx(0.05 / out["thesis_floor_cpu_s"])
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
