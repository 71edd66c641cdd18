"""Sphinx configuration of the formation-blocks documentation.

Build (from the repository root; warnings are errors, the notebooks run)::

    python -m sphinx -W --keep-going -b html docs docs/_build/html

or ``bash docs/check.sh``.
"""

from __future__ import annotations

import os
import re
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))  # import the working tree, installed or not
# The notebooks' kernels inherit this environment: a headless MPLBACKEND=Agg (as CI
# sets it) would make them draw figures nowhere. Let ipykernel use its inline backend.
os.environ.pop("MPLBACKEND", None)

import formation_blocks  # noqa: E402

project = "formation-blocks"
author = "formation-blocks developers"
copyright = "formation-blocks developers (BSD-3-Clause). The thesis: J. Petit, 2016"
release = formation_blocks.__version__
version = release

extensions = [
    "myst_nb",  # Markdown pages and executed notebooks (includes myst_parser)
    "sphinx.ext.autodoc",
    "sphinx.ext.autosummary",
    "sphinx.ext.napoleon",  # numpydoc-style sections
    "sphinx.ext.mathjax",
    "sphinx.ext.viewcode",
    "sphinx_copybutton",
]

source_suffix = {".rst": "restructuredtext", ".md": "myst-nb", ".ipynb": "myst-nb"}
root_doc = "index"
exclude_patterns = ["_build", "README.md", "check.sh", "**/.ipynb_checkpoints", "jupyter_execute"]

# ---------------------------------------------------------------- MyST and notebooks
myst_enable_extensions = ["amsmath", "dollarmath", "colon_fence", "deflist", "attrs_inline"]
myst_heading_anchors = 3
myst_dmath_double_inline = True

nb_execution_mode = "force"  # every build runs every notebook top to bottom
nb_execution_timeout = 120  # seconds per notebook
nb_execution_raise_on_error = True  # a failing cell fails the build
nb_execution_show_tb = True  # and prints its traceback in the log
nb_execution_excludepatterns: list[str] = []
nb_merge_streams = True
nb_render_image_options = {"align": "center"}

# ---------------------------------------------------------------- API reference
autosummary_generate = False  # api.md writes its autodoc directives itself
autodoc_member_order = "bysource"
autodoc_typehints = "none"  # the numpydoc sections give the types
autodoc_class_signature = "separated"
autodoc_default_options = {"members": True, "undoc-members": False, "show-inheritance": False}
autodoc_mock_imports: list[str] = []
napoleon_google_docstring = False
napoleon_numpy_docstring = True
napoleon_use_rtype = False
napoleon_use_ivar = True
napoleon_preprocess_types = False
napoleon_attr_annotations = True

# Type hints name classes from casadi, control and numpy that have no pages
# here (no intersphinx: the build runs offline); do not warn about them.
nitpicky = False

_BARS = re.compile(r"(?<![`|\\])\|(?![`|])")


def _escape_plain_text_bars(app, what, name, obj, options, lines):
    """Docstrings write norms as ``|x|`` in plain text; reST would read a substitution.

    Escape a ``|`` outside inline literals (````...````) and doctest lines, so
    ``|r_i^d - r_i|`` shows as written instead of failing the build.
    """
    for k, line in enumerate(lines):
        stripped = line.lstrip()
        if stripped.startswith((">>>", "...")) or "|" not in line:
            continue
        parts = re.split(r"(``.*?``)", line)
        lines[k] = "".join(p if p.startswith("``") else _BARS.sub(r"\\|", p) for p in parts)


def _check_api_page(app):
    """Warn (an error under -W) for a public name missing from api.md."""
    from sphinx.util import logging

    text = (HERE / "api.md").read_text(encoding="utf-8")
    documented = set(re.findall(r"^\.\. auto\w+:: (?:formation_blocks\.)?(\w+)", text, re.M))
    missing = sorted(set(formation_blocks.__all__) - documented)
    if missing:
        logging.getLogger(__name__).warning(
            "api.md does not document %s from formation_blocks.__all__: add an autodoc "
            "entry for each",
            ", ".join(missing),
        )


def setup(app):
    app.connect("autodoc-process-docstring", _escape_plain_text_bars)
    app.connect("builder-inited", _check_api_page)


# ---------------------------------------------------------------- HTML
html_theme = "furo"
html_title = f"formation-blocks {release}"
html_static_path = ["_static"]
html_theme_options = {
    "source_edit_link": None,
    "navigation_with_keys": True,
}
pygments_style = "sphinx"
pygments_dark_style = "monokai"
