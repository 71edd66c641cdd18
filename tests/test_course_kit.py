"""The course kit end to end: build it, then use it as a student on a bare Python would.

The two install paths (the kit's wheel, Binder's requirements) each fill a fresh virtual
environment with pip and run notebooks in real kernels; they run as background jobs
(tests/background_jobs.py) while the rest of the suite runs.
"""

import json
import os
import sys
import venv
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

# Executes the kit's notebooks in order in one environment, the way a student opens
# them one after the other; prints, per notebook, the setup cell's output and errors.
RUNNER = r"""
import json, sys
from pathlib import Path
import nbformat
from nbclient import NotebookClient

folder, prefix = Path(sys.argv[1]), (sys.argv[2] if len(sys.argv) > 2 else "")
report = {}
for path in sorted(folder.glob(prefix + "*.ipynb")):
    nb = nbformat.read(path, as_version=4)
    NotebookClient(nb, timeout=600, kernel_name="python3", allow_errors=True,
                   resources={"metadata": {"path": str(folder)}}).execute()
    setup = "".join(o.get("text", "") for o in nb.cells[1].outputs)
    errors = [f"{o['ename']}: {o['evalue']}" for c in nb.cells if c.cell_type == "code"
              for o in c.outputs if o.output_type == "error"]
    report[path.name] = {"setup": setup, "errors": errors}
print(json.dumps(report))
"""


def _clean_env(folder: Path) -> dict:
    """A new user's environment: no source path, no backend, a compile cache of its own.

    A student's or Binder's machine starts with an empty cache; sharing the suite's
    would also make the job wait on the suite's and the docs build's compiles.
    """
    env = {
        k: v for k, v in os.environ.items() if k not in ("FORMATION_BLOCKS_SOURCE", "PYTHONPATH")
    }
    env.pop("MPLBACKEND", None)
    env["FORMATION_BLOCKS_CACHE"] = str(folder / "compile-cache")
    return env


def kit_as_a_student_uses_it(folder: Path, run) -> dict:
    """Build a kit, then on a bare Python install only its wheel and run every notebook."""
    kit, env = folder / "kit", _clean_env(folder)
    built = run(
        [sys.executable, "-m", "formation_blocks.analysis.cli", "course-kit", "--out", str(kit),
         "--no-site"],
        capture_output=True, text=True, env=env,
    )  # fmt: skip
    assert built.returncode == 0, built.stderr
    python = folder / "venv" / "bin" / "python"
    venv.create(folder / "venv", with_pip=True)
    pip = [str(python), "-m", "pip", "install", "-q", "ipykernel", "nbclient"]
    run(pip, check=True, capture_output=True, env=env)
    kernel = [str(python), "-m", "ipykernel", "install", "--prefix", str(folder / "venv")]
    run([*kernel, "--name", "python3"], check=True, capture_output=True, env=env)
    imports_before = run([str(python), "-c", "import formation_blocks"], env=env).returncode
    env["JUPYTER_PATH"] = str(folder / "venv" / "share" / "jupyter")
    notebooks = run(
        [str(python), "-c", RUNNER, str(kit / "notebooks")],
        capture_output=True, text=True, env=env, cwd=folder,
    )  # fmt: skip
    return {"kit": kit, "imports_before": imports_before, "run": notebooks}


@pytest.mark.slow
@pytest.mark.background(job=kit_as_a_student_uses_it)
def test_a_kit_installs_from_its_wheel_on_a_bare_python_and_every_notebook_runs(background):
    """No formation-blocks, no checkout: the first notebook's setup cell installs the wheel."""
    kit = background["kit"]
    wheel = sorted((kit / "notebooks").glob("formation_blocks-*.whl"))
    assert len(wheel) == 1
    wheel = wheel[0].name
    students = sorted(p.name for p in (kit / "notebooks").glob("*.ipynb"))
    assert students == sorted(p.name for p in (ROOT / "docs" / "notebooks").glob("*.ipynb"))
    assert not any("solutions" in name for name in students)
    assert len(list((kit / "instructor" / "solutions").glob("*.ipynb"))) == len(students)
    readme = (kit / "README.md").read_text(encoding="utf-8")
    for needed in (wheel, ".venv\\Scripts\\Activate.ps1", ". .venv/bin/activate", "3.11"):
        assert needed in readme
    for name in students:
        cells = json.loads((kit / "notebooks" / name).read_text(encoding="utf-8"))["cells"]
        assert f'FORMATION_BLOCKS_SOURCE = "{wheel}"' in "".join(cells[1]["source"])
        assert all(not c.get("outputs") for c in cells if c["cell_type"] == "code")
    assert background["imports_before"] != 0  # a bare Python: the package is not there
    run = background["run"]
    assert run.returncode == 0, run.stderr[-3000:]
    report = json.loads(run.stdout.splitlines()[-1])
    first, *others = students
    assert report[first]["setup"] == f"installing formation-blocks from {wheel}\n"
    for name in others:
        assert report[name]["setup"] == "", name  # installed by the first: nothing to do
    assert {name: r["errors"] for name, r in report.items() if r["errors"]} == {}


def binder_as_repo2docker_reads_it(folder: Path, run) -> dict | None:
    """pip install -r binder/requirements.txt at a fresh copy of the repository's files."""
    tracked = run(["git", "ls-files"], cwd=ROOT, capture_output=True, text=True).stdout.split()
    if not tracked:
        return None
    repo = folder / "repo"  # a fresh clone's files: no build/ from another build
    for name in tracked:
        (repo / name).parent.mkdir(parents=True, exist_ok=True)
        (repo / name).write_bytes((ROOT / name).read_bytes())
    env = _clean_env(folder)
    venv.create(folder / "venv", with_pip=True)
    python = str(folder / "venv" / "bin" / "python")
    pip = [python, "-m", "pip", "install", "-q", "-r", "binder/requirements.txt"]
    run(pip, check=True, capture_output=True, cwd=repo, env=env)
    where = run(
        [python, "-c", "import formation_blocks, ipywidgets, jupyterlab; print(formation_blocks.__file__)"],
        check=True, capture_output=True, text=True, cwd=folder, env=env,
    ).stdout  # fmt: skip
    kernel = [python, "-m", "ipykernel", "install", "--prefix", str(folder / "venv")]
    run([*kernel, "--name", "python3"], check=True, capture_output=True, env=env)
    env["JUPYTER_PATH"] = str(folder / "venv" / "share" / "jupyter")
    notebooks = run(
        [python, "-c", RUNNER, str(repo / "docs" / "notebooks"), "01_"],
        capture_output=True, text=True, cwd=folder, env=env,
    )  # fmt: skip
    return {"where": where, "run": notebooks}


@pytest.mark.slow
@pytest.mark.background(job=binder_as_repo2docker_reads_it)
def test_binder_requirements_install_what_the_notebooks_need(background):
    """As repo2docker reads them: pip install -r binder/requirements.txt at the repository root."""
    if background is None:
        pytest.skip("not a git checkout: cannot tell the source files from build leftovers")
    assert "site-packages" in background["where"]  # installed, not read from the checkout
    run = background["run"]
    assert run.returncode == 0, run.stderr[-3000:]
    report = json.loads(run.stdout.splitlines()[-1])
    assert report == {"01_one_quadrotor.ipynb": {"setup": "", "errors": []}}


def test_student_notebooks_point_at_the_wheel_without_outputs_or_solution_cells():
    from formation_blocks.analysis import InputError
    from formation_blocks.analysis.course_kit import student_notebook

    notebook = json.loads(
        (ROOT / "docs" / "notebooks" / "01_one_quadrotor.ipynb").read_text("utf-8")
    )
    notebook["cells"][2]["outputs"] = [{"output_type": "stream", "name": "stdout", "text": "x"}]
    notebook["cells"][2]["execution_count"] = 3
    notebook["cells"].append(
        {"cell_type": "code", "metadata": {"tags": ["solution"]}, "source": "1"}
    )
    student = student_notebook(notebook, "formation_blocks-0.1.0-py3-none-any.whl")
    setup = "".join(student["cells"][1]["source"])
    assert 'FORMATION_BLOCKS_SOURCE = "formation_blocks-0.1.0-py3-none-any.whl"' in setup
    assert setup.replace("formation_blocks-0.1.0-py3-none-any.whl", "") == "".join(
        notebook["cells"][1]["source"]
    )  # nothing else of the cell changes
    assert student["cells"][2]["outputs"] == [] and student["cells"][2]["execution_count"] is None
    assert len(student["cells"]) == len(notebook["cells"]) - 1  # the solution cell is gone
    with pytest.raises(InputError, match="no setup cell"):
        student_notebook({"cells": notebook["cells"][2:]}, "x.whl")
