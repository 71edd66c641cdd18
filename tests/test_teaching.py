"""What the teaching material relies on: quiet solvers, self-contained HTML, the offline check."""

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

DOCS = Path(__file__).resolve().parents[1] / "docs"


@pytest.mark.slow  # a fresh process and a formation run
def test_qpoases_prints_no_licence_banner():
    """The banner would land in every notebook cell that picks solver="qpoases"."""
    code = (
        "import numpy as np, formation_blocks as fb\n"
        "print('before')\n"
        "r = fb.solve_correction(np.zeros(6), np.zeros(6), np.r_[0, 0, 5.0, 0, 0, 0],\n"
        "                        np.array([0, 2.0, 0]), np.array([0, -2.0, 0]), solver='qpoases')\n"
        "print('c_a_z', round(float(r.c_a[2]), 3))\n"
        "run = fb.run_formation(correction=True, duration=1.0, solver='qpoases')\n"
        "print('after')\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert "qpOASES" not in out.stdout + out.stderr
    assert out.stdout.split() == ["before", "c_a_z", "-3.2", "after"]  # the rest still prints


def _check_site():
    sys.path.insert(0, str(DOCS))
    try:
        import check_site
    finally:
        sys.path.remove(str(DOCS))
    return check_site


def test_static_check_finds_external_references(tmp_path):
    """Every way a page can load from another host is caught; hyperlinks are not."""
    check_site = _check_site()
    (tmp_path / "index.html").write_text(
        "<html><head><link rel='stylesheet' href='_static/local.css'>"
        "<script src='_static/mathjax/tex-mml-chtml.js'></script></head>"
        "<body><a href='https://python-control.readthedocs.io'>a link is fine</a>"
        "<img src='data:image/png;base64,AAAA'></body></html>"
    )
    (tmp_path / "_static").mkdir()
    (tmp_path / "_static" / "local.css").write_text("body { background: url(img.png) }")
    assert check_site.static_check(tmp_path) == []

    (tmp_path / "bad.html").write_text(
        "<script src='https://cdn.example.org/mathjax.js'></script>"
        "<link href='//fonts.example.org/font.css' rel='stylesheet'>"
        "<img srcset='a.png 1x, https://img.example.org/b.png 2x'>"
        "<div style=\"background: url('http://img.example.org/c.png')\"></div>"
        "<script>require.config({paths: {w: 'https://unpkg.example.org/widgets'}})</script>"
    )
    (tmp_path / "_static" / "bad.css").write_text("@import 'https://fonts.example.org/x.css';")
    found = check_site.static_check(tmp_path)
    assert len(found) == 6, found
    assert all(line.startswith(("bad.html: ", "_static/bad.css: ")) for line in found)


def test_static_check_of_a_missing_site_says_what_to_do(tmp_path, capsys):
    assert _check_site().main([str(tmp_path)]) == 2
    assert "build the site first" in capsys.readouterr().out


@pytest.mark.parametrize("frame_format", ["jpeg", "png"])
def test_player_html_is_self_contained(frame_format):
    import formation_blocks as fb

    run = fb.run_formation(correction=True, duration=1.0)
    anim = fb.animate_formation(run.response, max_frames=3, dpi=30, figsize=(3, 3))
    html = fb.to_html(anim, frame_format=frame_format)
    check_site = _check_site()
    scanner = check_site._PageScanner()
    scanner.feed(html)
    assert scanner.found == []
    assert f"data:image/{frame_format};base64" in html


@pytest.mark.slow
def test_networked_run_reports_every_output_step_whatever_the_sample_period():
    """Notebook 2, exercise 3 as written: a 0.05 s sample period with the default output step."""
    import formation_blocks as fb

    run = fb.run_formation(
        links="networked", network=fb.NetworkedLinks(sample_period=0.05), correction=False
    )
    assert np.allclose(np.diff(run.response.time), 0.01)
    assert run.response.time[-1] == pytest.approx(12.0)
    coarse = fb.run_formation(
        links="networked",
        network=fb.NetworkedLinks(sample_period=0.05),
        correction=False,
        output_step=0.05,
    )
    np.testing.assert_allclose(
        run.response.states[:, ::5], coarse.response.states, rtol=0, atol=1e-9
    )  # reporting more often does not change the integration
    # between the sample instants the links hold what they received (zero-order hold)
    rows = [i for i, s in enumerate(run.response.state_labels) if "_rx" in s]
    held = run.response.states[rows, :1200].reshape(len(rows), 240, 5)
    assert np.ptp(held, axis=2).max() == 0.0 and np.ptp(held[:, :, 0], axis=1).max() > 0
    fine = fb.run_formation(
        links="networked", network=fb.NetworkedLinks(sample_period=0.001), correction=False
    )
    assert np.allclose(np.diff(fine.response.time), 0.01)
    # slower links: the vehicle farthest from the leader lags more (Figure 5.7's argument)
    assert run.metrics["J_alpha"][4] > fine.metrics["J_alpha"][4]


def test_a_graph_with_ideal_links_warns_that_it_cannot_matter():
    import formation_blocks as fb

    graph = fb.CommunicationGraph.from_edges(6, [(1, 2), (2, 3), (3, 4), (4, 5), (5, 6)])
    with pytest.warns(UserWarning, match="whatever the graph"):
        path = fb.run_formation(graph=graph, duration=1.0, correction=False)
    thesis = fb.run_formation(duration=1.0, correction=False)
    # ... and it does not: the same J_total on a path as on the thesis tree
    assert path.metrics["J_total"] == pytest.approx(thesis.metrics["J_total"], rel=1e-9)


def test_notebooks_import_only_public_names():
    """Every name a notebook imports from formation_blocks is public and documented."""
    import json
    import re

    import formation_blocks as fb

    api = (DOCS / "api.md").read_text(encoding="utf-8")
    notebooks = sorted((DOCS / "notebooks").glob("*.ipynb")) + sorted(
        (DOCS / "solutions").glob("*.ipynb")
    )
    assert len(notebooks) >= 6
    for path in notebooks:
        cells = json.loads(path.read_text(encoding="utf-8"))["cells"]
        code = "\n".join("".join(c["source"]) for c in cells if c["cell_type"] == "code")
        assert not re.search(r"from formation_blocks\.\w+ import", code), path.name
        for name in set(re.findall(r"\bfb\.(\w+)", code)):
            assert name in fb.__all__, f"{path.name} uses fb.{name}, not in fb.__all__"
            assert re.search(rf"^\.\. auto\w+:: {name}$", api, re.M), f"{name} not in api.md"


def test_slide_style_writes_real_text_and_large_type(tmp_path):
    import matplotlib.pyplot as plt

    import formation_blocks as fb

    with fb.slide_style():
        fig, ax = plt.subplots()
        ax.plot([0, 1], [0, 1], label="a line")
        ax.set(xlabel="time [s]", ylabel="altitude z [m]", title="A slide")
        assert ax.xaxis.label.get_fontsize() == 14
        fig.savefig(tmp_path / "slide.svg")
        fig.savefig(tmp_path / "slide.pdf")
    plt.close(fig)
    svg = (tmp_path / "slide.svg").read_text()
    assert "<text" in svg and "altitude z [m]" in svg  # the label is text, not glyph outlines
    assert b"/FontFile2" in (tmp_path / "slide.pdf").read_bytes()  # embedded TrueType (type 42)
    with pytest.raises(ValueError, match="not a matplotlib rcParam"):
        fb.slide_style(fontsize=20)
    with fb.slide_style(font_size=20):
        import matplotlib as mpl

        assert mpl.rcParams["font.size"] == 20


def test_diagram_svg_labels_are_text_elements(tmp_path):
    import formation_blocks as fb

    fig = fb.block_diagram(fb.closed_loop_vehicle())
    path = fig.save(tmp_path / "vehicle.svg")
    svg = path.read_text()
    assert "<text" in svg and "position_controller" in svg.replace("_\n", "_")
    assert "<text" in fig._repr_svg_()


def test_figure_4_7_is_drawn_with_its_inner_structure():
    from formation_blocks.blocks.reference import reference_controller_internals

    system = reference_controller_internals()
    names = [s.name for s in system.syslist]
    assert names == [
        "reference_trajectory",
        "pd_law_4_16",
        "point_velocities_4_10",
        "limits_3_61_3_66",
        "correction_qp_4_19_4_38",
        "double_integrator",
    ]
    # the parts compute what the one-block controller computes: the PD (4.16) at one instant
    pd = system.syslist[1]
    u = np.r_[np.ones(6), 2 * np.ones(6), 3 * np.ones(6), np.zeros(6), np.zeros(6)]
    gains = __import__("formation_blocks").ReferenceControllerParams()
    assert np.allclose(pd.output(0, [], u), 3 + gains.kd * 2 + gains.kp * 1)


def test_figure_4_7_draws_the_pd_the_controller_uses():
    """The drawn PD block and the reference controller agree: with the correction off the
    controller's ddxi_c is its PD output u_r (4.16), and the PD block must give the same."""
    import formation_blocks as fb
    from formation_blocks.blocks.reference import reference_controller_internals

    pd = reference_controller_internals().syslist[1]
    controller = fb.reference_controller(correction=False)
    rng = np.random.default_rng(5)
    for _ in range(3):
        xi_r, dxi_r, ddxi_r, xi_c, dxi_c = rng.normal(size=(5, 6))
        drawn = pd.output(0, [], np.r_[xi_r, dxi_r, ddxi_r, xi_c, dxi_c])
        y = controller.output(0, np.r_[xi_c, dxi_c], np.r_[xi_r, dxi_r, ddxi_r, np.zeros(6)])
        ddxi_c = y[[controller.output_labels.index(f"ddxi_c[{k}]") for k in range(6)]]
        np.testing.assert_allclose(drawn, ddxi_c, rtol=1e-13, atol=1e-13)
