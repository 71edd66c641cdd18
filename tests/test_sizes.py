"""Sizes a reader can hold: no module over 800 lines, no function over 120 lines of code.

A function may be longer only if its docstring says why, in a paragraph that starts
``Why this long:``. Lines of code exclude blank lines, comment-only lines and the
docstring. Both rules hold for the library (``formation_blocks/``) and for the studies
and the command line (``analysis/``).
"""

from __future__ import annotations

import ast
import textwrap
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
MAX_MODULE_LINES = 800
MAX_FUNCTION_CODE = 120
EXCUSE = "Why this long:"


def code_lines(source: str) -> list[tuple[str, int]]:
    """``(qualified name, lines of code)`` of every function in ``source`` over the limit."""
    lines = source.splitlines()
    long = []

    def visit(node, prefix: str) -> None:
        for child in ast.iter_child_nodes(node):
            if isinstance(child, ast.FunctionDef | ast.AsyncFunctionDef | ast.ClassDef):
                name = f"{prefix}{child.name}"
                if not isinstance(child, ast.ClassDef):
                    doc = ast.get_docstring(child)
                    first = child.body[0]
                    start = first.end_lineno + 1 if doc is not None else first.lineno
                    body = lines[start - 1 : child.end_lineno]
                    count = sum(1 for s in body if s.strip() and not s.strip().startswith("#"))
                    if count > MAX_FUNCTION_CODE and EXCUSE not in (doc or ""):
                        long.append((name, count))
                visit(child, f"{name}.")

    visit(ast.parse(source), "")
    return long


def _python_files(*folders: str) -> list[Path]:
    return sorted(p for folder in folders for p in (ROOT / folder).rglob("*.py"))


def test_no_module_is_over_800_lines():
    big = {
        str(p.relative_to(ROOT)): n
        for p in _python_files("formation_blocks", "analysis")
        if (n := len(p.read_text(encoding="utf-8").splitlines())) > MAX_MODULE_LINES
    }
    assert big == {}, f"split these modules (at most {MAX_MODULE_LINES} lines): {big}"


def test_no_function_is_over_120_lines_of_code_unless_its_docstring_says_why():
    long = {
        f"{p.relative_to(ROOT)}:{name}": n
        for p in _python_files("formation_blocks", "analysis")
        for name, n in code_lines(p.read_text(encoding="utf-8"))
    }
    assert long == {}, (
        f"split these functions into named steps (at most {MAX_FUNCTION_CODE} lines of "
        f"code), or say why in a docstring paragraph starting {EXCUSE!r}: {long}"
    )


def test_the_counter_finds_a_long_function_and_accepts_a_reason():
    body = "\n".join(f"    x{k} = {k}  # a comment" for k in range(MAX_FUNCTION_CODE + 1))
    long = f'def f():\n    """A function."""\n\n    # only a comment\n{body}\n'
    assert code_lines(long) == [("f", MAX_FUNCTION_CODE + 1)]
    nested = "class C:\n" + textwrap.indent(long, "    ")
    assert code_lines(nested) == [("C.f", MAX_FUNCTION_CODE + 1)]
    excused = long.replace('"""A function."""', f'"""A function.\n\n    {EXCUSE} a table."""')
    assert code_lines(excused) == []
    short = "\n".join(long.splitlines()[:-1]) + "\n"  # one line of code fewer: at the limit
    assert code_lines(short) == []
