"""The compiled step (formation_blocks.engine.codegen.cstep): the thesis interval as C, QP inside.

Real gcc, real DAQP (the library CasADi ships), real cache. The cache tests use a private
folder each (FORMATION_BLOCKS_CACHE) and a fresh process to load a damaged library, since a
process never unloads a library it has loaded.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import textwrap
import warnings

import casadi as ca
import numpy as np
import pytest

import formation_blocks as fb
from formation_blocks.engine.codegen import cstep as _cstep
from formation_blocks.engine.codegen import simd as _simd
from formation_blocks.engine.model import CSTEP_MIN_STEPS, compile_model
from formation_blocks.run import measure_run

pytestmark = pytest.mark.skipif(
    shutil.which("gcc") is None or os.name != "posix", reason="needs a C compiler (gcc)"
)
TIMEPTS = np.linspace(0.0, 12.0, 1201)  # the thesis run: 1200 RK4 steps of 10 ms


def _interval(model, timepts=TIMEPTS) -> ca.Function:
    return model._time_grid(timepts, None, "rk4")[1].fun


@pytest.fixture(scope="module")
def thesis():
    """The thesis run (correction on), compiled and interpreted, and their metrics."""
    with warnings.catch_warnings():
        warnings.simplefilter("error", _cstep.CompiledStepWarning)
        out = {}
        for simd in (True, False):
            diagram = fb.formation_diagram(correction=True)
            model = compile_model(diagram, simd=simd)
            x0 = diagram.info["initial_state"]
            resp = model.simulate(TIMEPTS, initial_state=x0)
            metrics, _ = measure_run(resp, diagram, False)
            out[simd] = (model, resp, metrics, diagram)
    return out


def test_the_thesis_interval_is_compiled(thesis):
    model = thesis[True][0]
    fun = _interval(model)
    assert fun.class_name() == "External" and fun.name().startswith(_simd.PREFIX)
    assert _interval(thesis[False][0]).class_name() == "SXFunction"
    classes = {g.class_name() for g in _interval(thesis[False][0]).find_functions()}
    assert "DaqpInterface" in classes  # the QP really is inside what was compiled


def test_compiled_run_is_the_interpreted_one_bit_for_bit(thesis):
    (_, fast, m_fast, _), (_, slow, m_slow, _) = thesis[True], thesis[False]
    np.testing.assert_array_equal(fast.states, slow.states)
    np.testing.assert_array_equal(fast.outputs, slow.outputs)
    assert m_fast["J_total"] == m_slow["J_total"]
    assert m_fast["J_total"] == pytest.approx(79.65, abs=0.005)  # the thesis number, correction on
    c_a = [k for k, s in enumerate(fast.output_labels) if s.startswith("c_a[")]
    assert np.count_nonzero(fast.outputs[c_a]) > 100  # the QP was active on this run


def test_the_step_check_uses_the_jacobian_compiled_with_the_step(thesis):
    (fast, _, _, diagram), slow = thesis[True], thesis[False][0]
    jac = fast._state_jacobian()
    assert jac.class_name() == "External"  # built with the step (simd=True)
    assert slow._state_jacobian().class_name() == "SXFunction"
    x0, u0 = diagram.info["initial_state"], np.zeros(fast.ninputs)
    for params in ({}, {"kp": 80.0, "h3": 2.0}):
        P = fast.param_vector(params)
        want = slow._state_jacobian()(0.0, x0, u0, P)
        got = jac(0.0, x0, u0, P)
        assert got.sparsity() == want.sparsity()
        np.testing.assert_array_equal(np.asarray(got.nonzeros()), np.asarray(want.nonzeros()))
    # and both refuse the same step: the thesis's fastest mode is -100 1/s, RK4's limit 0.0279 s
    for model in (fast, slow):
        model.check_step(TIMEPTS, initial_state=x0, dt=0.02)
        with pytest.raises(fb.SimulationError, match=r"eigenvalue -100\+0j .* 0\.0279 s"):
            model.check_step(TIMEPTS, initial_state=x0, dt=0.03)


def test_a_parameter_change_does_not_recompile(thesis):
    (model, base, _, _), (slow_model, *_rest) = thesis[True], thesis[False]
    x0 = thesis[True][3].info["initial_state"]
    before = _cstep.step_stats()
    fun = _interval(model)
    params = {"kp": 80.0, "h3": 2.0}
    fast = model.simulate(TIMEPTS, initial_state=x0, params=params)
    assert _interval(model) is fun
    assert _cstep.step_stats() == before  # nothing generated, built or loaded again
    assert np.abs(fast.states - base.states).max() > 1e-3  # the values were used
    slow = slow_model.simulate(TIMEPTS, initial_state=x0, params=params)
    np.testing.assert_array_equal(fast.states, slow.states)


def test_batches_use_the_compiled_interval(thesis):
    model, _, _, diagram = thesis[True]
    P = np.column_stack([model.param_vector({"kp": kp}) for kp in (60.0, 140.0)])
    x0 = diagram.info["initial_state"]
    runs = model.simulate_batch(TIMEPTS, P, initial_state=x0)
    assert _interval(model).class_name() == "External"
    slow = thesis[False][0].simulate(TIMEPTS, initial_state=x0, params=P[:, 1])
    np.testing.assert_array_equal(runs[1].states, slow.states)


def test_short_runs_stay_interpreted(thesis):
    model = thesis[True][0]
    short = np.linspace(0.0, 1.0, 101)
    assert 100 < CSTEP_MIN_STEPS
    assert _interval(model, short).class_name() == "SXFunction"


def _random_params(model, rng) -> np.ndarray:
    """Random limits and slack weight, positive QP weights (the hard QP needs them; the
    parameter rules reject any other)."""
    P = rng.uniform(-0.5, 0.5, model.nparams)
    names = [name for spec in model.block.param_spec for name, n in spec for _ in range(n)]
    assert len(names) == P.size
    weights = [k for k, name in enumerate(names) if name in ("h1", "h2", "h3", "h4", "h5", "h6")]
    assert len(weights) == 6
    P[weights] = np.abs(P[weights]) + 0.1
    return P


def test_a_failed_qp_gives_the_plugins_answer_not_an_error(thesis):
    # random limits give corridors that nothing fits (the QP without slack is infeasible)
    # and a negative slack weight (the slacked QP is unbounded): DAQP fails in both. CasADi's
    # C for a conic would fail the whole call; the plugin (error_on_fail=False) returns its
    # iterate.
    fast, slow = _interval(thesis[True][0]), _interval(thesis[False][0])
    rng = np.random.default_rng(20161)
    args = [rng.uniform(-0.5, 0.5, (slow.size1_in(i), slow.size2_in(i))) for i in range(4)]
    args.append(_random_params(thesis[False][0], rng).reshape(-1, 1))
    source = _cstep._source(slow)
    assert source.count("error_on_fail = false: the last iterate") == 2  # both QPs patched
    assert _cstep._FAIL_ON_QP not in source
    for got, want in zip(fast.call(args), slow.call(args)):
        np.testing.assert_array_equal(np.asarray(got), np.asarray(want))


# --- the cache and the fallbacks: a small model with the QP (Figure 4.7), own folder ---

CHILD = textwrap.dedent(
    """
    import logging, sys, warnings
    import numpy as np
    logging.basicConfig(level=logging.INFO, format="INFO %(message)s")
    from formation_blocks.engine.codegen import cstep as _cstep
    from formation_blocks.engine.model import compile_model
    warnings.simplefilter("always")
    from formation_blocks.blocks.reference import reference_controller_structure
    sys_ = reference_controller_structure()
    model = compile_model(sys_, simd=True)
    t = np.linspace(0, 6, 601)
    u = np.vstack([np.full((3, t.size), 1.5), np.full((3, t.size), -1.5)])
    resp = model.simulate(t, u)
    fun = model._time_grid(t, None, "rk4")[1].fun
    np.save(sys.argv[1], resp.states)
    print(fun.class_name(), _cstep.step_stats())
    """
)


def _child(tmp_path, cache, tag: str, env: dict | None = None) -> tuple[str, np.ndarray]:
    full = {**os.environ, _simd.CACHE_ENV: str(cache), **(env or {})}
    out = tmp_path / f"{tag}.npy"
    done = subprocess.run(
        [sys.executable, "-c", CHILD, str(out)],
        env=full,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert done.returncode == 0, done.stderr
    return done.stdout + done.stderr, np.load(out)


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    """The small model run once compiled (own cache) and once interpreted."""
    tmp = tmp_path_factory.mktemp("cstep")
    cache = tmp / "cache"
    text, states = _child(tmp, cache, "compiled")
    assert "External" in text and "'loaded': 2" in text, text  # the step and its Jacobian
    _, interpreted = _child(tmp, cache, "interpreted", {"FORMATION_BLOCKS_SIMD": "0"})
    return tmp, cache, states, interpreted


@pytest.mark.slow  # fresh processes compiling the small model (the fixture)
def test_small_model_agrees_and_the_cache_holds_its_private_libraries(small):
    tmp, cache, states, interpreted = small
    np.testing.assert_array_equal(states, interpreted)
    entries = _simd.cache_entries(cache)
    assert [e["verified"] for e in entries] == [True, True]  # the step, the step check's df/dx
    for entry in entries:
        command = entry["record"]["command"]
        assert any(c.endswith("libdaqpstat.a") for c in command)  # DAQP linked in, not loaded
        assert "-ffp-contract=off" in command
    assert all(p.stat().st_mode & 0o077 == 0 for p in [cache, *cache.iterdir()])


@pytest.mark.slow  # fresh processes compiling the small model (the fixture)
def test_tampered_library_is_refused_and_rebuilt(small):
    tmp, cache, states, _ = small
    libs = [cache / f"{entry['name']}.so" for entry in _simd.cache_entries(cache)]
    tampered = []
    for lib in libs:
        good = lib.read_bytes()
        marker = b"fb_batch_"  # patch code, keep the size: only the SHA record can tell
        bad = bytearray(good)
        at = good.rindex(marker)
        bad[at : at + len(marker)] = b"XX_batch_"
        lib.write_bytes(bytes(bad))
        tampered.append(bytes(bad))
    text, again = _child(tmp, cache, "tampered")
    assert "External" in text and "'loaded': 2" in text, text
    np.testing.assert_array_equal(again, states)
    for lib, bad in zip(libs, tampered):
        assert lib.read_bytes() != bad  # rebuilt, and its record matches it
    assert [e["verified"] for e in _simd.cache_entries(cache)] == [True, True]


@pytest.mark.slow  # fresh processes compiling the small model (the fixture)
def test_no_compiler_falls_back_and_says_what_it_did(small, tmp_path):
    _, _, states, _ = small
    empty = tmp_path / "bin"
    empty.mkdir()
    env = {"PATH": str(empty), "CC": ""}
    text, got = _child(tmp_path, tmp_path / "cache", "nocc", env)
    assert "Warning" not in text, text  # no compiler is a normal set-up, not a problem
    assert text.count(f"INFO {_cstep.NO_COMPILER}") == 1, text  # one line per process
    # the step; its Jacobian is compiled only beside a compiled step, so it is not tried
    assert "SXFunction" in text and "'fallbacks': 1" in text
    np.testing.assert_array_equal(got, states)
    assert not (tmp_path / "cache").exists()  # nothing was built


@pytest.mark.slow  # fresh processes compiling the small model (the fixture)
def test_a_broken_compiler_falls_back_with_its_reason(small, tmp_path):
    _, _, states, _ = small
    text, got = _child(tmp_path, tmp_path / "cache", "badcc", {"CC": "/nonexistent/gcc"})
    assert "compiled step not used (C compiler '/nonexistent/gcc' not found)" in text, text
    np.testing.assert_array_equal(got, states)


def test_a_step_too_large_for_the_compiler_stays_interpreted():
    # the MPC governor's plan data alone is 110 000 instructions: gcc takes minutes on it
    diagram = fb.formation_diagram(correction="mpc")
    model = compile_model(diagram, simd=True)
    before = _cstep.step_stats()
    fun = _interval(model)
    assert fun.class_name() == "SXFunction"
    assert _cstep._size(fun) > _cstep.MAX_INSTRUCTIONS > 7500  # the thesis step fits
    assert _cstep.step_stats() == before  # not even generated


@pytest.mark.slow  # builds the step library with gcc in a fresh cache
def test_by_default_the_step_is_loaded_when_built_before_and_built_once_the_model_is_hot(
    tmp_path, monkeypatch
):
    """A fresh cache: no gcc for a few runs (CI, a study of a few runs per structure); the
    library once the model has integrated CSTEP_BUILD_STEPS steps; a new model of the same
    kind then loads it at once. The numbers are the same on every path."""
    from formation_blocks.blocks.reference import reference_controller_structure
    from formation_blocks.engine import model as engine

    monkeypatch.setenv(_simd.CACHE_ENV, str(tmp_path / "cache"))
    monkeypatch.setattr(engine, "CSTEP_BUILD_STEPS", 3 * 600)  # three calls of 600 steps
    t = np.linspace(0, 6, 601)
    u = np.vstack([np.full((3, t.size), 1.5), np.full((3, t.size), -1.5)])
    model = compile_model(reference_controller_structure())
    kinds, states = [], []

    def used(m):  # the interval functions the calls so far chose, by mode
        return {k[-1]: f.class_name() for k, f in m._cache.items()
                if isinstance(k, tuple) and k[0] == "interval" and k[-1]}  # fmt: skip

    for _ in range(3):
        states.append(model.simulate(t, u).states)
        kinds.append(used(model))
    assert kinds[:2] == [{"load": "SXFunction"}] * 2  # nothing built before: interpreted
    assert kinds[2] == {"load": "SXFunction", "build": "External"}  # 1800 steps: built
    assert model._state_jacobian().class_name() == "External"  # and the step check's df/dx
    assert len(_simd.cache_entries(tmp_path / "cache")) == 2
    checked = compile_model(reference_controller_structure(name="checked"))
    for _ in range(4):  # the step check of a sweep runs no steps: nothing counted or built
        checked.check_step(t, inputs=u)
    assert used(checked) == {} and "cstep_steps" not in checked._cache
    same = compile_model(reference_controller_structure())  # equal content: the same build
    assert same._cache is model._cache
    engine.clear_models()  # as in a new process: the library on disk is all there is
    again = compile_model(reference_controller_structure())  # a new model, nothing counted
    states.append(again.simulate(t, u).states)
    assert used(again) == {"load": "External"}  # the library built above, loaded
    for other in states[1:]:
        np.testing.assert_array_equal(other, states[0])
