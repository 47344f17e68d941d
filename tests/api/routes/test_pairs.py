"""Multi-pair and DEM requests: every new request shape is accepted as documented, every bad one refused."""

from __future__ import annotations

import dataclasses
import io
import json
import uuid
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from shared.jobs import JobRecord
from shared.pairs import pair_store
from shared.schemas import (
    JobKind,
    JobOptions,
    JobStatus,
    PairTaskPayload,
    RoverPairsSource,
    RoverSource,
    TaskInputs,
)
from tests.api.conftest import make_client
from tests.utils.stereo import pair_bytes

LABEL = Path(__file__).resolve().parents[2] / "fixtures" / "nasa" / "NRB_701384494RAD_F0933408NCAM00200M1_camera.LBL"
MODEL_JSON = json.dumps(
    {"type": "CAHV", "C": [0, 0, 0], "A": [1, 0, 0], "H": [0, 800, 0], "V": [0, 0, 800], "width": 96, "height": 64}
).encode()


@pytest.fixture(scope="module")
def pair():
    return pair_bytes(96, 64, seed=5)


def assert_error(resp, status, code):
    assert resp.status_code == status, resp.text
    body = resp.json()
    assert set(body) == {"code", "detail"} and body["code"] == code, body
    return body["detail"]


def multi_upload(client, pair, n, *, models=True, extra=None, data=None):
    left, right, _ = pair
    files: list[tuple[str, tuple[str, bytes, str]]] = []
    for k in range(n):
        files += [("left", (f"l{k}.png", left, "image/png")), ("right", (f"r{k}.png", right, "image/png"))]
        if models:
            files += [
                ("left_model", (f"l{k}.json", MODEL_JSON, "application/json")),
                ("right_model", (f"r{k}.lbl", LABEL.read_bytes(), "text/plain")),
            ]
    files += extra or []
    return client.post("/v1/jobs", files=files, data=data or {})


def rover(client, **source):
    body = {"source": {"mission": "m2020", "sol": 395, "camera": "navcam", **source}}
    return client.post("/v1/jobs", json=body)


def test_rover_job_of_several_clocks(client, services):
    resp = rover(client, sclks=["702014201", 702014290])
    assert resp.status_code == 202, resp.text
    job = resp.json()
    assert job["kind"] == "rover" and job["source"]["sclks"] == ["702014201", "702014290"]
    ((payload, _),) = services.queue.sent
    assert isinstance(payload.source, RoverPairsSource) and payload.multi_pair


def test_one_named_clock_is_todays_one_pair_job(client, services):
    assert rover(client, sclks=["702014201"]).status_code == 202
    ((payload, _),) = services.queue.sent
    assert isinstance(payload.source, RoverSource) and payload.source.sclk == "702014201"
    assert not payload.multi_pair


def test_rover_job_of_every_pair_at_a_position(client, services):
    assert rover(client, all_at_position=True, sclk="702014201").status_code == 202
    assert rover(client, all_at_position=True).status_code == 202
    sources = [p.source for p, _ in services.queue.sent]
    assert all(isinstance(s, RoverPairsSource) and s.all_at_position for s in sources)
    assert [s.sclk for s in sources] == ["702014201", None]


@pytest.mark.parametrize(
    "source",
    [
        {"sclks": ["702014201", "702014201"]},  # a clock twice
        {"sclks": ["702014201", "702014290"], "all_at_position": True},  # both selections
        {"sclks": ["702014201", "702014290"], "sclk": "702014201"},  # an anchor without all_at_position
        {"sclks": []},
        {"sclks": ["70201420x", "702014290"]},
        {"all_at_position": False},
    ],
)
def test_bad_multi_pair_rover_requests_are_422(client, source):
    assert_error(rover(client, **source), 422, "invalid_request")


def test_too_many_clocks_is_too_many_pairs(settings, services):
    narrow = settings.model_copy(update={"max_pairs_per_job": 3})
    with make_client(narrow, dataclasses.replace(services, settings=narrow)) as client:
        detail = assert_error(rover(client, sclks=[str(702014201 + k) for k in range(4)]), 422, "too_many_pairs")
        assert "at most 3" in detail
        assert rover(client, sclks=[str(702014201 + k) for k in range(3)]).status_code == 202


def test_multi_pair_upload_stores_every_pair_with_its_models(client, services, pair):
    resp = multi_upload(client, pair, 3, data={"print_size_mm": "90"})
    assert resp.status_code == 202, resp.text
    job = resp.json()
    ((payload, _),) = services.queue.sent
    assert payload.kind is JobKind.upload and payload.multi_pair and payload.inputs is not None
    pairs = payload.inputs.pairs
    assert pairs is not None and len(pairs) == 3
    assert pairs[2].left == "pair02_left.png" and pairs[2].left_model == "pair02_left_model.json"
    assert pairs[1].right_model == "pair01_right_model.lbl"
    assert services.store.read_bytes(job["id"], "pair02_right.png") == pair[1]
    assert services.store.read_bytes(job["id"], "pair00_right_model.lbl") == LABEL.read_bytes()
    assert payload.options.print_size_mm == 90.0


def test_one_raw_pair_with_models_is_stored_with_them(client, services, pair):
    files = [
        ("left", ("l.png", pair[0], "image/png")),
        ("right", ("r.png", pair[1], "image/png")),
        ("left_model", ("l.lbl", LABEL.read_bytes(), "text/plain")),
        ("right_model", ("r.json", MODEL_JSON, "application/json")),
    ]
    assert client.post("/v1/jobs", files=files).status_code == 202
    ((payload, _),) = services.queue.sent
    assert payload.inputs == TaskInputs(
        left="left.png", right="right.png", left_model="left_model.lbl", right_model="right_model.json"
    )
    assert not payload.multi_pair


def test_pairs_without_camera_models_are_refused(client, pair):
    # No rover frame without models: the pairs could not be put in one frame.
    detail = assert_error(multi_upload(client, pair, 2, models=False), 422, "camera_model_required")
    assert "pair 0" in detail


def test_a_pair_with_one_model_is_refused(client, pair):
    left, right, _ = pair
    files = [
        ("left", ("l.png", left, "image/png")),
        ("right", ("r.png", right, "image/png")),
        ("left_model", ("l.json", MODEL_JSON, "application/json")),
    ]
    assert "right_model" in assert_error(client.post("/v1/jobs", files=files), 422, "camera_model_required")


@pytest.mark.parametrize("model", [b"\xff\xfe not text", b"[1, 2, 3]", b"{not json", b"PDS_VERSION_ID = PDS3\nEND\n"])
def test_unreadable_camera_models_are_refused(client, pair, model):
    extra = [("left_model", ("x", model, "text/plain")), ("right_model", ("y", MODEL_JSON, "application/json"))]
    left, right, _ = pair
    files = [("left", ("l.png", left, "image/png")), ("right", ("r.png", right, "image/png")), *extra]
    assert_error(client.post("/v1/jobs", files=files), 422, "invalid_camera_model")


def test_uneven_pairs_and_calibration_with_pairs_are_refused(client, pair):
    extra = [("left", ("l9.png", pair[0], "image/png"))]
    assert "left images" in assert_error(multi_upload(client, pair, 2, extra=extra), 422, "invalid_request")
    calib = [("calibration", ("c.json", pair[2], "application/json"))]
    assert_error(multi_upload(client, pair, 2, extra=calib), 422, "invalid_request")


def test_too_many_uploaded_pairs_is_too_many_pairs(settings, services, pair):
    narrow = settings.model_copy(update={"max_pairs_per_job": 2})
    with make_client(narrow, dataclasses.replace(services, settings=narrow)) as client:
        assert_error(multi_upload(client, pair, 3), 422, "too_many_pairs")
        assert multi_upload(client, pair, 2).status_code == 202


def _tiff(array: np.ndarray) -> bytes:
    buf = io.BytesIO()
    Image.fromarray(array).save(buf, format="TIFF")
    return buf.getvalue()


def test_dem_upload_is_a_dem_job(client, services):
    dem = _tiff(np.linspace(0, 5, 64 * 48, dtype=np.float32).reshape(48, 64))
    resp = client.post(
        "/v1/jobs", files={"dem": ("mola.tif", dem, "image/tiff")}, data={"print_size_mm": "100"}
    )
    assert resp.status_code == 202, resp.text
    assert resp.json()["kind"] == "dem"
    ((payload, _),) = services.queue.sent
    assert payload.kind is JobKind.dem and payload.inputs == TaskInputs(dem="dem.tif")
    assert services.store.read_bytes(resp.json()["id"], "dem.tif") == dem


def test_a_dem_that_is_not_a_tiff_is_refused(client, pair):
    resp = client.post("/v1/jobs", files={"dem": ("dem.tif", pair[0], "image/tiff")})
    assert "GeoTIFF" in assert_error(resp, 415, "invalid_image")


def test_a_dem_with_images_is_refused(client, pair):
    dem = _tiff(np.zeros((8, 8), np.float32))
    files = {"dem": ("d.tif", dem, "image/tiff"), "left": ("l.png", pair[0], "image/png")}
    assert_error(client.post("/v1/jobs", files=files), 422, "invalid_request")


def test_job_record_shows_each_pairs_progress(client, services):
    job_id = str(uuid.uuid4())
    source = RoverPairsSource(mission="m2020", sol=395, sclks=["702014201", "702014290"])
    services.jobs.create(JobRecord(id=job_id, kind=JobKind.rover, source=source, pair_count=2))
    pairs = pair_store(services.jobs)
    payloads = [
        PairTaskPayload(job_id=uuid.UUID(job_id), index=k, options=JobOptions(), source=source.pair(c))
        for k, c in enumerate(source.sclks or [])
    ]
    assert pairs.plan(job_id, payloads) and not pairs.plan(job_id, payloads)  # planned once
    _, attempt = pairs.claim(job_id, 1, worker="w1", holder="h", dispatch=1, lease_s=30)
    pairs.progress(job_id, 1, "stereo", 40.0, attempt=attempt)
    view = client.get(f"/v1/jobs/{job_id}").json()
    assert [p["label"] for p in view["pairs"]] == ["sclk 702014201", "sclk 702014290"]
    assert view["pairs"][0]["status"] == "queued"
    assert view["pairs"][1] | {"error": None} == {
        "index": 1,
        "label": "sclk 702014290",
        "status": "running",
        "stage": "stereo",
        "percent": 40.0,
        "attempts": 1,
        "worker": "w1",
        "error": None,
    }
    assert pairs.job_percent(job_id, 2) == pytest.approx(0.9 * 20.0)
    from shared.schemas import ErrorResponse

    pairs.finish(job_id, 1, JobStatus.failed, error=ErrorResponse(code="no_texture", detail="flat"), attempt=attempt)
    failed = client.get(f"/v1/jobs/{job_id}").json()["pairs"][1]
    assert failed["status"] == "failed" and failed["error"]["code"] == "no_texture"
    listed = client.get("/v1/jobs").json()["items"][0]
    assert listed["id"] == job_id and len(listed["pairs"]) == 2


def test_region_is_sent_as_json_text(client, services, pair):
    region = {"e_min": -2.0, "e_max": 2.0, "n_min": 1.0, "n_max": 5.0}
    resp = multi_upload(client, pair, 2, data={"footprint": "region", "region": json.dumps(region)})
    assert resp.status_code == 202, resp.text
    ((payload, _),) = services.queue.sent
    assert payload.options.region is not None and payload.options.region.model_dump() == region
    for bad in ("{not json", "[" * 5000 + "]" * 5000, "[1, 2]"):
        data = {"footprint": "region", "region": bad}
        assert_error(multi_upload(client, pair, 2, data=data), 422, "invalid_request")
