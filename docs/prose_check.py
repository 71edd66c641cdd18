"""Check that the numbers a notebook's prose states are the numbers its code computes.

A markdown cell lists the numbers it states in its metadata, each with the Python
expression that computes it in the notebook::

    "metadata": {"check": {"157": "c_thesis[3]", "1.56": "alpha_heavy"}}

The key is the number exactly as the prose writes it; it must occur in the cell as a
number of its own. Its digits are the stated precision: "157" asserts that the value
rounds to 157, "1.56" that it lies within 0.005 of 1.56, "2e-10" within 0.5e-10.

``with_checks`` returns a copy of a notebook with one code cell (tagged ``remove-cell``,
so it does not show on the site) before the next markdown cell after each checked one:
after the exercise's code has run, it evaluates every expression and fails with a
message naming the number and the value when they disagree. The documentation build
inserts these cells (docs/conf.py), so a solution whose prose and output disagree fails
the build; nothing is added to the ``.ipynb`` files that students and lecturers open.
"""

from __future__ import annotations

import json
import re

KEY = "check"
_NUMBER = re.compile(r"^-?(\d+)(?:\.(\d+))?(?:e([-+]?\d+))?$")


def tolerance(text: str) -> float:
    """Half a unit of the last digit ``text`` states: "157" -> 0.5, "1.56" -> 0.005."""
    match = _NUMBER.match(text)
    if match is None:
        raise ValueError(f"{text!r} is not a number as the prose writes one (157, 1.56, 2e-10)")
    decimals = len(match.group(2) or "")
    exponent = int(match.group(3) or 0)
    return 0.5 * 10.0 ** (exponent - decimals)


def occurs(text: str, prose: str) -> bool:
    """Whether ``text`` occurs in ``prose`` as a number of its own (not part of a longer one)."""
    return re.search(rf"(?<![\d.]){re.escape(text)}(?!\d|\.\d)", prose) is not None


def problems(cell: dict) -> list[str]:
    """What is wrong with a markdown cell's check metadata, without running anything."""
    checks = cell.get("metadata", {}).get(KEY, {})
    prose = "".join(cell["source"])
    out = []
    for text, expression in checks.items():
        try:
            tolerance(text)
        except ValueError as exc:
            out.append(str(exc))
            continue
        if not occurs(text, prose):
            out.append(f"{text!r} is checked but the prose does not state it")
        try:
            compile(expression, "<check>", "eval")
        except SyntaxError:
            out.append(f"{expression!r} (for {text!r}) is not a Python expression")
    return out


def check_code(checks: dict[str, str], where: str) -> str:
    """The code of a cell that asserts every stated number of one markdown cell."""
    items = {text: (expression, tolerance(text)) for text, expression in checks.items()}
    return (
        "# inserted by the documentation build (docs/prose_check.py): the prose's numbers\n"
        f"for _text, (_expr, _tol) in {items!r}.items():\n"
        "    _value = float(eval(_expr))\n"
        "    assert abs(_value - float(_text)) <= _tol * (1 + 1e-9), (\n"
        f"        f'{where} states {{_text}}, but {{_expr}} is {{_value:.6g}}: fix the prose or the code')\n"
    )


def with_checks(notebook: dict, name: str = "notebook") -> dict:
    """A copy of ``notebook`` with a check cell after the code of each checked markdown cell."""
    cells = [dict(c) for c in notebook["cells"]]
    out, pending, code_since = [], [], False
    for k, cell in enumerate(cells):
        if cell["cell_type"] == "markdown" and pending and code_since:
            out += pending
            pending = []
        code_since = code_since or cell["cell_type"] == "code"
        out.append(cell)
        checks = cell.get("metadata", {}).get(KEY) if cell["cell_type"] == "markdown" else None
        if checks:
            bad = problems(cell)
            if bad:
                raise ValueError(f"{name}, markdown cell {k}: " + "; ".join(bad))
            code_since = False
            pending.append(
                {
                    "cell_type": "code",
                    "execution_count": None,
                    "id": f"prose-check-{k}",
                    "metadata": {"tags": ["remove-cell"]},
                    "outputs": [],
                    "source": check_code(checks, f"{name}, markdown cell {k}"),
                }
            )
    return {**notebook, "cells": out + pending}


def with_checks_json(text: str, name: str = "notebook") -> str:
    """``with_checks`` on a notebook's JSON text; unchanged text when nothing is checked."""
    notebook = json.loads(text)
    if not any(c.get("metadata", {}).get(KEY) for c in notebook["cells"]):
        return text
    return json.dumps(with_checks(notebook, name), ensure_ascii=False)
