"""Figures for slides: panels that do not overlap, 16:9 at 200 dpi, notebooks that allow it."""

from __future__ import annotations

import json
import re
import warnings
from pathlib import Path

import matplotlib as mpl
import matplotlib.pyplot as plt
import pytest

import formation_blocks as fb
from formation_blocks.viz.style import SLIDE_DPI, SLIDE_STYLE, as_slide

DOCS = Path(__file__).resolve().parents[1] / "docs"


def _four_panels(style: dict):
    with mpl.rc_context(style):
        fig, axes = plt.subplots(2, 2)
        for k, ax in enumerate(axes.flat):
            ax.plot([0, 10], [0, 1000 * (k + 1)])
            ax.set(title=f"Panel {k + 1}: position error", xlabel="time t [s]",
                   ylabel="altitude z [m]")  # fmt: skip
        fig.canvas.draw()
    return fig, axes


def _texts(ax):
    """Title, axis labels and the tick labels drawn (ticks inside the view)."""
    out = [ax.title, ax.xaxis.label, ax.yaxis.label]
    for axis, lim in ((ax.xaxis, ax.get_xlim()), (ax.yaxis, ax.get_ylim())):
        lo, hi = sorted(lim)
        pad = 1e-9 * (hi - lo)
        out += [
            label
            for loc, label in zip(axis.get_majorticklocs(), axis.get_majorticklabels())
            if lo - pad <= loc <= hi + pad
        ]
    return [t for t in out if t.get_text()]


def _overlaps(fig, axes) -> list[tuple[str, str]]:
    """Pairs of (text or axes) from different panels whose boxes intersect."""
    r = fig.canvas.get_renderer()
    boxes = []
    for k, ax in enumerate(axes.flat):
        boxes += [(k, t.get_window_extent(r), t.get_text()) for t in _texts(ax)]
        boxes.append((k, ax.get_window_extent(r), f"axes {k + 1}"))
    return [
        (a[2], b[2])
        for i, a in enumerate(boxes)
        for b in boxes[i + 1 :]
        if a[0] != b[0] and a[1].overlaps(b[1])
    ]


def test_slide_style_keeps_the_panels_of_a_2x2_figure_apart():
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no layout warning either
        fig, axes = _four_panels(SLIDE_STYLE)
    assert _overlaps(fig, axes) == []
    width, height = fig.get_size_inches()
    inside = fig.bbox
    for ax in axes.flat:  # and nothing leaves the figure
        for t in _texts(ax):
            box = t.get_window_extent(fig.canvas.get_renderer())
            assert inside.x0 <= box.x0 and box.x1 <= inside.x1 + 1, t.get_text()
    plt.close(fig)
    # the check can fail: the same type without the layout engine collides
    fig, axes = _four_panels({**SLIDE_STYLE, "figure.constrained_layout.use": False})
    assert len(_overlaps(fig, axes)) >= 5
    plt.close(fig)


def test_as_slide_writes_16_9_at_200_dpi(tmp_path):
    from PIL import Image

    from formation_blocks.analysis.figures import save_figure

    with fb.slide_style():
        fig, axes = plt.subplots(3, 1, figsize=(6, 9))  # drawn tall, for print
        for ax in axes:
            ax.set(title="a panel", xlabel="t [s]", ylabel="z [m]")
        save_figure(fig, tmp_path / "slide.png", slide=True)
    plt.close(fig)
    with Image.open(tmp_path / "slide.png") as image:
        assert image.size == (2560, 1440)  # 16:9 exactly, 12.8 x 7.2 in at 200 dpi
        assert image.info["dpi"] == pytest.approx((SLIDE_DPI, SLIDE_DPI), abs=0.01)
    with pytest.raises(ValueError, match="must be positive"):
        as_slide(fig, height=0)


def test_notebooks_leave_the_layout_to_constrained_layout():
    """``fig.tight_layout()`` under the slide style replaces its layout with a warning;
    the notebooks set constrained layout themselves and call no tight_layout."""
    books = sorted((DOCS / "notebooks").glob("*.ipynb")) + sorted(
        (DOCS / "solutions").glob("*.ipynb")
    )
    assert len(books) >= 14
    for path in books:
        cells = json.loads(path.read_text(encoding="utf-8"))["cells"]
        code = "\n".join("".join(c["source"]) for c in cells if c["cell_type"] == "code")
        assert "tight_layout(" not in code, path.name
        for line in re.findall(r"plt\.rcParams\.update\(.*", code):
            assert '"figure.constrained_layout.use": True' in line, path.name


def test_thesis_slides_option_reaches_the_figures(monkeypatch, tmp_path):
    from formation_blocks.analysis import chapter5

    seen = {}

    def fake(out, duration, slides=False):
        seen.update(out=out, slides=slides)
        raise chapter5.InputError("stop here")

    monkeypatch.setattr(chapter5, "run_chapter5", fake)
    assert chapter5.main(["--out", str(tmp_path), "--slides"]) == 2
    assert seen == {"out": str(tmp_path), "slides": True}
    assert chapter5.main(["--out", str(tmp_path)]) == 2 and seen["slides"] is False


@pytest.mark.slow
def test_thesis_animations_ship_both_runs(tmp_path, monkeypatch):
    import matplotlib.animation as mpl_animation
    from PIL import Image

    from formation_blocks.viz.animation import thesis_animations

    monkeypatch.setattr(mpl_animation.writers, "is_available", lambda name: False)
    with pytest.raises(RuntimeError, match="no ffmpeg"):
        thesis_animations(tmp_path, duration=0.6, mp4=True)
    paths = thesis_animations(tmp_path, duration=0.6)  # no ffmpeg: the GIFs alone
    assert [p.name for p in paths] == ["formation.gif", "formation_no_correction.gif"]
    frames = []
    for p in paths:
        with Image.open(p) as gif:
            gif.seek(gif.n_frames - 1)
            frames.append(gif.convert("RGB").tobytes())
    assert frames[0] != frames[1]  # two runs, not one file twice


def test_a_block_diagram_draws_without_warnings_in_the_slide_style():
    """It places its boxes by hand: the style's constrained layout must not touch it."""
    with fb.slide_style(), warnings.catch_warnings():
        warnings.simplefilter("error")
        figure = fb.block_diagram(fb.closed_loop_vehicle())
        assert figure.get_layout_engine() is None
        assert "<svg" in figure._repr_svg_()
