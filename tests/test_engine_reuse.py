"""The engine does not evaluate twice what one evaluation gives.

The outputs at the output instants come from the first step's own evaluation
of the model (one correction QP for both), not from a second output map.
These tests compare that with the output function evaluated on its own, and
count the QP call nodes in the compiled step.
"""

import casadi as ca
import numpy as np
import pytest

import formation_blocks as fb
from formation_blocks.engine.model import compile_model


def _calls(fcn: ca.Function, name: str) -> int:
    """Call nodes of a function named ``name`` in an SX or MX function."""
    count = 0
    for k in range(fcn.n_instructions()):
        if fcn.instruction_id(k) == ca.OP_CALL:
            node = fcn.instruction_MX(k) if fcn.is_a("MXFunction") else None
            called = node.which_function() if node is not None else None
            count += called is None or called.name() == name
    return count


def _separate_outputs(model, resp):
    """The outputs evaluated on their own at every instant (the former path)."""
    P = ca.DM(model.param_vector())
    out = model.block.output_p.map(resp.time.size)(resp.time, resp.states, resp.inputs, P)
    return np.asarray(out).reshape(model.noutputs, resp.time.size)


def test_thesis_outputs_reuse_the_step_qp_and_agree_exactly():
    """Correction on: the reported outputs equal the output function's, bit for bit."""
    sys_ = fb.formation_system(correction=True)
    model = compile_model(sys_)
    timepts = np.linspace(0.0, 4.0, 401)
    resp = fb.simulate(sys_, timepts)
    c_a = [k for k, label in enumerate(resp.output_labels) if label.startswith("c_a[")]
    assert np.any(resp.outputs[c_a] != 0), "the QP must act in this run for the test to mean much"
    np.testing.assert_array_equal(resp.outputs, _separate_outputs(model, resp))
    # the step with the outputs solves the QP once per stage, like the plain step
    tick = model._tick(0.01, "rk4")
    first = model._tick(0.01, "rk4", with_output=True)
    assert tick.is_a("SXFunction") and first.is_a("SXFunction")
    assert _calls(first, "reference_correction_p") == _calls(tick, "reference_correction_p") == 4


@pytest.mark.parametrize("every", [1, 10, 70])
def test_swarm_outputs_agree_with_the_output_function(every):
    """Several steps per output interval (unrolled, and the mapaccum past 64 steps)."""
    graph = fb.CommunicationGraph.erdos_renyi_tree(8, rng=3)
    diagram = fb.formation_diagram(shape=fb.grid(8), graph=graph, correction=True)
    model = compile_model(diagram)
    timepts = np.linspace(0.0, 2.1, 211 // every + 1) if every != 70 else np.linspace(0, 2.1, 4)
    resp = fb.simulate(diagram, timepts)
    np.testing.assert_array_equal(resp.outputs, _separate_outputs(model, resp))


def test_batch_outputs_agree_with_single_runs():
    sys_ = fb.formation_system(correction=True)
    model = compile_model(sys_)
    timepts = np.linspace(0.0, 2.0, 201)
    sets = [{"kp": 2.0}, {"kp": 3.5}]
    batch = model.simulate_batch(timepts, sets, initial_state=sys_.initial_state)
    for params, resp in zip(sets, batch, strict=True):
        alone = model.simulate(timepts, initial_state=sys_.initial_state, params=params)
        np.testing.assert_allclose(resp.states, alone.states, rtol=0, atol=1e-12)
        np.testing.assert_allclose(resp.outputs, alone.outputs, rtol=0, atol=1e-12)


def test_parameter_lookup_equals_python_controls_push():
    """The direct lookup gives the vector python-control's _update_params gives."""
    import dataclasses

    from formation_blocks.core.resolve import _lookup_params, resolve_params

    graph = fb.CommunicationGraph.erdos_renyi_tree(5, rng=2)
    diagram = fb.formation_diagram(shape=fb.grid(5), graph=graph, correction=True)
    model = compile_model(diagram, simd=False)
    vehicle = next(b for b in diagram.blocks if b.name.startswith("vehicle"))
    vehicle.params["k1x"] = 1.7  # an interconnect over its leaves
    vehicle.syslist[0].params["m"] = 0.47  # a leaf's own value, below the interconnect's
    diagram.params["kappa"] = 80.0  # the diagram over every block
    call = {"kp": 2.5, "r_rel_2": np.array([0.5, -1.0, 0.25])}  # call time over everything
    general = resolve_params(diagram, dataclasses.replace(model.block, compiled=False), call)
    fast = _lookup_params(diagram, model.block, call, {})
    np.testing.assert_array_equal(fast, general)
    assert np.any(fast != model.block.param_default)
    np.testing.assert_array_equal(model.param_vector(call), general)


def test_a_model_built_afresh_with_equal_content_reuses_every_build():
    """run_formation builds a new diagram each call: its structure is built once."""
    from formation_blocks.engine.codegen.cstep import step_stats
    from formation_blocks.engine.model import compile_stats

    fb.run_formation(duration=6.0, correction=True, warn=False)  # 600 steps: the C step tried
    before, written = compile_stats(), step_stats()["generated"]
    first = compile_model(fb.formation_diagram(correction=True))
    jac = first._cache["jac_x"]  # the step check's df/dx, built by the run above
    again = compile_model(fb.formation_diagram(correction=True))
    run = fb.run_formation(duration=6.0, correction=True, warn=False, params={"kp": 2.0})
    assert compile_stats() == before  # nothing composed, no step built
    assert step_stats()["generated"] == written  # no C source written again for a key
    assert again._cache["jac_x"] is jac  # no Jacobian built again
    assert first._cache is again._cache and first.system is not again.system
    assert run.metrics["J_total"] > 0
    renamed = fb.formation_diagram(correction=True)
    renamed.name = f"renamed_{id(renamed)}"  # the name is part of the content: a new build
    changed = compile_model(renamed)
    assert changed._cache is not first._cache
    assert compile_stats()["models"] == before["models"] + 1


class _Opaque:
    __slots__ = ("k",)  # no __dict__: its content cannot be read, so it is never reused

    def __init__(self, k):
        self.k = k


def test_an_environment_that_cannot_be_read_is_built_at_every_call_and_stays_right():
    import control as ct

    from formation_blocks.engine.model import compile_stats

    gain = _Opaque(1.0)
    sys_ = ct.nlsys(lambda t, x, u, p: -gain.k * x + u, None, states=1, inputs=1, outputs=1)
    T = np.linspace(0, 4, 41)
    fb.simulate(sys_, T, 1.0)
    gain.k = 4.0
    before = compile_stats()["models"]
    resp = fb.simulate(sys_, T, 1.0)
    assert compile_stats()["models"] == before + 1
    ref = ct.input_output_response(sys_, T, 1.0, solve_ivp_kwargs={"rtol": 1e-10, "atol": 1e-12})
    np.testing.assert_allclose(resp.outputs, ref.outputs, atol=1e-6)


def test_callbacks_of_equal_code_read_each_objects_own_params():
    """An untraceable function evaluates the very object it belongs to: two systems of
    equal code and different params never share a build."""
    import control as ct

    def update(t, x, u, params):
        return np.array([-float(params["a"]) * x[0] + u[0]])  # float(): not traced

    T = np.linspace(0, 3, 31)
    one = ct.nlsys(update, None, states=1, inputs=1, outputs=1, params={"a": 1.0}, name="s")
    two = ct.nlsys(update, None, states=1, inputs=1, outputs=1, params={"a": 3.0}, name="s")
    for sys_ in (one, two, one):
        with _nothing():
            resp = fb.simulate(sys_, T, 1.0)
        ref = ct.input_output_response(sys_, T, 1.0, solve_ivp_kwargs={"rtol": 1e-10})
        np.testing.assert_allclose(resp.outputs, ref.outputs, atol=1e-5)


def _nothing():
    import contextlib
    import warnings

    stack = contextlib.ExitStack()
    stack.enter_context(warnings.catch_warnings())
    warnings.simplefilter("ignore")
    return stack
