"""What a course relies on: notebooks that install safely, a site without solutions, true prose."""

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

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


def _prose_check():
    sys.path.insert(0, str(DOCS))
    try:
        import prose_check
    finally:
        sys.path.remove(str(DOCS))
    return prose_check


def _markdown(source, checks=None):
    return {"cell_type": "markdown", "metadata": {"check": checks or {}}, "source": source}


def _code(source):
    return {"cell_type": "code", "metadata": {}, "outputs": [], "source": source}


def _execute(notebook):
    """Run a notebook's code cells in order in one namespace, as a kernel would."""
    namespace = {}
    for cell in notebook["cells"]:
        if cell["cell_type"] == "code":
            exec("".join(cell["source"]), namespace)
    return namespace


def test_prose_check_passes_numbers_the_code_prints_and_fails_one_it_does_not():
    """The stated digits are the precision; the check runs after the exercise's code."""
    prose_check = _prose_check()
    notebook = {
        "cells": [
            _markdown(
                "**Expected result.** J is 79.65 m s, 4 times less.", {"79.65": "J", "4": "q"}
            ),
            _code("J = 79.6549\n"),
            _code("q = 338.7 / J\n"),
            _markdown("## Next"),
            _code("J = 0.0  # later cells may reuse a name\n"),
        ]
    }
    checked = prose_check.with_checks(notebook, "nb.ipynb")
    assert [c["cell_type"] for c in checked["cells"]] == [
        "markdown",
        "code",
        "code",
        "code",
        "markdown",
        "code",
    ]
    assert checked["cells"][3]["metadata"]["tags"] == ["remove-cell"]
    _execute(checked)  # 79.6549 rounds to 79.65, 4.252 to 4

    notebook["cells"][1] = _code("J = 79.66\n")  # off by more than half a unit of 79.65
    with pytest.raises(
        AssertionError, match=r"nb.ipynb, markdown cell 0 states 79.65, but J is 79.66"
    ):
        _execute(prose_check.with_checks(notebook, "nb.ipynb"))


def test_prose_check_refuses_a_number_the_prose_does_not_state():
    prose_check = _prose_check()
    cell = _markdown(
        "falls from 157 to 48 rad/s² (1157 in total)", {"58": "a", "115": "b", "1.5.": "c"}
    )
    problems = prose_check.problems(cell)
    assert "'58' is checked but the prose does not state it" in problems
    assert "'115' is checked but the prose does not state it" in problems  # not inside 1157
    assert any("'1.5.' is not a number" in p for p in problems)
    assert prose_check.tolerance("157") == 0.5 and prose_check.tolerance("2e-10") == 5e-11
    assert prose_check.tolerance("1.55") == pytest.approx(0.005)


def test_solutions_state_only_checked_numbers_in_the_exercises_that_were_wrong():
    """Every checked cell is well formed; these exercises' results are all checked."""
    prose_check = _prose_check()
    for path in NOTEBOOKS:
        for cell in _cells(path):
            if cell["cell_type"] == "markdown":
                assert prose_check.problems(cell) == [], path.name
    required = {
        "04_reference_controller_qp_solutions.ipynb": ["## Exercise 2"],
        "06_build_your_own_solutions.ipynb": ["## Exercise 4", "## Exercise 5"],
        "07_reference_governors_solutions.ipynb": [
            "## Exercise 1",
            "## Exercise 2",
            "## Exercise 3",
            "## Exercise 4",
        ],
    }
    for name, headings in required.items():
        cells = _cells(DOCS / "solutions" / name)
        for heading in headings:
            (cell,) = [c for c in cells if "".join(c["source"]).startswith(heading)]
            result = "".join(cell["source"]).split("**Expected result.**")[1]
            result = re.sub(r"\(\d\.\d+\)|10\^\{-?\d+\}", "", result)  # (4.9), 10^{-9}
            stated = set(re.findall(r"(?<![\w.^{-])\d+(?:\.\d+)?(?![\w.])", result))
            inputs = {"0", "0.5", "1", "1.5", "2", "3", "12", "24"}  # the exercises' settings
            unchecked = stated - set(cell["metadata"]["check"]) - inputs
            assert not unchecked, f"{name} {heading}: {sorted(unchecked)} not checked"
