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
