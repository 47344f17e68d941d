"""Per-stage wall time and peak resident memory, for the metrics report."""

from __future__ import annotations

import os
import threading
import time
import weakref
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any


class StageClock:
    """Time stages and sample the process RSS while each runs.

    One daemon thread per clock samples the RSS every ``interval_s`` seconds from the first
    stage on; each stage's peak is the largest sample seen while it ran, or its RSS at entry and
    exit when larger (``ru_maxrss`` would only give the lifetime peak).  The thread outlives the
    stages, rather than one thread started and joined per stage: each join waited for the
    sampler to be scheduled, ~2–4 ms a stage, ~25 ms of a 0.8 s job.  It stops at
    :meth:`report` or when the clock is garbage-collected (a run that raised).
    """

    def __init__(self, interval_s: float = 0.02) -> None:
        self.interval_s = interval_s
        self.stages: dict[str, dict[str, float]] = {}
        self._sampler = _Sampler(_rss_reader(), interval_s)
        weakref.finalize(self, self._sampler.stop.set)
        self._t0 = time.perf_counter()

    @contextmanager
    def stage(self, name: str) -> Iterator[None]:
        """Measure the enclosed block as stage ``name`` (times add up if a name repeats)."""
        self._sampler.open_window()
        start = time.perf_counter()
        try:
            yield
        finally:
            elapsed = time.perf_counter() - start
            peak = self._sampler.close_window()
            entry = self.stages.setdefault(name, {"seconds": 0.0, "peak_rss_mb": 0.0})
            entry["seconds"] = round(entry["seconds"] + elapsed, 4)
            entry["peak_rss_mb"] = round(max(entry["peak_rss_mb"], peak / 2**20), 1)

    def report(self) -> dict[str, Any]:
        """Return ``{"stages": {...}, "total_seconds", "peak_rss_mb"}`` and stop sampling."""
        self._sampler.stop.set()
        return {
            "stages": self.stages,
            "total_seconds": round(time.perf_counter() - self._t0, 4),
            "peak_rss_mb": max((s["peak_rss_mb"] for s in self.stages.values()), default=0.0),
        }


class _Sampler:
    """The sampling thread's state, shared with the thread (which holds no reference to the clock).

    A window is one stage.  ``window`` counts them, so a sample read during one stage and
    stored after the next one opened is dropped instead of raising the next stage's peak.
    """

    def __init__(self, rss: Callable[[], int], interval_s: float) -> None:
        self.rss, self.interval_s = rss, interval_s
        self.stop = threading.Event()
        self._lock = threading.Lock()
        self._peak, self._window = 0, 0
        self._thread: threading.Thread | None = None

    def open_window(self) -> None:
        rss = self.rss()
        with self._lock:
            self._peak, self._window = rss, self._window + 1
        if self._thread is None:
            self._thread = threading.Thread(target=self._run, name="stage-rss", daemon=True)
            self._thread.start()

    def close_window(self) -> int:
        """Return the window's peak RSS in bytes."""
        rss = self.rss()
        with self._lock:
            return max(self._peak, rss)

    def _run(self) -> None:
        while not self.stop.wait(self.interval_s):
            window = self._window
            rss = self.rss()
            with self._lock:
                if window == self._window and rss > self._peak:
                    self._peak = rss


def _rss_reader() -> Callable[[], int]:
    """Return a function giving this process's resident set size in bytes.

    On Linux the second field of ``/proc/self/statm`` (resident pages), which is what psutil
    reads there too, without psutil's import (~8 ms of every CLI start); psutil elsewhere.
    """
    if os.path.exists("/proc/self/statm"):
        page = os.sysconf("SC_PAGE_SIZE")

        def statm() -> int:
            with open("/proc/self/statm", "rb") as f:
                return int(f.read().split()[1]) * page

        return statm
    import psutil

    proc = psutil.Process()
    return lambda: int(proc.memory_info().rss)
