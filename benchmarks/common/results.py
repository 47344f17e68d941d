"""Benchmark result files: ``benchmarks/results/<name>.json`` with the machine's facts and load.

Owns :func:`write_results` (meta, NaN → null, compact figure arrays, atomic replace),
:func:`load_results` and :func:`machine_facts` (so figures measured under load say so).
"""

from __future__ import annotations

import json
import math
import os
import platform
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from benchmarks.common.paths import RESULTS_DIR, ROOT
from services.worker.pipeline.jsonio import to_jsonable

__all__ = ["load_results", "machine_facts", "write_results"]


def machine_facts() -> dict[str, Any]:
    """Describe the machine and its current load (other engineers share the cores).

    Returns
    -------
    dict
        ``cpus``, ``loadavg_1m/5m/15m``, ``python``, ``platform``, ``commit``, ``loaded``
        (True when the 1-minute load exceeds the core count: absolute timings are then
        pessimistic, ratios measured in one run still hold).
    """
    load = os.getloadavg()
    cpus = os.cpu_count() or 1
    try:
        commit = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True, check=False
        ).stdout.strip()
    except OSError:
        commit = ""
    return {
        "cpus": cpus,
        "loadavg_1m": round(load[0], 2),
        "loadavg_5m": round(load[1], 2),
        "loadavg_15m": round(load[2], 2),
        "loaded": load[0] > cpus,
        "python": sys.version.split()[0],
        "platform": platform.platform(),
        "commit": commit,
    }


def write_results(name: str, payload: dict[str, Any], *, quick: bool, started: float, out: Path | None = None) -> Path:
    """Write ``payload`` (with ``meta``) to ``benchmarks/results/<name>.json``.

    Parameters
    ----------
    name : str
        Benchmark name (file stem).
    payload : dict
        Tables and figures; numpy values are converted, NaN becomes null.
    quick : bool
        Whether this was the ``--quick`` variant.
    started : float
        ``time.perf_counter()`` at the start of the run (for the wall time).
    out : Path, optional
        Another file to write instead.

    Returns
    -------
    Path
        The file written.
    """
    path = out or RESULTS_DIR / f"{name}.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    meta = {
        "benchmark": name,
        "quick": quick,
        "wall_seconds": round(time.perf_counter() - started, 2),
        "finished": time.strftime("%Y-%m-%d %H:%M:%S"),
        **machine_facts(),
    }
    data = _nan_to_none(to_jsonable({"meta": meta, **payload}))
    figures = data.pop("figures", None)
    text = json.dumps(data, indent=1, allow_nan=False)
    if figures is not None:
        # Figure arrays are written compactly: one value per line would multiply the file size.
        text = (
            text[: text.rstrip().rfind("}")].rstrip()
            + ',\n "figures": '
            + json.dumps(figures, separators=(",", ":"), allow_nan=False)
            + "\n}"
        )
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(text + "\n", encoding="utf-8")
    tmp.replace(path)
    print(f"wrote {path.relative_to(ROOT) if path.is_relative_to(ROOT) else path}", flush=True)
    return path


def load_results(name: str, results_dir: Path = RESULTS_DIR) -> Any:
    """Read ``<results_dir>/<name>.json`` (usually a dict); None when the benchmark has not been run."""
    path = results_dir / f"{name}.json"
    if not path.is_file():
        return None
    return json.loads(path.read_text(encoding="utf-8"))


def _nan_to_none(value: Any) -> Any:
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _nan_to_none(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_nan_to_none(v) for v in value]
    return value
