"""The command's PNG writer: the pixels, resolution and layout of ``savefig``."""

from __future__ import annotations

import numpy as np
import pytest
from matplotlib.figure import Figure
from PIL import Image

from formation_blocks.analysis.figures import write_png


def _figure(facecolor="white") -> Figure:
    fig = Figure(figsize=(4, 2.5), layout="constrained", facecolor=facecolor)
    ax = fig.subplots()
    t = np.linspace(0, 12, 1201)
    ax.plot(t, np.sin(t), label="vehicle 1")
    ax.fill_between(t, -1, np.cos(t), alpha=0.2, label="corridor")
    ax.set(xlabel="time [s]", ylabel=r"$a_x$ [m/s²]", title="a title the layout must fit")
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0))  # outside: moved by the layout
    return fig


@pytest.mark.parametrize("facecolor, mode", [("white", "RGB"), ("none", "RGBA")])
def test_write_png_gives_savefigs_pixels(tmp_path, facecolor, mode):
    _figure(facecolor).savefig(tmp_path / "savefig.png", dpi=90)
    write_png(_figure(facecolor), tmp_path / "ours.png", dpi=90)
    ref, ours = Image.open(tmp_path / "savefig.png"), Image.open(tmp_path / "ours.png")
    assert ours.mode == mode  # opaque figures drop the constant alpha channel
    assert ours.size == ref.size == (360, 225)
    assert ours.info["dpi"] == pytest.approx(ref.info["dpi"])
    assert ours.info["Software"].startswith("Matplotlib")
    np.testing.assert_array_equal(
        np.asarray(ours.convert("RGBA")), np.asarray(ref.convert("RGBA"))
    )
