"""Markdown and plotting helpers shared by the report's sections.

Owns the table writer (:func:`md_table`, :func:`cells`), a section's opening lines
(:func:`opening`: its heading, then the load line of :func:`load_note` or the "not run" note of
:func:`missing`), the method colours of every plot, and matplotlib's Agg set-up and figure saving.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks.common.tables import format_cell

__all__ = [
    "METHOD_COLOURS",
    "cells",
    "cloud_source",
    "load_note",
    "md_table",
    "method_colour",
    "missing",
    "nan_grid",
    "opening",
    "pyplot",
    "save_figure",
    "times_ratio",
]

METHOD_COLOURS = {
    "sgbm": "#9a9a9a",
    "sgbm-wls": "#6f6f6f",
    "sgbm-refined": "#c8553d",
    "mccnn": "#3d7cc8",
    "psmnet": "#6a4cad",
    "raft": "#2e9e6b",
    "alpha": "#9a9a9a",
    "poisson": "#6f6f6f",
    "hybrid": "#b0a070",
    "diffusion": "#3d7cc8",
    "terrain": "#c8553d",
}


def md_table(headers: Sequence[str], rows: Sequence[Sequence[str]]) -> list[str]:
    """Markdown table lines."""
    out = ["| " + " | ".join(headers) + " |", "| " + " | ".join("---" for _ in headers) + " |"]
    out += ["| " + " | ".join(row) + " |" for row in rows]
    return out + [""]


def cells(values: dict[str, Any] | None, cols: Sequence[tuple[str, str, str]]) -> list[str]:
    """Format one row's metric cells (– where missing)."""
    values = values or {}
    return [format_cell(values.get(key), fmt) for key, _, fmt in cols]


def load_note(data: dict[str, Any] | None) -> str:
    """One line saying when, how loaded and how long a benchmark ran."""
    if not data or "meta" not in data:
        return ""
    m = data["meta"]
    loaded = " — **machine loaded**: absolute times are pessimistic, ratios within the run hold" if m["loaded"] else ""
    quick = " (quick variant)" if m.get("quick") else ""
    return (
        f"_Measured {m['finished']}{quick}, commit {m['commit']}, {m['cpus']} cores, load average "
        f"{m['loadavg_1m']} (1 min) at the end, {m['wall_seconds']:.0f} s wall{loaded}._\n"
    )


def missing(name: str) -> list[str]:
    """Lines saying that a benchmark's results file is missing."""
    return [f"_Not run: `benchmarks/results/{name}.json` is missing (run `make bench`)._", ""]


def opening(heading: str, data: dict[str, Any] | None, name: str) -> list[str]:
    """Open a section: its heading, then the load line of ``data``.

    When ``data`` is None (the benchmark has not run) the note that ``results/<name>.json`` is
    missing stands in place of the load line, and the section ends there.
    """
    return [heading, "", *(missing(name) if data is None else [load_note(data)])]


def method_colour(method: str) -> str:
    """Plot colour of a stereo or completion method (dark grey for an unknown one)."""
    return METHOD_COLOURS.get(method, "#444444")


def nan_grid(values: Any) -> np.ndarray:
    """A downsampled map from its JSON nested lists (None → NaN)."""
    return np.array([[np.nan if v is None else v for v in row] for row in values], dtype=np.float64)


def pyplot() -> Any:
    """Matplotlib's pyplot on the Agg backend (imported on first use)."""
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib import pyplot as plt

    return plt


def save_figure(fig: Any, img_dir: Path, name: str) -> str:
    """Write a figure to ``img_dir/name``, close it, and return its path relative to the document."""
    img_dir.mkdir(parents=True, exist_ok=True)
    fig.savefig(img_dir / name, dpi=110, bbox_inches="tight")
    pyplot().close(fig)
    return f"img/{name}"


def cloud_source(row: dict[str, Any]) -> tuple[bool, str]:
    """(is it our configuration, the cloud's description) from a ``"<whose>: <description>"`` label."""
    whose, _, text = str(row["cloud"]).partition(": ")
    return whose == "marsprint", text


def times_ratio(a: float | None, b: float | None) -> str:
    """``a / b`` as ``"x.x×"`` (``–`` when either is missing or b is 0)."""
    if a is None or b is None or not b:
        return "–"
    return f"{a / b:.1f}×"
