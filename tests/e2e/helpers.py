"""Client-side steps shared by the end-to-end tests (plain httpx, as any user would)."""

from __future__ import annotations

import io
import json
import time
from collections.abc import Callable
from typing import TypeVar

import httpx
import trimesh

from tests.utils.stereo import pair_bytes

T = TypeVar("T")

#: Small, fast jobs: 160 x 120 pair, solid print, STL only.
FAST = {"print_mode": "solid", "formats": "stl", "print_size_mm": "60"}


def submit(base_url: str, width: int = 160, height: int = 120, seed: int = 0, **options: str) -> dict:
    left, right, calib = pair_bytes(width, height, seed=seed)
    files = {
        "left": ("left.png", left, "image/png"),
        "right": ("right.png", right, "image/png"),
        "calibration": ("calib.json", calib, "application/json"),
    }
    resp = httpx.post(f"{base_url}/v1/jobs", files=files, data={**FAST, **options}, timeout=30)
    assert resp.status_code == 202, resp.text
    return resp.json()


def get_job(base_url: str, job_id: str) -> dict:
    resp = httpx.get(f"{base_url}/v1/jobs/{job_id}", timeout=10)
    assert resp.status_code == 200, resp.text
    return resp.json()


def poll(read: Callable[[], T], predicate: Callable[[T], bool], what: str, timeout_s: float, poll_s: float) -> T:
    """Call ``read`` until ``predicate`` holds of its value; fail naming ``what`` after ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    while True:
        value = read()
        if predicate(value):
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"{what} stuck: {value}")
        time.sleep(poll_s)


def wait_until(base_url: str, job_id: str, predicate, timeout_s: float = 120, poll_s: float = 0.05) -> dict:
    return poll(lambda: get_job(base_url, job_id), predicate, f"job {job_id}", timeout_s, poll_s)


def wait_final(base_url: str, job_id: str, timeout_s: float = 120) -> dict:
    return wait_until(base_url, job_id, lambda j: j["status"] in {"succeeded", "failed", "cancelled"}, timeout_s, 0.2)


def follow_events(base_url: str, job_id: str, timeout_s: float = 120) -> list[tuple[str, dict]]:
    """Read the job's SSE stream to its end; returns (event, data) pairs."""
    events: list[tuple[str, dict]] = []
    current: dict[str, str] = {}
    with httpx.stream("GET", f"{base_url}/v1/jobs/{job_id}/events", timeout=timeout_s) as resp:
        assert resp.status_code == 200
        for line in resp.iter_lines():
            if not line:
                if "data" in current:
                    events.append((current.get("event", "message"), json.loads(current["data"])))
                current = {}
            elif not line.startswith(":"):
                key, _, value = line.partition(": ")
                current[key] = value
    return events


def download_mesh(base_url: str, job_id: str, name: str = "printable.stl") -> trimesh.Trimesh:
    resp = httpx.get(f"{base_url}/v1/jobs/{job_id}/artifacts/{name}", timeout=30)
    assert resp.status_code == 200, resp.text
    assert resp.headers["content-type"].startswith("model/")
    return trimesh.load(io.BytesIO(resp.content), file_type=name.rsplit(".", 1)[1], force="mesh")
