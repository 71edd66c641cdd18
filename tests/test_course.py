"""What a course relies on: notebooks that install safely anywhere, a site without solutions."""

import json
import os
import subprocess
import sys
from pathlib import Path

DOCS = Path(__file__).resolve().parents[1] / "docs"
NOTEBOOKS = sorted((DOCS / "notebooks").glob("*.ipynb")) + sorted(
    (DOCS / "solutions").glob("*.ipynb")
)


def _cells(path):
    return json.loads(path.read_text(encoding="utf-8"))["cells"]


def _setup_source():
    return "".join(_cells(NOTEBOOKS[0])[1]["source"])


def test_every_notebook_has_the_same_collapsed_setup_cell_below_its_title():
    """Title first, then the setup cell: collapsed in JupyterLab, a form on Colab, off the site."""
    assert len(NOTEBOOKS) >= 13
    setup = _setup_source()
    assert 'FORMATION_BLOCKS_SOURCE = ""' in setup.splitlines()[1]
    for path in NOTEBOOKS:
        title, cell = _cells(path)[:2]
        assert title["cell_type"] == "markdown", path.name
        assert "".join(title["source"]).startswith("# "), path.name
        assert cell["cell_type"] == "code", path.name
        assert "".join(cell["source"]) == setup, f"{path.name}: copy notebook 1's setup cell"
        assert cell["metadata"]["jupyter"]["source_hidden"] is True, path.name
        assert cell["metadata"]["cellView"] == "form", path.name
        assert "remove-cell" in cell["metadata"]["tags"], path.name
        others = "".join(
            "".join(c["source"]) for c in _cells(path)[2:] if c["cell_type"] == "code"
        )
        assert "pip install" not in others, path.name


def _run_setup(tmp_path, source_value=None, installed=False):
    """Run the setup cell in a fresh interpreter; formation_blocks hidden unless installed."""
    code = ("" if installed else "import sys; sys.modules['formation_blocks'] = None\n") + (
        _setup_source()
    )
    env = {k: v for k, v in os.environ.items() if k != "FORMATION_BLOCKS_SOURCE"}
    if source_value is not None:
        env["FORMATION_BLOCKS_SOURCE"] = source_value
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env=env, cwd=tmp_path
    )
    assert out.returncode == 0, out.stderr
    assert "Traceback" not in out.stdout + out.stderr
    return out.stdout


def test_setup_cell_does_nothing_where_the_package_imports(tmp_path):
    assert _run_setup(tmp_path, installed=True) == ""


def test_setup_cell_without_a_source_says_what_to_do_in_one_sentence(tmp_path):
    """No fallback to a package-index name (nothing by that name is registered)."""
    out = _run_setup(tmp_path)
    assert out.count("\n") == 1 and out.strip().endswith(".")
    assert "FORMATION_BLOCKS_SOURCE" in out and "pip install -e '.[notebooks]'" in out


def test_setup_cell_installs_from_the_source_and_says_when_pip_cannot(tmp_path):
    """A wheel path becomes a file URL for pip; a wrong one gives a sentence, no traceback."""
    wheel = tmp_path / "missing" / "formation_blocks-0.1.0-py3-none-any.whl"
    out = _run_setup(tmp_path, source_value=str(wheel))
    assert out.startswith(f"installing formation-blocks from {wheel}\n")
    assert f"pip could not install formation-blocks from {wheel}: check the path or URL" in out


def test_no_page_links_the_solutions_outside_the_passages_a_student_build_drops():
    """FORMATION_BLOCKS_DOCS_SOLUTIONS=0 drops solutions/ and the marked passages (docs/conf.py)."""
    import re

    marked = re.compile(r"<!-- solutions -->\n.*?<!-- /solutions -->\n", re.S)
    pages = [p for p in DOCS.rglob("*.md") if "_build" not in p.parts]
    pages += [p for p in NOTEBOOKS if p.parent.name == "notebooks"]
    for path in pages:
        if path.parent.name == "solutions" or path.name == "README.md":
            continue
        text = marked.sub("", path.read_text(encoding="utf-8"))
        assert not re.search(r"solutions/|\bSolutions\b", text), (
            f"{path.name} mentions the solutions"
        )
    assert "<!-- solutions -->" in (DOCS / "index.md").read_text(encoding="utf-8")
    assert marked.pattern in (DOCS / "conf.py").read_text(encoding="utf-8")
