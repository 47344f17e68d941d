"""Helpers shared by the command modules: progress on stderr, output directories, JSON."""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np
import numpy.typing as npt

from services.worker.pipeline.jsonio import write_json
from services.worker.pipeline.progress import ProgressFn
from shared.errors import InputError
from shared.report import MetricsReport

__all__ = ["load_float_map", "output_dir", "print_summary", "stderr_progress", "write_json"]


def stderr_progress(prefix: str = "marsprint") -> ProgressFn:
    """Return a progress callback printing ``[ 42%] stage (1.3 s)`` lines on stderr."""
    start = time.perf_counter()

    def report(stage: str, fraction: float) -> None:
        elapsed = time.perf_counter() - start
        print(f"{prefix}: [{fraction * 100:5.1f}%] {stage} ({elapsed:.1f} s)", file=sys.stderr, flush=True)

    return report


def output_dir(path: str | Path) -> Path:
    """Create (if needed) and return the output directory."""
    out = Path(path)
    out.mkdir(parents=True, exist_ok=True)
    return out


def print_summary(report: MetricsReport, out: Path) -> None:
    """Print a one-line summary of a finished job on stderr."""
    pr, res = report.printable, report.resources
    print(
        f"marsprint: wrote {out}/ — watertight={pr.watertight} volume={pr.volume_mm3:.0f} mm³ "
        f"size={' × '.join(f'{v:.1f}' for v in pr.bbox_mm)} mm in {res.total_seconds:.2f} s",
        file=sys.stderr,
    )


def load_float_map(path: Path, what: str) -> npt.NDArray[np.float32]:
    """Read a ``.npy`` map (depth, disparity) as (H, W) float32, NaN = unknown.

    Raises
    ------
    InputError
        Naming the file and ``what`` it should hold, when it is unreadable, not 2-D or not
        numeric.
    """
    try:
        arr = np.load(path, allow_pickle=False)
    except (OSError, ValueError) as exc:
        raise InputError(f"{path}: cannot read a .npy {what} ({exc})", file=str(path)) from None
    if arr.ndim != 2 or not np.issubdtype(arr.dtype, np.number):
        raise InputError(
            f"{path}: {what} must be a 2-D numeric array, got {arr.dtype} {arr.shape}",
            file=str(path),
            shape=tuple(int(s) for s in arr.shape),
        )
    return np.asarray(arr, dtype=np.float32)
