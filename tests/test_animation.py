"""3-D animation of a formation run: frames, GIF, HTML, the frame cube, bad input."""

import control as ct
import matplotlib
import numpy as np
import pytest

import formation_blocks as fb
from formation_blocks.core.rotations import rotation_matrix
from formation_blocks.viz.animation import (
    animate_formation,
    formation_frames,
    save_frames,
    to_html,
)

matplotlib.use("Agg")


@pytest.fixture(scope="module")
def run():
    return fb.run_formation(correction=True, duration=1.0)


def test_frames_are_thinned_and_cover_the_run(run):
    anim = animate_formation(run.response, fps=10, max_frames=6)
    times = anim.frame_times
    assert 2 <= len(times) <= 6
    assert times[0] == pytest.approx(0.0) and times[-1] == pytest.approx(1.0)
    assert np.all(np.diff(times) > 0)
    anim.draw_frame(anim.frame_indices[-1])  # renders, so no "deleted without rendering"
    ax = anim._fig.axes[0]
    assert ax.get_xlabel() == "x [m]" and ax.get_zlabel() == "z [m]"
    assert any(t.get_text() == "t =  1.00 s" for t in ax.texts)


def test_saves_a_small_gif(run, tmp_path):
    path = tmp_path / "run.gif"
    animate_formation(run.response, max_frames=4, filename=path, dpi=40, figsize=(4, 3.5))
    data = path.read_bytes()
    assert data[:4] == b"GIF8"
    assert len(data) < 500_000


def test_html_for_notebooks(run):
    anim = animate_formation(run.response, max_frames=3, dpi=40, figsize=(4, 3.5))
    html = to_html(anim)
    assert "<script" in html and "img" in html.lower()
    # self-contained: no CDN icon font, every button drawn as inline SVG, JPEG frames
    assert "http" not in html and "fa-" not in html
    assert html.count("<svg") == 9
    assert "data:image/jpeg;base64" in html
    png = to_html(anim, frame_format="png")
    assert "data:image/png;base64" in png and "data:image/jpeg" not in png
    with pytest.raises(ValueError, match="frame_format must be"):
        to_html(anim, frame_format="gif")


def test_still_frames_as_png(run, tmp_path):
    anim = animate_formation(run.response, max_frames=5, dpi=40, figsize=(4, 3.5))
    paths = save_frames(anim, [0.0, 1.0], tmp_path / "frame", dpi=40)
    assert [p.name for p in paths] == ["frame_t00.00.png", "frame_t01.00.png"]
    assert all(p.read_bytes()[:4] == b"\x89PNG" for p in paths)


def test_cube_and_axes_follow_the_frame(run):
    """The frame axes start at the origin xi_c[0..2] and point along W_R_R's columns."""
    anim = animate_formation(run.response, max_frames=3, cube_size=2.0)
    data = formation_frames(run.response)
    k = anim.frame_indices[-1]
    anim.draw_frame(k)
    xi = data["frame"][:, k]
    R = rotation_matrix(xi[3:6])
    ax = anim._fig.axes[0]
    axis_lines = [line for line in ax.lines if line.get_linewidth() == 2.0]
    assert len(axis_lines) == 3
    for axis, line in enumerate(axis_lines):
        pts = np.array(line.get_data_3d())
        np.testing.assert_allclose(pts[:, 0], xi[:3], atol=1e-12)
        np.testing.assert_allclose(pts[:, 1] - pts[:, 0], R[:, axis] * 2.0 * 0.9, atol=1e-12)


def test_formation_frames_reads_positions(run):
    data = formation_frames(run, n=3)  # a FormationRun is accepted too
    assert data["r"].shape == (3, 3, len(run.response.time))
    assert data["frame_name"] == "xi_c"
    np.testing.assert_allclose(data["rd"][:, :, 0], fb.line(6)[:3], atol=1e-9)


def test_a_response_without_vehicles_is_rejected():
    plant = ct.ss([[-1.0]], [[1.0]], [[1.0]], [[0.0]], outputs="y")
    response = ct.initial_response(plant, np.linspace(0, 1, 11), [1.0])
    with pytest.raises(ValueError, match="no vehicle outputs"):
        animate_formation(response)


def test_bad_arguments_are_rejected(run):
    with pytest.raises(ValueError, match="vehicles 1..6"):
        animate_formation(run.response, n=7)
    with pytest.raises(ValueError, match="fps"):
        animate_formation(run.response, fps=0)
    with pytest.raises(ValueError, match="trail"):
        animate_formation(run.response, trail=-1.0)
    with pytest.raises(ValueError, match="aspect"):
        animate_formation(run.response, aspect="square")


def test_one_colour_per_vehicle_from_matplotlibs_own_cycles():
    from matplotlib.colors import to_rgba

    from formation_blocks.viz.animation import vehicle_colors

    six = vehicle_colors(6)
    assert [to_rgba(c) for c in six] == [to_rgba(f"C{k}") for k in range(6)]  # default cycle
    many = vehicle_colors(25)
    assert len(many) == 25 and len({tuple(c) for c in many}) == 25  # no repeats beyond 10
