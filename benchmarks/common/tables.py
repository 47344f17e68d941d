"""Tables and timing for the benchmark scripts: group means, cell formats, text tables, figures.

Owns :func:`mean_rows`, :func:`format_cell` (the one ``–``/yes/no convention the report
shares), :func:`format_table`, :func:`timed` and :func:`downsample` (the maps the report
draws its figures from).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

__all__ = ["downsample", "format_cell", "format_table", "mean_rows", "timed"]


def mean_rows(rows: Sequence[dict[str, Any]], by: Sequence[str], keys: Sequence[str]) -> list[dict[str, Any]]:
    """Average ``keys`` over the rows sharing the values of ``by`` (NaN/None ignored).

    Parameters
    ----------
    rows : sequence of dict
    by : sequence of str
        Grouping columns, in the order of first appearance.
    keys : sequence of str
        Numeric columns to average; booleans average to a fraction.

    Returns
    -------
    list of dict
        One row per group with the ``by`` columns, each key's mean (None when no finite
        value) and ``n`` (rows in the group).
    """
    groups: dict[tuple[Any, ...], list[dict[str, Any]]] = {}
    for row in rows:
        groups.setdefault(tuple(row.get(k) for k in by), []).append(row)
    out = []
    for group, members in groups.items():
        mean: dict[str, Any] = dict(zip(by, group, strict=True))
        for key in keys:
            values = [float(m[key]) for m in members if isinstance(m.get(key), (int, float, bool, np.number))]
            finite = [v for v in values if math.isfinite(v)]
            mean[key] = float(np.mean(finite)) if finite else None
        mean["n"] = len(members)
        out.append(mean)
    return out


def format_cell(value: Any, fmt: str) -> str:
    """Format a table cell; None/NaN print as ``–``."""
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "–"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, (int, float, np.number)) and fmt:
        return format(value, fmt)
    return str(value)


def format_table(rows: Sequence[dict[str, Any]], columns: Sequence[tuple[str, str, str]]) -> str:
    """Render rows as a fixed-width text table.

    Parameters
    ----------
    rows : sequence of dict
    columns : sequence of (key, label, format spec)

    Returns
    -------
    str
    """
    cells = [[format_cell(r.get(key), fmt) for key, _, fmt in columns] for r in rows]
    widths = [max([len(label), *(len(c[i]) for c in cells)]) for i, (_, label, _) in enumerate(columns)]
    lines = ["  ".join(label.rjust(w) for (_, label, _), w in zip(columns, widths, strict=True))]
    lines.append("-" * len(lines[0]))
    lines += ["  ".join(c.rjust(w) for c, w in zip(cell, widths, strict=True)) for cell in cells]
    return "\n".join(lines)


def timed(fn: Callable[[], Any]) -> tuple[Any, float]:
    """Call ``fn`` and return ``(result, seconds)``."""
    start = time.perf_counter()
    result = fn()
    return result, time.perf_counter() - start


def downsample(image: np.ndarray, width: int, decimals: int = 2) -> list[list[float | None]]:
    """Shrink a float map to about ``width`` columns (nearest, NaN kept) as rounded nested lists.

    Used for the report's figures, which are drawn from the results JSON only.

    Parameters
    ----------
    image : (H, W) float
    width : int
    decimals : int
        Rounding of the values.

    Returns
    -------
    list of list
        (h, w) values, None where not finite.
    """
    h, w = image.shape
    step = max(1, round(w / width))
    small = np.asarray(image[step // 2 :: step, step // 2 :: step], dtype=np.float64)
    rounded = np.round(small, decimals)
    return [[float(v) if math.isfinite(v) else None for v in row] for row in rounded]
