"""StageClock: per-stage times and peak RSS from one sampling thread."""

from __future__ import annotations

import gc
import threading
import time

import numpy as np
import pytest

from services.worker.pipeline.resources import StageClock


def _samplers() -> list[threading.Thread]:
    return [t for t in threading.enumerate() if t.name == "stage-rss"]


def _settled() -> int:
    """The number of sampling threads once those of stopped clocks have ended."""
    gc.collect()
    time.sleep(0.1)  # a stopped sampler ends within one interval (0.02 s by default)
    return len(_samplers())


def test_stage_peak_sees_memory_freed_before_the_stage_ends() -> None:
    clock = StageClock(interval_s=0.005)
    with clock.stage("idle"):
        time.sleep(0.02)
    with clock.stage("allocate"):
        block = np.ones(256 * 2**20 // 8)  # 256 MiB, touched
        time.sleep(0.05)
        del block
    with clock.stage("after"):
        time.sleep(0.02)
    stages = clock.report()["stages"]
    assert stages["allocate"]["peak_rss_mb"] >= stages["idle"]["peak_rss_mb"] + 200
    # The freed block does not count toward the next stage.
    assert stages["after"]["peak_rss_mb"] < stages["allocate"]["peak_rss_mb"] - 200


def test_repeated_stage_adds_times_and_one_thread_serves_all_stages() -> None:
    before = _settled()
    clock = StageClock()
    for _ in range(3):
        with clock.stage("step"):
            time.sleep(0.01)
        assert len(_samplers()) == before + 1
    report = clock.report()
    assert report["stages"]["step"]["seconds"] >= 0.03
    assert report["total_seconds"] >= report["stages"]["step"]["seconds"]
    assert report["peak_rss_mb"] == report["stages"]["step"]["peak_rss_mb"] > 0


def test_sampler_stops_at_report_and_when_the_clock_is_dropped() -> None:
    before = _settled()
    reported, dropped = StageClock(interval_s=0.005), StageClock(interval_s=0.005)
    for clock in (reported, dropped):
        with clock.stage("s"):
            pass
    reported.report()
    del dropped, clock
    gc.collect()
    deadline = time.monotonic() + 2.0
    while len(_samplers()) > before and time.monotonic() < deadline:
        time.sleep(0.01)
    assert len(_samplers()) == before


@pytest.mark.parametrize("proc_fs", [True, False])
def test_rss_reader_agrees_with_psutil(proc_fs: bool, monkeypatch: pytest.MonkeyPatch) -> None:
    import psutil

    from services.worker.pipeline import resources

    if not proc_fs:  # a system without /proc: psutil itself
        monkeypatch.setattr(resources.os.path, "exists", lambda _path: False)
    read = resources._rss_reader()
    block = np.ones(64 * 2**20 // 8)  # touched: resident
    assert abs(read() - psutil.Process().memory_info().rss) < 8 * 2**20
    assert read() > block.nbytes
