"""How the package installs: the studies live under formation_blocks, not as top-level ``analysis``."""

import subprocess
import sys


def _probe(code: str, cwd) -> str:
    proc = subprocess.run(
        [sys.executable, "-c", code], cwd=cwd, capture_output=True, text=True, check=True
    )
    return proc.stdout.strip()


def test_no_top_level_analysis_module_is_installed(tmp_path):
    # run outside the repository so the source folder is not on sys.path
    assert _probe("import importlib.util as u; print(u.find_spec('analysis'))", tmp_path) == "None"


def test_studies_install_under_the_package_namespace(tmp_path):
    code = (
        "import formation_blocks.analysis.chapter5 as c, formation_blocks.analysis.cli as k;"
        "print(c.__name__, k.main.__module__)"
    )
    assert _probe(code, tmp_path) == (
        "formation_blocks.analysis.chapter5 formation_blocks.analysis.cli"
    )


def test_library_modules_do_not_import_the_studies(tmp_path):
    code = (
        "import sys, formation_blocks as fb;"
        "print(sorted(m for m in sys.modules if m.startswith('formation_blocks.analysis')))"
    )
    assert _probe(code, tmp_path) == "[]"
