"""Markdown tables: the one way the report and the pipeline's steps write a table.

Kept apart from :mod:`workbench.report.markdown`, importing only the workbench's errors, so that a
step that writes a table imports nothing else of the report (a step's cache key covers its import
closure).
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence

from ..core.errors import ParameterError

__all__ = ["ALIGN_RULES", "markdown_table"]

#: Separator cell per alignment code: ``l`` left (Markdown's default), ``r`` right, ``c`` centre.
ALIGN_RULES = {"l": "---", "r": "---:", "c": ":---:"}


def _line(cells: Sequence[str]) -> str:
    return "| " + " | ".join(cells) + " |"


def _cell(value, where: str) -> str:
    text = str(value)
    if "\n" in text or "\r" in text:
        raise ParameterError(f"{where} = {text!r} holds a line break; a Markdown table cell must be one line")
    return text.replace("|", "\\|")


def markdown_table(header: Sequence, rows: Iterable[Sequence], align: str | None = None) -> list[str]:
    """The lines of a Markdown (GitHub) table.

    Parameters
    ----------
    header : sequence
        Column titles; each is turned into text with ``str``.
    rows : iterable of sequence
        One sequence of cells per row, as many as ``header``; cells are turned into text with
        ``str`` (format numbers before), a ``|`` in a cell is escaped.
    align : str or None, optional
        One code per column from :data:`ALIGN_RULES` (``"lrr"``: the first column left, the others
        right); ``None`` (default) aligns every column left.

    Returns
    -------
    list of str
        The header line, the separator line and one line per row, without line ends:
        ``"\\n".join(...)`` is the table.

    Raises
    ------
    ParameterError
        If a row or ``align`` does not have one entry per column, an alignment code is unknown or
        a cell holds a line break.

    Examples
    --------
    >>> print("\\n".join(markdown_table(["level", "v_out"], [["ideal", "+0.12 %"]], align="lr")))
    | level | v_out |
    |---|---:|
    | ideal | +0.12 % |
    """
    head = [_cell(h, f"header[{k}]") for k, h in enumerate(header)]
    n = len(head)
    if n == 0:
        raise ParameterError("header is empty; a table needs at least one column")
    codes = "l" * n if align is None else align
    if not isinstance(codes, str) or len(codes) != n:
        raise ParameterError(f"align = {align!r} must be a string of {n} codes, one per column")
    bad = sorted(set(codes) - set(ALIGN_RULES))
    if bad:
        raise ParameterError(f"align = {align!r} holds {', '.join(map(repr, bad))}; allowed codes: "
                             + ", ".join(ALIGN_RULES))
    lines = [_line(head), "|" + "|".join(ALIGN_RULES[c] for c in codes) + "|"]
    for i, row in enumerate(rows):
        cells = [_cell(c, f"rows[{i}][{k}]") for k, c in enumerate(row)]
        if len(cells) != n:
            raise ParameterError(f"rows[{i}] has {len(cells)} cells; the header has {n} columns")
        lines.append(_line(cells))
    return lines
