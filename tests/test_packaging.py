"""How the package installs: the studies live under formation_blocks, not as top-level ``analysis``."""

import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest


def _probe(code: str, cwd) -> str:
    proc = subprocess.run(
        [sys.executable, "-c", code], cwd=cwd, capture_output=True, text=True, check=True
    )
    return proc.stdout.strip()


def test_no_top_level_analysis_module_is_installed(tmp_path):
    # run outside the repository so the source folder is not on sys.path
    assert _probe("import importlib.util as u; print(u.find_spec('analysis'))", tmp_path) == "None"


def fresh_imports(folder, run) -> list[str]:
    """One fresh interpreter outside the repository: the library, then the studies (a
    background job, tests/background_jobs.py)."""
    code = (
        "import sys, formation_blocks as fb;"
        "print(sorted(m for m in sys.modules if m.startswith('formation_blocks.analysis')));"
        "import formation_blocks.analysis.chapter5 as c, formation_blocks.analysis.cli as k;"
        "print(c.__name__, k.main.__module__)"
    )
    proc = run(
        [sys.executable, "-c", code], cwd=folder, capture_output=True, text=True, check=True
    )
    return proc.stdout.strip().splitlines()


@pytest.mark.background(job=fresh_imports)
def test_studies_install_under_the_package_namespace(background):
    assert background[1] == "formation_blocks.analysis.chapter5 formation_blocks.analysis.cli"


@pytest.mark.background(job=fresh_imports)
def test_library_modules_do_not_import_the_studies(background):
    assert background[0] == "[]"


@pytest.mark.slow
def test_the_wheel_holds_every_module_of_the_source(tmp_path):
    """pyproject lists the packages explicitly: a new subpackage (diagram_view/) missing there
    works in an editable install and breaks every real one (a hosted notebook's pip install)."""
    root = Path(__file__).resolve().parents[1]
    tracked = subprocess.run(
        ["git", "ls-files"], cwd=root, check=True, capture_output=True, text=True
    ).stdout.split()
    if not tracked:
        pytest.skip("not a git checkout: cannot tell the source files from build leftovers")
    clean = tmp_path / "src"  # only the tracked files: no build/ left over from another build
    for name in tracked:
        (clean / name).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(root / name, clean / name)
    subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", str(tmp_path), str(clean)],
        check=True, capture_output=True, text=True,
    )  # fmt: skip
    (wheel,) = tmp_path.glob("formation_blocks-*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    source = {n for n in tracked if n.startswith("formation_blocks/") and n.endswith(".py")} | {
        "formation_blocks/" + n for n in tracked if n.startswith("analysis/") and n.endswith(".py")
    }
    assert source <= names, sorted(source - names)


def test_every_subpackage_is_listed_for_the_wheel():
    """pyproject lists the packages one by one: a new folder must be added there too."""
    import tomllib
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    listed = set(
        tomllib.loads((root / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"]
    )
    found = {
        ".".join(p.parent.relative_to(root).parts)
        for p in (root / "formation_blocks").rglob("__init__.py")
    }
    assert found - listed == set(), f"add to [tool.setuptools] packages: {sorted(found - listed)}"
