"""Typography and geometry of the diagrams: sizes in points, colours, text measuring."""

from __future__ import annotations

from functools import lru_cache

from matplotlib.font_manager import FontProperties
from matplotlib.textpath import TextPath

# All lengths are typographic points (1/72 inch): the figure is sized so that
# one data unit is one point, hence text never scales with the diagram.
_FONT_BOX = 9.5  # box name
_FONT_SMALL = 7.0  # counts, family index
_FONT_SIGNAL = 7.5  # arrow labels (monospace)
_FONT_TERMINAL = 8.0  # external inputs/outputs (monospace)
_FONT_TITLE = 11.5
_LINE = 1.22  # line height / font size
_PAD_BOX = 9.0  # text padding inside a box
_MIN_BOX_W, _MIN_BOX_H = 78.0, 34.0
_SLOT = 11.0  # minimum vertical room per port
_LANE = 7.0  # spacing of vertical tracks in a gap
_CHANNEL = 9.0  # spacing of return-path channels
_GAP_MARGIN = 8.0
_ARROW = 6.0  # arrowhead length
_STACK = 3.5  # offset of the cards behind a collapsed box
_SEP = {"block": 16.0, "in": 6.0, "out": 6.0, "dummy": 5.0}
_MARGIN = 14.0

_COLOR = {
    "forward": "#222222",
    "back": "#1f5fae",
    "in": "#2e7d32",
    "out": "#7b1fa2",
}
_BOX_FACE, _BOX_EDGE, _STACK_FACE = "#eef3fa", "#2b3a4a", "#dfe7f2"
_MONO = "DejaVu Sans Mono"
_SANS = "DejaVu Sans"


@lru_cache(maxsize=4096)
def _text_width(text: str, size: float, family: str = _SANS, weight: str = "normal") -> float:
    """Width of one line of text [pt], measured from its glyph outline."""
    if not text.strip():
        return 0.0
    prop = FontProperties(family=family, size=size, weight=weight)
    ext = TextPath((0, 0), text, prop=prop).get_extents()
    # advance width is a little more than the ink extent; add a small margin
    return float(ext.x1 - min(ext.x0, 0.0)) + 0.15 * size


def _lines_width(lines, size, family=_SANS, weight="normal") -> float:
    return max((_text_width(s, size, family, weight) for s in lines), default=0.0)


def _plural(n: int, word: str) -> str:
    return f"{n} {word}" if n == 1 else f"{n} {word}s"


def _wrap_name(name: str, longest: int = 16) -> list[str]:
    """A long ``snake_case`` name on two lines, split after the most central ``_``."""
    if len(name) <= longest or "_" not in name.strip("_"):
        return [name]
    cuts = [k + 1 for k, c in enumerate(name) if c == "_" and 0 < k < len(name) - 1]
    cut = min(cuts, key=lambda k: max(k, len(name) - k))
    return [name[:cut], name[cut:]]


# --------------------------------------------------------------------------- labels
