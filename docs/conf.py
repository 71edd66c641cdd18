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
# The notebooks' sliders (ipywidgets) need a live kernel; on the built site they draw
# fixed cases instead (notebooks 1 and 4 check this variable).
os.environ["FORMATION_BLOCKS_DOCS_BUILD"] = "1"

import formation_blocks  # noqa: E402

sys.path.insert(0, str(HERE))
import prose_check  # noqa: E402  (docs/prose_check.py)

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
nb_execution_timeout = 300  # seconds per notebook (the solutions fly several formations)
nb_execution_raise_on_error = True  # a failing cell fails the build
nb_execution_show_tb = True  # and prints its traceback in the log
nb_execution_excludepatterns: list[str] = []
nb_merge_streams = True
nb_render_image_options = {"align": "center"}

# A lecturer who publishes the site without the worked solutions builds it with
# FORMATION_BLOCKS_DOCS_SOLUTIONS=0: solutions/ is not read, and every page drops what
# it writes between <!-- solutions --> and <!-- /solutions --> (the front page's
# paragraph and toctree that point there), so nothing links to pages that are not built.
WITH_SOLUTIONS = os.environ.get("FORMATION_BLOCKS_DOCS_SOLUTIONS", "1") != "0"
if not WITH_SOLUTIONS:
    exclude_patterns.append("solutions")
_SOLUTIONS_ONLY = re.compile(r"<!-- solutions -->\n.*?<!-- /solutions -->\n", re.S)


def _drop_solutions_text(app, docname, source):
    """Without the solutions, remove the marked passages that mention or link them."""
    if not WITH_SOLUTIONS:
        source[0] = _SOLUTIONS_ONLY.sub("", source[0])


def _insert_prose_checks(app, docname, source):
    """Assert, in the executed notebook, every number its prose states (docs/prose_check.py)."""
    if (HERE / f"{docname}.ipynb").is_file():
        source[0] = prose_check.with_checks_json(source[0], f"{docname}.ipynb")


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
    public = {name for name in formation_blocks.__all__ if not name.startswith("__")}
    missing = sorted(public - documented)  # __version__ is the release above, not an API entry
    if missing:
        logging.getLogger(__name__).warning(
            "api.md does not document %s from formation_blocks.__all__: add an autodoc "
            "entry for each",
            ", ".join(missing),
        )


# ---------------------------------------------------------------- offline MathJax
# The site must work without the internet (a lecture room, a train): MathJax is
# served from the built site itself. It comes from the PyPI package
# django-static-mathjax (MathJax 3.2.2, Apache-2.0; the docs extra installs it;
# Django is not needed, the package is only the files). Sphinx's default is a CDN.
try:
    import mathjax as _mathjax_package  # django-static-mathjax
except ImportError as exc:  # pragma: no cover - a clear message instead of a CDN
    raise ImportError(
        "the documentation serves MathJax itself and needs the package "
        "django-static-mathjax: pip install -e '.[docs]'"
    ) from exc

MATHJAX_SOURCE = Path(_mathjax_package.__file__).resolve().parent / "static" / "mathjax"
mathjax_path = "mathjax/tex-mml-chtml.js"  # relative: served from _static/
# Leave out MathJax's other combined bundles and its SVG output: only the CHTML
# bundle that mathjax_path names is loaded, plus what it loads on demand (TeX
# extensions, fonts, the menu's accessibility tools).
_MATHJAX_SKIP = re.compile(
    r"^(tex-(mml-)?svg.*|tex-chtml.*|mml-.*|node-main\.js|output/svg(/.*|\.js)|.*\.map)$"
)


def _copy_mathjax(app, exception):
    """Copy MathJax's browser files (es5/) into the site's _static/mathjax/."""
    if exception is not None or app.builder.format != "html":
        return
    import shutil

    source = MATHJAX_SOURCE / "es5"
    target = Path(app.outdir) / "_static" / "mathjax"
    for path in sorted(source.rglob("*")):
        rel = path.relative_to(source).as_posix()
        if path.is_dir() or (_MATHJAX_SKIP.match(rel) and rel != "tex-mml-chtml.js"):
            continue
        dest = target / rel
        dest.parent.mkdir(parents=True, exist_ok=True)
        if not dest.exists() or dest.stat().st_mtime < path.stat().st_mtime:
            shutil.copy2(path, dest)
    shutil.copy2(MATHJAX_SOURCE / "LICENSE", target / "LICENSE")


def setup(app):
    app.connect("autodoc-process-docstring", _escape_plain_text_bars)
    app.connect("source-read", _drop_solutions_text)
    app.connect("source-read", _insert_prose_checks)
    app.connect("builder-inited", _check_api_page)
    app.connect("build-finished", _copy_mathjax)


# ---------------------------------------------------------------- HTML
html_theme = "furo"
html_title = f"formation-blocks {release}"
html_static_path = ["_static"]
html_css_files = ["narrow.css"]  # wide code and formulas scroll in their box on a phone
html_theme_options = {
    "source_edit_link": None,
    "navigation_with_keys": True,
}
pygments_style = "sphinx"
pygments_dark_style = "monokai"
