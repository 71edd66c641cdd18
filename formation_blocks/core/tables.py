"""Markdown tables: the one writer behind every summary, report and generated docs table.

Used by the scenario key reference (``docs/scenarios.md``), ``summary.md`` of
``formation-blocks simulate``, the Chapter 5 report and table, the
convergence study and the network study.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence

__all__ = ["markdown_table"]


def markdown_table(
    header: Sequence[str],
    rows: Iterable[Sequence],
    cell: Callable[[object], str] = str,
    align: bool = False,
) -> list[str]:
    """The lines of a markdown table: the header, the separator, one line per row.

    Parameters
    ----------
    header : sequence of str
        Column titles.
    rows : iterable of sequences
        One entry per column each; strings are written as they are, anything
        else through ``cell``.
    cell : callable, optional
        Text of a value that is not a string (default ``str``).
    align : bool, optional
        Pad the columns to one width, for reading in a terminal.

    Returns
    -------
    list of str

    Raises
    ------
    ValueError
        If a row does not have one entry per column.

    Examples
    --------
    >>> print("\\n".join(markdown_table(["x", "y"], [[1, "a|b"]])))
    | x | y |
    |---|---|
    | 1 | a\\|b |
    """
    cells = [[_escape(c) for c in header]]
    for k, row in enumerate(rows, start=1):
        row = list(row)
        if len(row) != len(header):
            raise ValueError(f"row {k} has {len(row)} entries for {len(header)} columns")
        cells.append([_escape(c if isinstance(c, str) else cell(c)) for c in row])
    widths = [max(len(r[k]) for r in cells) if align else 1 for k in range(len(header))]

    def line(r: list[str]) -> str:
        return "| " + " | ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)) + " |"

    rule = "|" + "|".join("-" * (w + 2) if align else "---" for w in widths) + "|"
    return [line(cells[0]), rule, *(line(r) for r in cells[1:])]


def _escape(text: str) -> str:
    """A cell's text with its pipes escaped and its line breaks as spaces."""
    return str(text).replace("|", "\\|").replace("\n", " ")
