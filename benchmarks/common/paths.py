"""Where the benchmarks read and write: the repository, its results folder, the cache, the shared data."""

from __future__ import annotations

from pathlib import Path

__all__ = ["CACHE_DIR", "RESULTS_DIR", "ROOT", "SHARED_DATA"]

ROOT = Path(__file__).resolve().parents[2]
RESULTS_DIR = ROOT / "benchmarks" / "results"
#: Rectified pairs are deterministic and slow (SIFT refinement): kept between runs here (git-ignored).
CACHE_DIR = ROOT / "out" / "bench-cache"
SHARED_DATA = ROOT.parent / "shared" / "data"
