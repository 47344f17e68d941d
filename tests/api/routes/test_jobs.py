import json
import threading
import time
import uuid

import pytest
from kombu.exceptions import OperationalError

from services.api.app.deps import JobQueue
from shared.errors import QueueUnavailableError
from shared.jobs import StoredArtifact
from shared.schemas import ErrorResponse, JobKind, JobOptions, JobStatus, TaskInputs, TaskPayload
from tests.api.conftest import make_client
from tests.utils.images import png_header
from tests.utils.stereo import calibration, encode, make_pair, pair_bytes


@pytest.fixture(scope="module")
def pair():
    return pair_bytes(96, 64, seed=3)


def upload(client, pair, data=None, files=None, **kw):
    left, right, calib = pair
    parts = {"left": ("l.png", left, "image/png"), "right": ("r.png", right, "image/png")}
    parts.update(files or {})
    return client.post("/v1/jobs", files={k: v for k, v in parts.items() if v is not None}, data=data or {}, **kw)


def assert_error(resp, status, code):
    assert resp.status_code == status, resp.text
    body = resp.json()
    assert set(body) == {"code", "detail"} and body["code"] == code
    return body["detail"]


def test_create_job_stores_inputs_and_enqueues(client, services, pair):
    resp = upload(
        client,
        pair,
        data={"print_size_mm": "80", "formats": "stl,3mf", "stereo": "sgbm"},
        files={"calibration": ("c.json", pair[2], "application/json")},
    )
    assert resp.status_code == 202, resp.text
    job = resp.json()
    uuid.UUID(job["id"])
    assert resp.headers["location"] == f"/v1/jobs/{job['id']}"
    assert job["status"] == "queued" and job["options"]["formats"] == ["stl", "3mf"]
    assert job["options"]["print_size_mm"] == 80.0
    ((payload, queue),) = services.queue.sent
    assert str(payload.job_id) == job["id"] and queue == "cpu"
    assert payload.inputs.left == "left.png" and payload.inputs.calibration == "calibration.json"
    assert services.store.read_bytes(job["id"], "right.png") == pair[1]
    assert json.loads(services.store.read_bytes(job["id"], "calibration.json"))["fx"] == 96.0


def test_formats_as_repeated_fields_and_jpeg_inputs(client, services):
    left, right, _ = make_pair(96, 64, seed=1)
    resp = client.post(
        "/v1/jobs",
        files=[
            ("left", ("a.bin", encode(left, "JPEG"), "application/octet-stream")),
            ("right", ("b.bin", encode(right, "TIFF"), "application/octet-stream")),
            ("formats", (None, "obj")),
            ("formats", (None, "stl")),
        ],
    )
    assert resp.status_code == 202, resp.text
    assert resp.json()["options"]["formats"] == ["obj", "stl"]
    payload, _ = services.queue.sent[-1]
    assert (payload.inputs.left, payload.inputs.right) == ("left.jpg", "right.tif")


def test_calibration_as_text_field(client, pair):
    resp = upload(client, pair, data={"calibration": json.dumps(calibration(96, 64))})
    assert resp.status_code == 202, resp.text


@pytest.mark.parametrize(
    ("calib", "fragment"),
    [
        ('{"fx": 1}', "fy"),
        ('{"fx": -1, "fy": 1, "cx": 1, "cy": 1, "baseline_m": 0.2, "width": 96, "height": 64}', "fx"),
        ("not json", "not valid JSON"),
        ("[1, 2]", "JSON object"),
    ],
)
def test_bad_calibration_is_422(client, pair, calib, fragment):
    detail = assert_error(upload(client, pair, data={"calibration": calib}), 422, "invalid_calibration")
    assert fragment in detail


def test_non_utf8_calibration_is_422(client, pair):
    resp = upload(client, pair, files={"calibration": ("c.json", b"\xff\xfe{", "application/json")})
    assert "UTF-8" in assert_error(resp, 422, "invalid_calibration")


def test_content_type_is_sniffed_not_trusted(client, pair):
    resp = upload(client, pair, files={"left": ("left.png", b"GIF89a" + b"\0" * 64, "image/png")})
    assert "left" in assert_error(resp, 415, "invalid_image")


def test_truncated_header_is_415(client, pair):
    resp = upload(client, pair, files={"right": ("r.png", b"\x89PNG\r\n\x1a\n\0\0", "image/png")})
    assert_error(resp, 415, "invalid_image")


def test_declared_pixels_above_limit_is_413(client, pair):
    resp = upload(client, pair, files={"left": ("l.png", png_header(30_000, 30_000), "image/png")})
    assert "pixels" in assert_error(resp, 413, "image_too_large")


def test_one_pixel_image_is_refused(client):
    tiny = png_header(1, 1)
    resp = client.post("/v1/jobs", files={"left": ("l.png", tiny), "right": ("r.png", tiny)})
    assert_error(resp, 415, "invalid_image")


def test_bytes_above_limit_is_413(client, settings, pair):
    big = pair[0] + b"\0" * (settings.max_upload_bytes + 1)
    resp = upload(client, pair, files={"left": ("l.png", big, "image/png")})
    assert resp.status_code == 413 and resp.json()["code"] in {"upload_too_large", "image_too_large"}


def test_declared_body_length_above_limit_is_413(client, settings):
    resp = client.post(
        "/v1/jobs",
        content=b"x",
        headers={
            "content-type": "multipart/form-data; boundary=b",
            "content-length": str(settings.max_request_bytes + 1024 * 1024),
        },
    )
    assert_error(resp, 413, "upload_too_large")


def test_size_mismatch_is_422(client, pair):
    other = encode(make_pair(64, 48)[1])
    resp = upload(client, pair, files={"right": ("r.png", other, "image/png")})
    assert "96x64" in assert_error(resp, 422, "image_size_mismatch")


def test_missing_image_is_422(client, pair):
    resp = upload(client, pair, files={"right": None})
    assert "right" in assert_error(resp, 422, "invalid_request")


@pytest.mark.parametrize(
    ("field", "value"),
    [("print_size_mm", "5"), ("stereo", "magic"), ("formats", "stl,gcode"), ("colour", "red"), ("depth_max_m", "0.01")],
)
def test_bad_options_are_422_naming_the_field(client, pair, field, value):
    detail = assert_error(upload(client, pair, data={field: value}), 422, "invalid_request")
    assert field in detail or "depth_max_m" in detail


def test_unsupported_body_type_is_415(client):
    resp = client.post("/v1/jobs", content=b"hello", headers={"content-type": "text/plain"})
    assert_error(resp, 415, "unsupported_content_type")


def test_rover_job_from_json(client, services):
    body = {
        "source": {"mission": "msl", "sol": 1000, "sclk": 398373245, "camera": "navcam"},
        "options": {"formats": ["stl"]},
    }
    resp = client.post("/v1/jobs", json=body)
    assert resp.status_code == 202, resp.text
    job = resp.json()
    assert job["kind"] == "rover" and job["source"]["sclk"] == "398373245"
    payload, _ = services.queue.sent[-1]
    assert payload.source.mission == "msl" and payload.inputs is None


@pytest.mark.parametrize(
    "body",
    [b"{not json", b'{"source": {"mission": "msl"}}', b'{"source": {"mission": "msl", "sol": 1, "sclk": "1"}, "x": 1}'],
)
def test_bad_rover_json_is_422(client, body):
    resp = client.post("/v1/jobs", content=body, headers={"content-type": "application/json"})
    assert_error(resp, 422, "invalid_request")


def test_huge_json_is_413(client, settings):
    body = b'{"source": "' + b"x" * settings.max_json_body_bytes + b'"}'
    resp = client.post("/v1/jobs", content=body, headers={"content-type": "application/json"})
    assert_error(resp, 413, "upload_too_large")


def test_learned_matcher_goes_to_gpu_only_when_a_gpu_worker_lives(client, services, pair):
    upload(client, pair, data={"stereo": "raft"})
    assert services.queue.sent[-1][1] == "cpu"
    services.jobs.heartbeat("gpu@host", {"queues": ["gpu"]}, ttl_s=30)
    upload(client, pair, data={"stereo": "raft"})
    assert services.queue.sent[-1][1] == "gpu"


def test_queue_down_is_503_and_the_job_is_failed(client, services, pair):
    services.queue.fail_with = QueueUnavailableError("broker refused")
    resp = upload(client, pair)
    assert_error(resp, 503, "queue_unavailable")
    (rec,), _ = services.jobs.page()
    assert rec.status is JobStatus.failed and rec.error_code == "queue_unavailable"


def test_real_queue_maps_broker_errors(monkeypatch, settings):
    queue = JobQueue(settings)

    def refuse(*args, **kwargs):
        raise OperationalError("connection refused")

    monkeypatch.setattr(queue.celery, "send_task", refuse)

    payload = TaskPayload(
        job_id=uuid.uuid4(),
        kind=JobKind.upload,
        options=JobOptions(),
        inputs=TaskInputs(left="left.png", right="right.png"),
    )
    with pytest.raises(QueueUnavailableError, match="did not accept"):
        queue.send(payload, "cpu")


def test_unknown_and_malformed_ids_are_404(client):
    assert_error(client.get(f"/v1/jobs/{uuid.uuid4()}"), 404, "job_not_found")
    assert_error(client.get("/v1/jobs/not-a-uuid"), 404, "job_not_found")
    assert_error(client.delete(f"/v1/jobs/{uuid.uuid4()}"), 404, "job_not_found")
    assert_error(client.get(f"/v1/jobs/{uuid.uuid4()}/events"), 404, "job_not_found")


def test_read_and_list_jobs(client, pair):
    ids = [upload(client, pair).json()["id"] for _ in range(3)]
    assert client.get(f"/v1/jobs/{ids[0]}").json()["id"] == ids[0]
    page = client.get("/v1/jobs", params={"limit": 2}).json()
    assert page["total"] == 3 and [j["id"] for j in page["items"]] == ids[::-1][:2] and page["next_offset"] == 2
    last = client.get("/v1/jobs", params={"limit": 2, "offset": 2}).json()
    assert [j["id"] for j in last["items"]] == [ids[0]] and last["next_offset"] is None
    assert_error(client.get("/v1/jobs", params={"limit": 0}), 422, "invalid_request")


def test_cancel_queued_job(client, pair):
    job_id = upload(client, pair).json()["id"]
    resp = client.delete(f"/v1/jobs/{job_id}")
    assert resp.status_code == 202 and resp.json()["status"] == "cancelled"
    assert_error(client.delete(f"/v1/jobs/{job_id}"), 409, "job_finished")


def test_cancel_running_job_flags_it(client, services, pair):
    job_id = upload(client, pair).json()["id"]
    services.jobs.start(job_id, "w")
    body = client.delete(f"/v1/jobs/{job_id}").json()
    assert body["status"] == "running" and body["cancel_requested"] is True


def finished_job(client, services, pair, artifacts):
    job_id = upload(client, pair).json()["id"]
    services.jobs.start(job_id, "w")
    stored = [
        StoredArtifact(name=n, size_bytes=services.store.put_bytes(job_id, n, data)) for n, data in artifacts.items()
    ]
    services.jobs.finish(job_id, JobStatus.succeeded, artifacts=stored)
    return job_id


def test_artifacts_are_served_with_media_types(client, services, pair):
    job_id = finished_job(
        client, services, pair, {"printable.stl": b"solid t\nendsolid t\n", "metrics.json": b'{"schema_version": 1}'}
    )
    job = client.get(f"/v1/jobs/{job_id}").json()
    assert [a["name"] for a in job["artifacts"]] == ["printable.stl", "metrics.json"]
    resp = client.get(job["artifacts"][0]["href"])
    assert resp.status_code == 200 and resp.headers["content-type"] == "model/stl"
    assert resp.content.startswith(b"solid t")
    assert client.get(f"/v1/jobs/{job_id}/metrics").json() == {"schema_version": 1}
    assert_error(client.get(f"/v1/jobs/{job_id}/artifacts/printable.obj"), 404, "artifact_not_produced")
    assert_error(client.get(f"/v1/jobs/{job_id}/artifacts/secret.txt"), 404, "unknown_artifact")
    assert_error(client.get(f"/v1/jobs/{job_id}/artifacts/left.png"), 404, "unknown_artifact")


@pytest.mark.parametrize(
    "path",
    ["..%2F..%2F..%2Fetc%2Fpasswd", "%2e%2e%2finputs%2fleft.png", "inputs%2Fleft.png", "%00", "printable.stl%00.png"],
)
def test_no_path_leaves_the_job_directory(client, services, pair, path):
    job_id = finished_job(client, services, pair, {"printable.stl": b"solid"})
    resp = client.get(f"/v1/jobs/{job_id}/artifacts/{path}")
    assert resp.status_code == 404 and resp.json()["code"] in {"unknown_artifact", "not_found"}


def test_artifacts_wait_for_success(client, pair):
    job_id = upload(client, pair).json()["id"]
    assert_error(client.get(f"/v1/jobs/{job_id}/artifacts/printable.stl"), 409, "job_not_succeeded")
    assert_error(client.get(f"/v1/jobs/{job_id}/metrics"), 409, "job_not_succeeded")


def read_events(resp):
    events, current = [], {}
    for line in resp.iter_lines():
        if not line:
            if current:
                events.append(current)
            current = {}
        elif not line.startswith(":"):
            key, _, value = line.partition(": ")
            current[key] = value
    return events


def test_events_follow_progress_to_the_final_state(client, services, pair):
    job_id = upload(client, pair).json()["id"]

    def work():
        time.sleep(0.2)
        services.jobs.start(job_id, "w")
        time.sleep(0.2)
        services.jobs.progress(job_id, "stereo", 40.0)
        time.sleep(0.2)
        services.jobs.finish(job_id, JobStatus.failed, error=ErrorResponse(code="no_texture", detail="flat"))

    thread = threading.Thread(target=work)
    thread.start()
    with client.stream("GET", f"/v1/jobs/{job_id}/events") as resp:
        assert resp.headers["content-type"].startswith("text/event-stream")
        events = read_events(resp)
    thread.join()
    kinds = [e["event"] for e in events]
    assert kinds[-1] == "failed" and set(kinds[:-1]) == {"progress"}
    states = [json.loads(e["data"]) for e in events]
    assert [s["status"] for s in states][:1] == ["queued"] and states[-1]["error"]["code"] == "no_texture"
    assert any(s["stage"] == "stereo" for s in states)
    assert [int(e["id"]) for e in events] == list(range(1, len(events) + 1))


def test_api_keys_guard_jobs(settings, services, pair):
    keyed = settings.model_copy(update={"api_keys": ["k1", "k2"]})
    services.settings = keyed
    with make_client(keyed, services) as c:
        assert_error(upload(c, pair), 401, "unauthorized")
        assert_error(upload(c, pair, headers={"X-API-Key": "nope"}), 401, "unauthorized")
        job_id = upload(c, pair, headers={"X-API-Key": "k1"}).json()["id"]
        assert c.get(f"/v1/jobs/{job_id}", headers={"X-API-Key": "k1"}).status_code == 200
        # Another key's holder cannot see, list or cancel it.
        assert_error(c.get(f"/v1/jobs/{job_id}", headers={"X-API-Key": "k2"}), 404, "job_not_found")
        assert c.get("/v1/jobs", headers={"X-API-Key": "k2"}).json()["total"] == 0
        assert c.get("/healthz").status_code == 200


def test_cors_closed_by_default_and_opened_by_settings(settings, services):
    preflight = {"Origin": "https://evil.example", "Access-Control-Request-Method": "POST"}
    with make_client(settings, services) as c:
        assert "access-control-allow-origin" not in c.options("/v1/jobs", headers=preflight).headers
    open_settings = settings.model_copy(update={"cors_origins": ["https://school.example"]})
    with make_client(open_settings, services) as c:
        resp = c.options("/v1/jobs", headers={**preflight, "Origin": "https://school.example"})
        assert resp.headers["access-control-allow-origin"] == "https://school.example"
        assert "access-control-allow-origin" not in c.options("/v1/jobs", headers=preflight).headers


def test_unexpected_errors_expose_no_trace(client, services, monkeypatch):
    def boom(job_id):
        raise RuntimeError("secret internals /etc/shadow")

    monkeypatch.setattr(services.jobs, "get", boom)
    resp = client.get(f"/v1/jobs/{uuid.uuid4()}")
    assert assert_error(resp, 500, "internal_error") == "internal server error"
    assert "secret" not in resp.text and "Traceback" not in resp.text


def test_store_down_is_503(client, services, monkeypatch):
    import redis

    def down(job_id):
        raise redis.ConnectionError("refused")

    monkeypatch.setattr(services.jobs, "get", down)
    assert_error(client.get(f"/v1/jobs/{uuid.uuid4()}"), 503, "job_store_unavailable")


def test_unknown_route_and_method_use_the_error_shape(client):
    assert_error(client.get("/v2/nothing"), 404, "not_found")
    assert_error(client.put("/v1/jobs"), 405, "method_not_allowed")
