"""Per-stage wall time and peak resident memory, for the metrics report."""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import psutil


class StageClock:
    """Time stages and sample the process RSS while each runs.

    RSS is sampled by a daemon thread every ``interval_s`` seconds; the per-stage peak is the
    largest sample seen during the stage (``ru_maxrss`` would only give the lifetime peak).
    """

    def __init__(self, interval_s: float = 0.02) -> None:
        self.interval_s = interval_s
        self.stages: dict[str, dict[str, float]] = {}
        self._proc = psutil.Process()
        self._t0 = time.perf_counter()

    @contextmanager
    def stage(self, name: str) -> Iterator[None]:
        """Measure the enclosed block as stage ``name`` (times add up if a name repeats)."""
        peak = [self._proc.memory_info().rss]
        stop = threading.Event()

        def sample() -> None:
            while not stop.wait(self.interval_s):
                peak[0] = max(peak[0], self._proc.memory_info().rss)

        sampler = threading.Thread(target=sample, daemon=True)
        sampler.start()
        start = time.perf_counter()
        try:
            yield
        finally:
            elapsed = time.perf_counter() - start
            stop.set()
            sampler.join()
            peak[0] = max(peak[0], self._proc.memory_info().rss)
            entry = self.stages.setdefault(name, {"seconds": 0.0, "peak_rss_mb": 0.0})
            entry["seconds"] = round(entry["seconds"] + elapsed, 4)
            entry["peak_rss_mb"] = round(max(entry["peak_rss_mb"], peak[0] / 2**20), 1)

    def report(self) -> dict[str, Any]:
        """Return ``{"stages": {...}, "total_seconds", "peak_rss_mb"}``."""
        return {
            "stages": self.stages,
            "total_seconds": round(time.perf_counter() - self._t0, 4),
            "peak_rss_mb": max((s["peak_rss_mb"] for s in self.stages.values()), default=0.0),
        }
