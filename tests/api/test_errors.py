"""The API's one error table: every code has a status, is answered with it, and is in the spec."""

from __future__ import annotations

import inspect
import json
import re
from pathlib import Path

import pytest
from fastapi import FastAPI
from fastapi.testclient import TestClient

from scripts import gen_openapi
from services.api.app.errors import HTTP_STATUS, error_catalogue, http_status, install_error_handlers, renamed_codes
from shared.errors import ERROR_CODES, MarsprintError

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def raising_client():
    app = FastAPI()
    install_error_handlers(app)

    @app.get("/raise/{code}")
    def _raise(code: str) -> None:
        cls = ERROR_CODES[code]
        # Some errors require structured fields (the stage, an array's shape) besides the detail.
        required = [
            p.name
            for p in inspect.signature(cls).parameters.values()
            if p.kind is p.KEYWORD_ONLY and p.default is p.empty
        ]
        raise cls("because a test said so", **{name: () for name in required})

    with TestClient(app, raise_server_exceptions=False) as client:
        yield client


def test_every_code_has_an_error_status():
    assert set(HTTP_STATUS) <= set(ERROR_CODES.values()) | {MarsprintError}
    for code, cls in ERROR_CODES.items():
        assert 400 <= http_status(cls) < 600, code


@pytest.mark.parametrize("code", sorted(ERROR_CODES))
def test_each_error_is_answered_with_its_status_and_code(raising_client, code):
    resp = raising_client.get(f"/raise/{code}")
    assert resp.status_code == http_status(ERROR_CODES[code])
    assert resp.json() == {"code": code, "detail": "because a test said so"}


def test_subclasses_inherit_their_base_status():
    from shared.errors import CameraModelError, PipelineError, SourceMalformedError, SourceUnreachableError

    assert http_status(CameraModelError) == http_status(PipelineError) == 422
    assert http_status(SourceUnreachableError) == http_status(SourceMalformedError) == 502


@pytest.fixture(scope="module")
def spec():
    return json.loads(gen_openapi.render())


def test_the_spec_lists_every_code_with_its_status(spec):
    listed = spec["components"]["schemas"]["ErrorResponse"]["x-error-codes"]
    assert listed == error_catalogue()
    assert [entry["code"] for entry in listed] == sorted(ERROR_CODES)
    for entry in listed:
        assert entry["status"] == http_status(ERROR_CODES[entry["code"]]) and entry["description"], entry


def test_the_changelog_keeps_every_old_name(spec):
    changelog = spec["info"]["description"].split("## Changelog", 1)[1]
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    renames = renamed_codes()
    assert renames
    for old, news in renames.items():
        line = next(ln for ln in changelog.splitlines() if ln.startswith(f"- `{old}` →"))
        assert all(f"`{new}`" in line for new in news), line
        readme_line = next((ln for ln in readme.splitlines() if re.match(rf"\|\s*`{old}`\s*\|", ln)), "")
        assert readme_line and all(f"`{new}`" in readme_line for new in news), f"README does not map {old}"
