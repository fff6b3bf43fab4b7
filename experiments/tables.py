"""Plain-text tables of experiment records for the terminal."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any


def _cell(value: Any, digits: int) -> str:
    if value is None:
        return "-"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, float):
        return f"{value:.{digits}g}"
    return str(value)


def format_table(
    records: Sequence[dict[str, Any]], columns: Sequence[tuple[str, str]], digits: int = 4
) -> str:
    """Rows of ``records`` under ``columns`` = [(key, header), ...], right-aligned."""
    cells = [[_cell(r.get(key), digits) for key, _ in columns] for r in records]
    headers = [header for _, header in columns]
    widths = [max([len(h)] + [len(row[i]) for row in cells]) for i, h in enumerate(headers)]
    lines = ["  ".join(h.rjust(w) for h, w in zip(headers, widths, strict=True))]
    lines.append("  ".join("-" * w for w in widths))
    lines.extend("  ".join(c.rjust(w) for c, w in zip(row, widths, strict=True)) for row in cells)
    return "\n".join(lines)
