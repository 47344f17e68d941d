"""Multi-pair jobs through real processes: the API, Redis, and two Celery workers running the chord.

Every job here uploads synthetic Navcam pairs with their camera models; the worker that takes
the job plans it, each pair runs as a ``marsprint.pair`` task on whichever worker is free, and
``marsprint.fuse`` (the chord's callback) fuses and prints.
"""

from __future__ import annotations

import signal

import httpx
import pytest

from tests.e2e.failover import LEASE_ENV
from tests.e2e.helpers import download_mesh, follow_events, get_job, wait_final, wait_until
from tests.utils.navcam import navcam_pairs, pair_parts

pytestmark = [pytest.mark.e2e, pytest.mark.slow]

FAST = {"formats": "stl", "print_size_mm": "80"}


@pytest.fixture(scope="module")
def stack_env() -> dict[str, str]:
    # Pairs of 644 x 484 frames take seconds each; the module's default 25 s limit is per task.
    return {"MARSPRINT_JOB_TIME_LIMIT_S": "120", "MARSPRINT_VISIBILITY_TIMEOUT_S": "150", **LEASE_ENV}


@pytest.fixture(scope="module")
def two_workers(stack):
    if "worker2" not in stack.procs:
        stack.start_worker("worker2")
    return stack


def post_pairs(stack, parts, **data):
    resp = httpx.post(f"{stack.base_url}/v1/jobs", files=parts, data={**FAST, **data}, timeout=60)
    assert resp.status_code == 202, resp.text
    return resp.json()


def test_two_pair_upload_is_fused_into_one_watertight_print(two_workers):
    stack = two_workers
    job = post_pairs(stack, pair_parts(navcam_pairs()))
    events = follow_events(stack.base_url, job["id"], timeout_s=300)
    assert events[-1][0] == "succeeded", events[-1]
    percents = [data["percent"] for _, data in events]
    assert percents == sorted(percents) and percents[-1] == 100.0
    # Per-pair progress was visible while the pairs ran.
    assert any(data.get("pairs") for _, data in events[:-1])
    done = get_job(stack.base_url, job["id"])
    assert [p["status"] for p in done["pairs"]] == ["succeeded", "succeeded"]
    live = set(stack.worker_names())
    assert {p["worker"] for p in done["pairs"]} <= live
    names = {a["name"] for a in done["artifacts"]}
    assert {"printable.stl", "metrics.json", "dem.tif", "preview.png"} <= names
    assert download_mesh(stack.base_url, job["id"]).is_watertight
    metrics = httpx.get(f"{stack.base_url}/v1/jobs/{job['id']}/metrics").json()
    assert metrics["mosaic"] and metrics["printable"]["watertight"] is True
    # The per-pair points lived in the job's scratch area only until the fusion.
    assert not (stack.artifact_dir / job["id"] / "scratch").exists()


def test_a_failing_pair_is_reported_and_skipped(two_workers):
    stack = two_workers
    job = post_pairs(stack, pair_parts(navcam_pairs(), flat=(1,)))
    final = wait_final(stack.base_url, job["id"], timeout_s=300)
    assert final["status"] == "succeeded", final
    good, bad = final["pairs"]
    assert good["status"] == "succeeded" and bad["status"] == "failed"
    assert bad["error"]["code"] != "internal_error" and bad["error"]["detail"], bad
    metrics = httpx.get(f"{stack.base_url}/v1/jobs/{job['id']}/metrics").json()
    assert bad["error"]["code"] in str(metrics["mosaic"])


def test_every_pair_failing_fails_the_job_with_their_code(two_workers):
    stack = two_workers
    final = wait_final(stack.base_url, post_pairs(stack, pair_parts(navcam_pairs(), flat=(0, 1)))["id"], 300)
    assert final["status"] == "failed"
    codes = {p["error"]["code"] for p in final["pairs"]}
    expected = codes.pop() if len(codes) == 1 else "all_pairs_failed"
    assert final["error"]["code"] == expected and "every pair failed" in final["error"]["detail"]
    assert final["artifacts"] == []


def test_cancel_stops_every_pair(two_workers):
    stack = two_workers
    job = post_pairs(stack, pair_parts(navcam_pairs()))
    wait_until(stack.base_url, job["id"], lambda j: j["status"] == "running", timeout_s=120)
    resp = httpx.delete(f"{stack.base_url}/v1/jobs/{job['id']}")
    assert resp.status_code == 202
    final = wait_final(stack.base_url, job["id"], timeout_s=300)
    assert final["status"] == "cancelled" and final["error"]["code"] == "cancelled", final
    assert final["artifacts"] == []
    assert all(p["status"] in {"cancelled", "succeeded"} for p in final["pairs"]), final["pairs"]


def test_every_pair_at_a_position_fails_with_a_reason_offline(two_workers):
    body = {"source": {"mission": "m2020", "sol": 395, "camera": "navcam", "all_at_position": True}}
    resp = httpx.post(f"{two_workers.base_url}/v1/jobs", json=body)
    assert resp.status_code == 202, resp.text
    final = wait_final(two_workers.base_url, resp.json()["id"])
    assert final["status"] == "failed" and final["error"]["code"].startswith("source_"), final["error"]


def test_a_pair_whose_worker_dies_runs_again_in_the_same_chord(two_workers):
    stack = two_workers
    job = post_pairs(stack, pair_parts(navcam_pairs()))

    def a_pair_running(j):
        return any(p["status"] == "running" and p["worker"] for p in j.get("pairs") or [])

    seen = wait_until(stack.base_url, job["id"], a_pair_running, timeout_s=120)
    lost = next(p for p in seen["pairs"] if p["status"] == "running")
    victim = lost["worker"].split("@", 1)[0]
    stack.kill(victim, signal.SIGKILL)  # main process and pool child: the pair's lease lapses
    try:
        final = wait_final(stack.base_url, job["id"], timeout_s=300)
        assert final["status"] == "succeeded", final
        again = final["pairs"][lost["index"]]
        # Requeued by the survivor's reaper and re-sent into the chord, it counted once.
        assert again["status"] == "succeeded" and again["attempts"] == 2, again
        assert not again["worker"].startswith(f"{victim}@")
        assert final["attempts"] == 2  # the planner's attempt, then the fusion's
        assert download_mesh(stack.base_url, job["id"]).is_watertight
    finally:
        stack.start_worker(victim)


# --- DEM uploads: the printable stage straight from a GeoTIFF ------------------------------------


def _geotiff(tmp_path, *, band_count: int = 1) -> bytes:
    import numpy as np

    from services.worker.pipeline.geometry.dem import Dem

    if band_count == 1:
        e, n = np.meshgrid(np.arange(80) * 0.5, np.arange(60) * 0.5)
        height = 2.0 * np.sin(e / 6.0) * np.cos(n / 5.0) + 0.05 * e
        shape = height.shape
        dem = Dem(
            height, np.full(shape, 0.05), np.ones(shape, np.int32), np.ones(shape, bool),
            np.array([100.0, 200.0]), 0.5, "site(17)",
        )  # fmt: skip
        from services.worker.pipeline.export import write_dem_geotiff

        write_dem_geotiff(tmp_path / "dem.tif", dem)
        return (tmp_path / "dem.tif").read_bytes()
    # An RGB photo saved as TIFF: a raster, but no heights and no georeference.
    import io

    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(np.zeros((40, 50, 3), np.uint8) + 120).save(buf, format="TIFF")
    return buf.getvalue()


def test_an_uploaded_dem_is_printed(two_workers, tmp_path):
    files = {"dem": ("terrain.tif", _geotiff(tmp_path), "image/tiff")}
    resp = httpx.post(f"{two_workers.base_url}/v1/jobs", files=files, data=FAST, timeout=60)
    assert resp.status_code == 202 and resp.json()["kind"] == "dem", resp.text
    final = wait_final(two_workers.base_url, resp.json()["id"], timeout_s=300)
    assert final["status"] == "succeeded", final
    assert download_mesh(two_workers.base_url, final["id"]).is_watertight
    report = httpx.get(f"{two_workers.base_url}/v1/jobs/{final['id']}/metrics").json()
    assert report["printable"]["watertight"] is True and report["dem"]["frame"] == "site(17)", report["dem"]


def test_a_dem_that_is_not_a_dem_fails_with_its_code(two_workers, tmp_path):
    files = {"dem": ("photo.tif", _geotiff(tmp_path, band_count=3), "image/tiff")}
    resp = httpx.post(f"{two_workers.base_url}/v1/jobs", files=files, data=FAST, timeout=60)
    assert resp.status_code == 202, resp.text
    final = wait_final(two_workers.base_url, resp.json()["id"], timeout_s=120)
    assert final["status"] == "failed", final
    assert final["error"]["code"] in {"invalid_dem", "dem_bands_unsupported", "dem_not_georeferenced"}, final


def test_a_region_outside_the_dem_fails_with_its_code(two_workers, tmp_path):
    region = '{"e_min": 0, "e_max": 10, "n_min": 0, "n_max": 10}'  # the DEM covers e 100-140, n 200-230
    files = {"dem": ("terrain.tif", _geotiff(tmp_path), "image/tiff")}
    data = {**FAST, "footprint": "region", "region": region}
    resp = httpx.post(f"{two_workers.base_url}/v1/jobs", files=files, data=data, timeout=60)
    assert resp.status_code == 202, resp.text
    final = wait_final(two_workers.base_url, resp.json()["id"], timeout_s=120)
    assert final["status"] == "failed" and final["error"]["code"] == "region_outside_data", final
