"""The HTTP client: allowed hosts only, retries with backoff, typed errors for every failure."""

from __future__ import annotations

from pathlib import Path

import pytest

from services.worker.sources.apis import MslApi
from services.worker.sources.client import HttpClient
from shared.config import Settings
from shared.errors import (
    ImageTooLargeError,
    SourceHostNotAllowedError,
    SourceMalformedError,
    SourceNotFoundError,
    SourceTimeoutError,
    SourceUnreachableError,
)
from tests.utils.redis_server import free_port
from tests.worker.sources.conftest import NasaServer


def test_exception_refuses_hosts_outside_the_list(nasa_server: NasaServer, tmp_path: Path) -> None:
    client = HttpClient(nasa_server.settings(tmp_path))
    with pytest.raises(SourceHostNotAllowedError, match="mars.nasa.gov"):
        client.get_json("https://mars.nasa.gov/api/v1/raw_image_items/")
    with pytest.raises(SourceHostNotAllowedError):
        client.get_json("file:///etc/passwd")
    # A base URL on a host that is not allowed is refused before any request.
    settings = nasa_server.settings(tmp_path, nasa_allowed_hosts=["mars.nasa.gov"])
    with pytest.raises(SourceHostNotAllowedError, match="127.0.0.1"):
        MslApi(HttpClient(settings), settings)
    assert nasa_server.requests == []


def test_exception_redirect_off_the_list(nasa_server: NasaServer, tmp_path: Path) -> None:
    nasa_server.mode = "redirect_out"
    client = HttpClient(nasa_server.settings(tmp_path))
    with pytest.raises(SourceHostNotAllowedError, match="example.com"):
        client.get_json(f"{nasa_server.base}/api/v1/raw_image_items/")


def test_feature_retries_with_exponential_backoff(nasa_server: NasaServer, tmp_path: Path) -> None:
    nasa_server.mode, nasa_server.failures_left = "flaky", 2
    waits: list[float] = []
    settings = nasa_server.settings(tmp_path, http_retries=3, http_backoff_s=0.01)
    body = HttpClient(settings, sleep=waits.append).get_json(
        f"{nasa_server.base}/api/v1/raw_image_items/",
        {"per_page": 2, "page": 0, "condition_1": "msl:mission"},
    )
    assert body["items"] and waits == [0.01, 0.02]
    assert len(nasa_server.requests) == 3


def test_exception_timeout(nasa_server: NasaServer, tmp_path: Path) -> None:
    nasa_server.mode = "slow"
    waits: list[float] = []
    client = HttpClient(nasa_server.settings(tmp_path, http_timeout_s=0.2, http_retries=1), sleep=waits.append)
    with pytest.raises(SourceTimeoutError) as info:
        client.get_json(f"{nasa_server.base}/rss/api/")
    assert info.value.code == "source_timeout" and info.value.fields["attempts"] == 2 and waits == [0.01]


def test_exception_unreachable(tmp_path: Path) -> None:
    settings = Settings(nasa_allowed_hosts=["127.0.0.1"], http_retries=1, http_backoff_s=0.0)
    with pytest.raises(SourceUnreachableError) as info:
        HttpClient(settings).get_json(f"http://127.0.0.1:{free_port()}/rss/api/")
    assert info.value.code == "source_unreachable"


def test_exception_server_errors_after_retries(nasa_server: NasaServer, tmp_path: Path) -> None:
    nasa_server.mode = "error500"
    with pytest.raises(SourceUnreachableError, match="2 attempts"):
        HttpClient(nasa_server.settings(tmp_path)).get_json(f"{nasa_server.base}/rss/api/")
    assert len(nasa_server.requests) == 2


def test_exception_not_json(nasa_server: NasaServer, tmp_path: Path) -> None:
    nasa_server.mode = "malformed"
    with pytest.raises(SourceMalformedError, match="not JSON"):
        HttpClient(nasa_server.settings(tmp_path)).get_json(f"{nasa_server.base}/rss/api/")


def test_exception_not_found_and_size_cap(nasa_server: NasaServer, tmp_path: Path) -> None:
    client = HttpClient(nasa_server.settings(tmp_path))
    with pytest.raises(SourceNotFoundError):
        client.get_bytes(f"{nasa_server.base}/no/such/file.png")
    image_path = next(iter(nasa_server.images))
    capped = HttpClient(nasa_server.settings(tmp_path, max_upload_bytes=1000))
    with pytest.raises(ImageTooLargeError):
        capped.get_bytes(f"{nasa_server.base}{image_path}")
