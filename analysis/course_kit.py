"""What a lecturer hands out: ``formation-blocks course-kit --out KIT [--solutions]``.

Built from a checkout of the repository (the notebooks and the site are not in the
installed package), the kit holds

``notebooks/``
    the seven teaching notebooks with their outputs cleared, and the package's wheel
    beside them; each notebook's setup cell points at that wheel
    (``FORMATION_BLOCKS_SOURCE = "formation_blocks-<version>-py3-none-any.whl"``), so
    on a hosted service it installs the package from the uploaded wheel, and where
    the package is installed it does nothing;
``site.zip``
    the offline documentation site, built as ``docs/check.sh`` builds it (every
    notebook executed, warnings are errors), without the solutions unless
    ``--solutions`` (skipped with ``--no-site``);
``instructor/solutions/``
    the worked solutions, outputs cleared, apart from what students get;
``README.md``
    the students' setup on Linux, macOS and Windows and on a hosted notebook service.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

from . import InputError, atomic_output_dir

__all__ = ["add_arguments", "build_kit", "main", "repository_root", "student_notebook"]

PRODUCTS = ("README.md", "notebooks/", "instructor/", "site.zip")
SOURCE_LINE = re.compile(r'^FORMATION_BLOCKS_SOURCE = ".*?"', re.M)


def repository_root() -> Path:
    """The checkout this package runs from; an InputError where it is installed from a wheel."""
    import formation_blocks

    root = Path(formation_blocks.__file__).resolve().parents[1]
    if not ((root / "pyproject.toml").is_file() and (root / "docs" / "notebooks").is_dir()):
        raise InputError(
            "course-kit builds from a checkout of the repository (it needs docs/notebooks/): "
            "clone it, pip install -e . there, and run the command again"
        )
    return root


_NOT_SOURCE = shutil.ignore_patterns(
    ".git", ".venv", "build", "dist", "*.egg-info", "__pycache__", "_build", "jupyter_execute"
)


def _source_copy(root: Path, dest: Path) -> Path:
    """The checkout's source files in ``dest``: git's tracked files, else all but build output.

    A wheel built in the checkout itself would take in what an earlier build left in
    ``build/`` (modules since moved or deleted).
    """
    listed = subprocess.run(["git", "ls-files"], cwd=root, capture_output=True, text=True)
    names = listed.stdout.split() if listed.returncode == 0 else []
    if not names:
        return Path(shutil.copytree(root, dest, ignore=_NOT_SOURCE))
    for name in names:
        if (root / name).is_file():
            (dest / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(root / name, dest / name)
    return dest


def build_wheel(root: Path, dest: Path) -> Path:
    """``pip wheel --no-deps`` of the checkout's source files into ``dest``; the wheel's path."""
    dest.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="fb-kit-") as tmp:
        source = _source_copy(root, Path(tmp) / "src")
        cmd = [sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", str(dest)]
        out = subprocess.run([*cmd, str(source)], capture_output=True, text=True)
    wheels = sorted(dest.glob("formation_blocks-*.whl"))
    if out.returncode or len(wheels) != 1:
        said = (out.stderr.strip().splitlines() or ["no wheel written"])[-1]
        raise InputError(f"pip could not build the wheel of {root}: {said}")
    return wheels[0]


def student_notebook(notebook: dict, source: str) -> dict:
    """``notebook`` with its outputs cleared and its setup cell pointing at ``source``.

    Cells tagged ``solution`` are left out.
    """
    cells = []
    for cell in notebook["cells"]:
        if "solution" in cell.get("metadata", {}).get("tags", []):
            continue
        cell = dict(cell)
        if cell["cell_type"] == "code":
            cell["outputs"], cell["execution_count"] = [], None
            text = "".join(cell["source"])
            if SOURCE_LINE.search(text):
                text = SOURCE_LINE.sub(f"FORMATION_BLOCKS_SOURCE = {json.dumps(source)}", text, 1)
                cell["source"] = text.splitlines(keepends=True)
        cells.append(cell)
    if not any(SOURCE_LINE.search("".join(c["source"])) for c in cells):
        raise InputError("a notebook has no setup cell (FORMATION_BLOCKS_SOURCE line) to point")
    return {**notebook, "cells": cells}


def _copy_notebooks(folder: Path, dest: Path, source: str) -> list[str]:
    dest.mkdir(parents=True, exist_ok=True)
    names = []
    for path in sorted(folder.glob("*.ipynb")):
        notebook = json.loads(path.read_text(encoding="utf-8"))
        text = json.dumps(student_notebook(notebook, source), indent=1, ensure_ascii=False)
        (dest / path.name).write_text(text + "\n", encoding="utf-8")
        names.append(path.name)
    return names


def build_site(root: Path, dest: Path, solutions: bool) -> Path:
    """The site as ``docs/check.sh`` builds it, zipped into ``dest``/site.zip."""
    try:
        import myst_nb  # noqa: F401
        import sphinx  # noqa: F401
    except ImportError as err:
        raise InputError(
            "the site needs the docs extra (pip install -e '.[docs]'); or pass --no-site"
        ) from err
    html = dest / "_site" / "formation-blocks-site"
    env = {**os.environ, "FORMATION_BLOCKS_DOCS_SOLUTIONS": "1" if solutions else "0"}
    env.pop("MPLBACKEND", None)
    cmd = [sys.executable, "-m", "sphinx", "-W", "--keep-going", "-q", "-b", "html"]
    out = subprocess.run(
        [*cmd, str(root / "docs"), str(html)], capture_output=True, text=True, env=env
    )
    if out.returncode:
        said = (out.stderr.strip().splitlines() or ["sphinx failed"])[-1]
        raise InputError(f"the documentation build failed: {said}")
    archive = shutil.make_archive(str(dest / "site"), "zip", html.parent, html.name)
    shutil.rmtree(dest / "_site")
    return Path(archive)


README = """# formation-blocks: the course notebooks

This folder holds the course's {count} notebooks and the formation-blocks package they
use, as one file: `notebooks/{wheel}`. You need Python 3.11 or newer.

## On your own computer

Make an environment in this folder and install the package with the notebook tools.

Linux and macOS (a terminal, in this folder):

```sh
python3 -m venv .venv
. .venv/bin/activate
pip install "notebooks/{wheel}[notebooks]"
jupyter lab notebooks/
```

Windows (PowerShell, in this folder):

```powershell
py -3 -m venv .venv
.venv\\Scripts\\Activate.ps1
pip install "notebooks/{wheel}[notebooks]"
jupyter lab notebooks/
```

(In the Windows command prompt, `cmd.exe`, the activation line is
`.venv\\Scripts\\activate.bat`. If PowerShell refuses to run the script, run
`Set-ExecutionPolicy -Scope CurrentUser RemoteSigned` once.) pip downloads the
package's dependencies (python-control, CasADi, NumPy, SciPy, matplotlib, ...) from
the Python package index; after that the notebooks work offline.

Each notebook has a collapsed setup cell below its title. Where the package is
installed, as here, it does nothing.

## On a hosted notebook service (Colab, a JupyterHub)

Upload the notebook *and* `notebooks/{wheel}` into the same folder, then run the
notebook from the top: its setup cell installs the package from the wheel. If your
lecturer put the wheel on the web, open the setup cell and put its URL in the line
`FORMATION_BLOCKS_SOURCE = "..."` instead.

A C compiler is not needed: with one (gcc, clang) some long runs are faster; the
results are the same.

{site}"""

SITE = """## The documentation

`site.zip` is the course's documentation as a web site that works offline: unzip it
and open `formation-blocks-site/index.html` in a browser.
"""


def build_kit(out_dir, solutions: bool = False, site: bool = True) -> dict:
    """Write the kit into ``out_dir`` (all or nothing); what it holds, as a dict."""
    root = repository_root()
    with atomic_output_dir(out_dir, PRODUCTS) as tmp:
        wheel = build_wheel(root, tmp / "notebooks")
        notebooks = _copy_notebooks(root / "docs" / "notebooks", tmp / "notebooks", wheel.name)
        answers = _copy_notebooks(
            root / "docs" / "solutions", tmp / "instructor" / "solutions", wheel.name
        )
        shutil.copy2(wheel, tmp / "instructor" / "solutions" / wheel.name)
        if site:
            build_site(root, tmp, solutions)
        (tmp / "README.md").write_text(
            README.format(count=len(notebooks), wheel=wheel.name, site=SITE if site else ""),
            encoding="utf-8",
        )
    return {
        "wheel": f"notebooks/{wheel.name}",
        "notebooks": notebooks,
        "solutions": answers,
        "site": "site.zip" if site else None,
        "site_has_solutions": bool(site and solutions),
    }


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """``--out KIT``, ``--solutions``, ``--no-site``."""
    parser.add_argument("--out", required=True, help="folder to write the kit into")
    parser.add_argument(
        "--solutions", action="store_true", help="put the worked solutions into the site too"
    )
    parser.add_argument(
        "--no-site",
        action="store_true",
        help="leave out site.zip (its build executes every notebook)",
    )


def main(args: argparse.Namespace) -> int:
    """Build the kit and say what is in it."""
    kit = build_kit(args.out, solutions=args.solutions, site=not args.no_site)
    print(f"course kit in {args.out}:")
    print(f"  {kit['wheel']} and {len(kit['notebooks'])} student notebooks in notebooks/")
    print(f"  {len(kit['solutions'])} solutions in instructor/solutions/ (not for students)")
    if kit["site"]:
        also = "with" if kit["site_has_solutions"] else "without"
        print(f"  site.zip: the offline site, {also} the solutions")
    print("  README.md: the students' setup (Linux, macOS, Windows, hosted)")
    return 0
