"""diagram.sparse_wiring: the sparse maps are python-control's own, spec for spec."""

import control as ct
import numpy as np
import pytest

import formation_blocks as fb
from formation_blocks.core.diagram import Diagram, sparse_wiring


def _static(name, inputs, outputs):
    return ct.nlsys(None, lambda t, x, u, params: np.zeros(len(outputs)), inputs=inputs,
                    outputs=outputs, name=name)  # fmt: skip


def _mixed_diagram():
    """Plain, negated, tuple-with-gain and summed specs, a list in inplist and outlist."""
    a = _static("a", ["u[0]", "u[1]"], ["y[0]", "y[1]"])
    b = _static("b", ["v", "w"], ["z"])
    return Diagram(
        blocks=[a, b],
        connections=[
            ["b.v", "a.y[0]", "-a.y[1]"],
            ["b.w", ("a", "y[1]", 2.5)],
            ["a.u[1]", "b.z"],
        ],  # fmt: skip
        inplist=[["a.u[0]", "b.w"], "b.v"],
        inputs=["r", "s"],
        outlist=[["a.y[0]", ("b", "z", -0.5)], "a.y[1]"],
        outputs=["o", "p"],
        name="mixed",
    )


@pytest.mark.parametrize("make", [_mixed_diagram, lambda: fb.formation_diagram(correction=True)])
def test_sparse_wiring_is_interconnects_maps(make):
    diagram = make()
    sys = diagram.interconnect()
    connect, input_map, output_map = sparse_wiring(diagram)
    np.testing.assert_array_equal(connect.toarray(), sys.connect_map)
    np.testing.assert_array_equal(input_map.toarray(), sys.input_map)
    np.testing.assert_array_equal(output_map.toarray(), sys.output_map)
    assert connect.nnz > 0 and output_map.nnz > 0


@pytest.mark.parametrize(
    "spec, message",
    [("c.v", "no block named 'c'"), ("b.q", "block 'b' has no input 'q'"),
     (("b", "v", 1.0, 2), "cannot read signal spec")],
)  # fmt: skip
def test_a_bad_spec_is_named(spec, message):
    diagram = _mixed_diagram()
    diagram.connections.append([spec, "a.y[0]"])
    with pytest.raises(ValueError, match=message):
        sparse_wiring(diagram)
