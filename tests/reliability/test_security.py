"""Security properties the issue lists, checked where the route tests do not already: keys on every
route, the per-key quota, random ids, no free-form strings in rover requests, honest ``Allow``."""

from __future__ import annotations

import json
import time
import uuid
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient

from services.api.app.deps import Services
from shared.config import Settings
from shared.schemas import JobCreate, JobStatus
from tests.api.conftest import make_client, services, settings  # noqa: F401
from tests.reliability.conftest import Figures
from tests.utils.redis_server import redis_url  # noqa: F401
from tests.utils.stereo import pair_bytes

SPEC = json.loads((Path(__file__).resolve().parents[2] / "openapi" / "openapi.json").read_text())
KEYS = ["key-one", "key-two"]


@pytest.fixture
def keyed(settings: Settings, services: Services) -> Iterator[TestClient]:  # noqa: F811
    conf = settings.model_copy(update={"api_keys": KEYS, "max_active_jobs_per_key": 2})
    services.settings = conf
    with make_client(conf, services) as client:
        yield client


def upload(client: TestClient, key: str | None, seed: int = 0) -> Any:
    left, right, calib = pair_bytes(64, 48, seed=seed)
    files = {"left": ("l.png", left), "right": ("r.png", right), "calibration": ("c.json", calib)}
    headers = {} if key is None else {"X-API-Key": key}
    return client.post("/v1/jobs", files=files, data={"formats": "stl"}, headers=headers)


def test_every_job_route_needs_a_key_when_keys_are_configured(keyed: TestClient, figures: Figures) -> None:
    job_id = upload(keyed, KEYS[0]).json()["id"]
    checked = 0
    for template, item in SPEC["paths"].items():
        path = template.replace("{job_id}", job_id).replace("{name}", "printable.stl")
        for method in item:
            start = time.perf_counter()
            resp = keyed.request(method.upper(), path, headers={"X-API-Key": "not-a-key"})
            if template in ("/healthz", "/readyz", "/v1/limits"):
                # Probes stay open for orchestrators; the limits are what the page shows before a key is typed.
                assert resp.status_code != 401
                continue
            figures.status("security", resp.status_code, time.perf_counter() - start)
            assert resp.status_code == 401 and resp.json()["code"] == "unauthorized", (method, path)
            assert resp.headers["www-authenticate"] == "ApiKey"
            checked += 1
    assert checked == 7


def test_a_key_beyond_its_quota_gets_429_and_stores_nothing(keyed: TestClient, services: Services) -> None:  # noqa: F811
    first, second = (upload(keyed, KEYS[0], seed=s).json()["id"] for s in (1, 2))
    refused = upload(keyed, KEYS[0], seed=3)
    assert refused.status_code == 429 and refused.json()["code"] == "quota_exceeded"
    assert "quota is 2" in refused.json()["detail"]
    assert upload(keyed, KEYS[1], seed=4).status_code == 202  # another key is not held back
    stored = {p.name for p in services.store.root.iterdir()}  # type: ignore[attr-defined]
    assert len(stored) == 3 and {first, second} <= stored
    services.jobs.start(first, "w")
    services.jobs.finish(first, JobStatus.succeeded)
    assert upload(keyed, KEYS[0], seed=5).status_code == 202  # a finished job frees its slot


def test_job_ids_are_random_version_4_uuids(keyed: TestClient) -> None:
    ids = [upload(keyed, key, seed=i).json()["id"] for i, key in enumerate(KEYS * 2)]
    assert len(set(ids)) == len(ids)
    assert all(uuid.UUID(i).version == 4 and str(uuid.UUID(i)) == i for i in ids)


def _strings(schema: dict[str, Any], defs: dict[str, Any], where: str = "") -> Iterator[tuple[str, dict[str, Any]]]:
    if "$ref" in schema:
        yield from _strings(defs[schema["$ref"].rsplit("/", 1)[1]], defs, where)
        return
    if schema.get("type") == "string":
        yield where, schema
    for branch in schema.get("anyOf", []) + schema.get("allOf", []):
        yield from _strings(branch, defs, where)
    for name, prop in schema.get("properties", {}).items():
        yield from _strings(prop, defs, f"{where}.{name}")
    if "items" in schema:
        yield from _strings(schema["items"], defs, f"{where}[]")


def test_a_rover_request_has_no_field_that_could_carry_a_url() -> None:
    # No SSRF: the worker builds every URL from the configured bases; a request names a pair
    # only by enums and digits, and refuses unknown keys.
    schema = JobCreate.model_json_schema()
    strings = list(_strings(schema, schema.get("$defs", {})))
    assert strings
    for where, string in strings:
        assert "enum" in string or string.get("pattern", "").startswith("^\\d"), where
    assert schema["additionalProperties"] is False
    assert schema["$defs"]["RoverSource"]["additionalProperties"] is False


def test_method_mismatch_names_the_methods_the_path_has(keyed: TestClient) -> None:
    job_id = str(uuid.uuid4())
    for path, allowed in ((f"/v1/jobs/{job_id}", "DELETE, GET"), ("/v1/jobs", "GET, POST")):
        resp = keyed.put(path, headers={"X-API-Key": KEYS[0]})
        assert resp.status_code == 405 and resp.headers["allow"] == allowed
