"""Block-diagram drawing: the thesis figures, grouped labels, stacked families, bad input."""

import control as ct
import matplotlib
import numpy as np
import pytest

import formation_blocks as fb
from formation_blocks.analysis.diagrams import plain_feedback_example
from formation_blocks.blocks.reference import reference_controller_structure
from formation_blocks.viz.diagram_view import (
    BlockDiagramFigure,
    block_diagram,
    compact_signals,
    signal_label,
)

matplotlib.use("Agg")


def _texts(fig) -> list[str]:
    return [t.get_text() for ax in fig.axes for t in ax.texts]


def _boxes(fig) -> list[str]:
    """Names of the drawn boxes (each box patch carries ``gid="block:<name>"``)."""
    return [
        p.get_gid()[6:]
        for ax in fig.axes
        for p in ax.patches
        if (p.get_gid() or "").startswith("block:")
    ]


def _ss(inputs, outputs, name, states=1):
    ni, no = len(inputs), len(outputs)
    return ct.ss(
        -np.eye(states),
        np.ones((states, ni)),
        np.ones((no, states)),
        np.zeros((no, ni)),
        inputs=inputs,
        outputs=outputs,
        name=name,
    )


@pytest.fixture(scope="module")
def systems():
    return {
        "fig3_4": fb.closed_loop_vehicle(),
        "fig4_3": fb.formation_system(),
        "fig4_7": reference_controller_structure(),
        "plain": plain_feedback_example(),
    }


@pytest.mark.parametrize("key", ["fig3_4", "fig4_3", "fig4_7", "plain"])
def test_one_box_per_subsystem_with_its_name(systems, key):
    sys = systems[key]
    fig = block_diagram(sys, collapse=False, wrap_names=False)
    assert isinstance(fig, BlockDiagramFigure)
    names = [s.name for s in sys.syslist]
    assert sorted(_boxes(fig)) == sorted(names)
    texts = _texts(fig)
    for name in names:
        assert name in texts


def test_wrapped_names_keep_every_character(systems):
    fig = block_diagram(systems["fig3_4"])  # long names on two lines
    texts = _texts(fig)
    assert "position_" in texts and "controller" in texts
    assert sorted(_boxes(fig)) == sorted(s.name for s in systems["fig3_4"].syslist)


def test_formation_collapses_the_vehicles_and_consensus_blocks(systems):
    fig = block_diagram(systems["fig4_3"])  # collapse="auto": 16 blocks > 10
    assert sorted(_boxes(fig)) == sorted(
        [
            "reference_trajectory",
            "reference_controller",
            "links",
            "max_distance",
            "vehicle{i}",
            "consensus{i}",
        ]
    )
    texts = _texts(fig)
    assert "i = 1..6" in texts
    assert "xi_nbr{i}[0..5],\ndxi_nbr{i}[0..5]" in texts  # links -> consensus{i}
    assert "rd[0..2]" in texts  # consensus{i} -> vehicle{i}
    assert "zeta[0..5]" in texts  # the return path to the reference controller
    assert "psi_des" in texts  # the external input


def test_diagram_object_draws_like_its_interconnection():
    diagram = fb.formation_diagram(correction=False)
    fig = block_diagram(diagram, collapse=False, wrap_names=False)
    assert sorted(_boxes(fig)) == sorted(b.name for b in diagram.blocks)


def test_grouped_labels_on_a_tiny_known_example():
    a = _ss(["u"], ["y[0]", "y[1]", "y[2]", "z"], "A")
    b = _ss(["y[0]", "y[1]", "y[2]", "z", "w"], ["v"], "B")
    sys = ct.interconnect(
        [a, b],
        inplist=["A.u", "B.w"],
        inputs=["u", "w"],
        outlist=["B.v", "A.z"],
        outputs=["v", "z"],
    )
    texts = _texts(block_diagram(sys))
    assert "y[0..2], z" in texts  # A -> B, one arrow
    assert "u" in texts and "w" in texts  # external inputs
    assert "v" in texts and "z" in texts  # external outputs


def test_negative_gain_and_feedback_label():
    plant = _ss(["u"], ["y"], "P")
    ctrl = _ss(["e"], ["u"], "C")
    sys = ct.interconnect(
        [ctrl, plant],
        connections=[["P.u", "C.u"], ["C.e", "-P.y"]],
        inplist=["C.e"],
        inputs="r",
        outlist=["P.y"],
        outputs="y",
    )
    texts = _texts(block_diagram(sys))
    assert "-y" in texts  # the return path carries -y
    assert "u" in texts


def test_family_signals_get_the_generic_index():
    hub = _ss(["s"], [f"cmd{i}[{k}]" for i in (1, 2, 3) for k in (0, 1)], "hub")
    agents = [_ss(["cmd[0]", "cmd[1]"], ["out"], f"agent{i}") for i in (1, 2, 3)]
    connections = [[f"agent{i}.cmd[{k}]", f"hub.cmd{i}[{k}]"] for i in (1, 2, 3) for k in (0, 1)]
    sys = ct.interconnect(
        [hub, *agents],
        connections=connections,
        inplist=["hub.s"],
        inputs="s",
        outlist=[f"agent{i}.out" for i in (1, 2, 3)],
        outputs=[f"out{i}" for i in (1, 2, 3)],
    )
    stacked = block_diagram(sys, collapse=True)
    assert sorted(_boxes(stacked)) == ["agent{i}", "hub"]
    assert "cmd{i}[0,1]" in _texts(stacked)
    assert "out{i}" in _texts(stacked)
    full = block_diagram(sys, collapse=False)
    assert sorted(_boxes(full)) == ["agent1", "agent2", "agent3", "hub"]
    assert "cmd2[0,1]" in _texts(full)


def test_compact_signals_and_long_labels():
    assert compact_signals(["x", "xi[0]", "xi[1]", "xi[2]", "xi[4]", "y"]) == [
        "x",
        "xi[0..2,4]",
        "y",
    ]
    assert compact_signals(["a[3]", "a[1]"]) == ["a[1,3]"]
    names = [f"xi_c[{k}]" for k in range(6)] + [f"dxi_c[{k}]" for k in range(6)]
    assert signal_label(names, max_chars=28) == ["xi_c[0..5], dxi_c[0..5]"]
    assert signal_label(names, max_chars=14) == ["xi_c[0..5],", "dxi_c[0..5]"]
    many = [f"s{k}" for k in range(12)]
    assert signal_label(many, max_chars=10, max_lines=2) == ["12 signals"]
    assert signal_label([("y", -1.0), ("y", -1.0)]) == ["-y"]


def test_files_and_notebook_display(tmp_path):
    sys = plain_feedback_example()
    fig = block_diagram(sys, filename=tmp_path / "loop.svg")
    assert (tmp_path / "loop.svg").read_text().lstrip().startswith("<?xml")
    fig.save(tmp_path / "sub" / "loop.png")
    assert (tmp_path / "sub" / "loop.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "<svg" in fig._repr_svg_()


def test_into_given_axes():
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 3))
    try:
        assert block_diagram(plain_feedback_example(), ax=ax) is fig
        assert sorted(_boxes(fig)) == ["controller", "error", "plant"]
    finally:
        plt.close(fig)


@pytest.mark.parametrize(
    "system",
    [
        ct.ss([[-1.0]], [[1.0]], [[1.0]], [[0.0]], name="plant"),
        ct.tf([1], [1, 1]),
        "not a system",
    ],
)
def test_systems_without_blocks_are_rejected(system):
    with pytest.raises(TypeError, match="InterconnectedSystem"):
        block_diagram(system)


def test_bad_options_are_rejected():
    sys = plain_feedback_example()
    with pytest.raises(ValueError, match="terminals"):
        block_diagram(sys, terminals="left")
    with pytest.raises(ValueError, match="signal_names"):
        block_diagram(sys, signal_names="both")
    with pytest.raises(ValueError, match="collapse"):
        block_diagram(sys, collapse="yes")


def test_the_overview_reads_at_page_width():
    """signal_names="none": boxes and flow only; Figure 4.3 narrow enough for a docs page."""
    sys = fb.formation_system()
    full = block_diagram(sys, title="")
    overview = block_diagram(
        sys, title="", signal_names="none", show_counts=False, show_outputs=False, legend=False
    )
    texts = " ".join(t.get_text() for t in overview.axes[0].texts)
    assert "links" in texts and "consensus{i}" in texts and "psi_des" in texts
    assert "xi_c" not in texts and "zeta" not in texts  # no arrow labels
    width = overview.get_size_inches()[0] * 72
    assert width < 0.7 * full.get_size_inches()[0] * 72
    assert width < 650  # pt: at a 720-px content column the box names stay >= 10 px
    with pytest.raises(ValueError, match="signal_names = 'all'"):
        block_diagram(sys, signal_names="all")
