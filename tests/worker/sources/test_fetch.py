"""``fetch_stereo_pair`` and ``marsprint fetch`` end to end against the local API stand-in."""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path

import pytest
from PIL import Image

from services.worker.cli.main import main
from services.worker.pipeline.camera.parsers import load_camera_model
from services.worker.sources import fetch_stereo_pair
from shared.config import get_settings
from shared.errors import SourceError
from tests.worker.sources.conftest import NasaServer
from tests.worker.sources.test_client import free_port


@pytest.fixture
def cli_env(nasa_server: NasaServer, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Iterator[NasaServer]:
    monkeypatch.setenv("MARSPRINT_MSL_API_BASE", f"{nasa_server.base}/api/v1/raw_image_items/")
    monkeypatch.setenv("MARSPRINT_M2020_API_BASE", f"{nasa_server.base}/rss/api/")
    monkeypatch.setenv("MARSPRINT_NASA_ALLOWED_HOSTS", '["127.0.0.1"]')
    monkeypatch.setenv("MARSPRINT_SOURCE_CACHE_DIR", str(tmp_path / "cache"))
    monkeypatch.setenv("MARSPRINT_SOURCE_PAGE_SIZE", "2")
    monkeypatch.setenv("MARSPRINT_HTTP_TIMEOUT_S", "0.4")
    monkeypatch.setenv("MARSPRINT_HTTP_RETRIES", "1")
    monkeypatch.setenv("MARSPRINT_HTTP_BACKOFF_S", "0.01")
    get_settings.cache_clear()
    yield nasa_server
    get_settings.cache_clear()


def test_feature_cli_fetch_m2020_end_to_end(
    cli_env: NasaServer, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "pair"
    rc = main(["fetch", "--mission", "m2020", "--sol", "340", "--sclk", "0697121914", "-o", str(out)])
    assert rc == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["left_image_id"] == "NLF_0340_0697121914_417ECM_N0090364NCAM00420_01_195J"
    assert summary["right_image_id"] == "NRF_0340_0697121914_417ECM_N0090364NCAM00420_01_195J"
    names = {p.name for p in out.iterdir()}
    assert {
        "left.png",
        "right.png",
        "left_model.json",
        "right_model.json",
        "left_record.json",
        "right_record.json",
        "pair.json",
    } <= names
    assert Image.open(out / "left.png").size == (1288, 968)
    model = load_camera_model(out / "left_model.json")
    assert model.kind == "CAHVORE" and not model.approximate
    assert load_camera_model(out / "left_record.json").c.tolist() == model.c.tolist()
    assert json.loads((out / "pair.json").read_text())["credit"] == "NASA/JPL-Caltech"
    # Six feed records at two per page: the client paged through all of them.
    assert sum("/rss/api/" in r for r in cli_env.requests) == 3

    # The second fetch takes the images from the cache keyed by image id.
    cli_env.requests.clear()
    assert (
        main(["fetch", "--mission", "m2020", "--sol", "340", "--sclk", "697121915.25", "-o", str(tmp_path / "b")]) == 0
    )
    assert not any(r.endswith(".png") for r in cli_env.requests)
    assert (tmp_path / "b" / "right.png").read_bytes() == (out / "right.png").read_bytes()


def test_feature_msl_nominal_fallback(nasa_server: NasaServer, tmp_path: Path) -> None:
    pair = fetch_stereo_pair(
        "msl", 1431, "524534514", "navcam", settings=nasa_server.settings(tmp_path), out_dir=tmp_path / "msl"
    )
    assert pair.approximate_camera_model and pair.left_model.approximate and pair.right_model.approximate
    assert pair.ids["left_image_id"] == "NLB_524534514EDR_F0562034NCAM00280M_"
    assert pair.left_path.name == "left.jpg" and Image.open(pair.right_path).size == (1024, 1024)
    saved = json.loads(pair.left_model_path.read_text())
    assert saved["approximate"] and saved["meta"]["instrument"] == "NAV_LEFT_B"
    assert json.loads((tmp_path / "msl" / "pair.json").read_text())["approximate_camera_model"] is True


@pytest.mark.parametrize(
    ("mission", "sol", "sclk", "code"),
    [
        ("m2020", 340, "0697122000", "thumbnail_only"),
        ("m2020", 340, "0697122100", "no_stereo_partner"),
        ("msl", 1431, "524534600", "thumbnail_only"),
        ("msl", 1431, "524534700", "no_stereo_partner"),
        ("msl", 1432, "524534514", "source_not_found"),
    ],
)
def test_exception_fetch_answers(
    nasa_server: NasaServer, tmp_path: Path, mission: str, sol: int, sclk: str, code: str
) -> None:
    with pytest.raises(SourceError) as info:
        fetch_stereo_pair(mission, sol, sclk, "navcam", settings=nasa_server.settings(tmp_path), out_dir=tmp_path / "o")
    assert info.value.code == code


@pytest.mark.parametrize(
    ("mode", "code"),
    [
        ("slow", "source_timeout"),
        ("malformed", "source_malformed"),
        ("wrong_shape", "source_malformed"),
        ("unreachable", "source_unreachable"),
    ],
)
def test_exception_cli_reports_each_failure(
    cli_env: NasaServer,
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
    mode: str,
    code: str,
) -> None:
    if mode == "unreachable":
        monkeypatch.setenv("MARSPRINT_M2020_API_BASE", f"http://127.0.0.1:{free_port()}/rss/api/")
        get_settings.cache_clear()
    else:
        cli_env.mode = mode
    rc = main(["fetch", "--mission", "m2020", "--sol", "340", "--sclk", "0697121914", "-o", str(tmp_path / "x")])
    assert rc == 2
    assert f"[{code}]" in capsys.readouterr().err
