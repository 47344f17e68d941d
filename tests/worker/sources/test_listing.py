"""``all_at_position``: every stereo pair of a sol at one rover position, from the local API stand-in."""

from __future__ import annotations

import copy
import uuid
from pathlib import Path
from typing import Any
from urllib.parse import urlsplit

import pytest

from services.worker.pair_tasks import resolve_pairs
from services.worker.sources.listing import list_stereo_pairs, pairs_at_position
from shared.errors import RoverPositionAmbiguousError, SourceNotFoundError, TooManyPairsError
from shared.schemas import JobKind, JobOptions, RoverPairsSource, TaskPayload
from tests.worker.sources.conftest import NasaServer

BASE = "NLF_0340_0697121914_417ECM_N0090364NCAM00420_01_195J"


def _exposure(server: NasaServer, sclk: float, drive: str, tag: str) -> None:
    """Add a left/right full-frame pair at ``sclk`` (copies of the fixture's first pair)."""
    lefts = [r for r in server.m2020_images if r["imageid"] == BASE]
    rights = [r for r in server.m2020_images if r["imageid"] == "N" + "R" + BASE[2:]]
    for record in (lefts[0], rights[0]):
        new = copy.deepcopy(record)
        new["imageid"] = record["imageid"].replace("0697121914", tag)
        new["extended"]["sclk"] = f"{sclk + (0.015 if record is rights[0] else 0.0):.3f}"
        new["drive"] = drive
        old_url = record["image_files"]["full_res"]
        new["image_files"] = {**record["image_files"], "full_res": old_url.replace("0697121914", tag)}
        server.images[urlsplit(new["image_files"]["full_res"]).path] = server.images[urlsplit(old_url).path]
        server.m2020_images.append(new)


@pytest.fixture
def sol(nasa_server: NasaServer) -> NasaServer:
    # The fixture sol: one full pair at 697121915.25 (site 9, drive 364), a lone left tile, thumbnails.
    nasa_server.m2020_images = list(nasa_server.m2020_images)  # the session's records stay as they are
    _exposure(nasa_server, 697121990.0, "364", "0697121990")  # a second pair where the rover stood
    _exposure(nasa_server, 697130000.0, "420", "0697130000")  # after a drive
    return nasa_server


def payload(**source: Any) -> TaskPayload:
    src = RoverPairsSource(mission="m2020", sol=340, camera="navcam", **source)
    return TaskPayload(job_id=uuid.uuid4(), kind=JobKind.rover, options=JobOptions(), source=src)


def test_listing_pairs_every_exposure_and_names_its_position(sol: NasaServer, tmp_path: Path) -> None:
    listed = list_stereo_pairs("m2020", 340, "navcam", settings=sol.settings(tmp_path))
    assert [p.sclk for p in listed] == ["697121915.250", "697121990.000", "697130000.000"]
    assert [p.position for p in listed] == [(9, 364), (9, 364), (9, 420)]
    assert listed[0].right_id.startswith("NRF_")


def test_every_pair_at_the_anchor_pairs_position(sol: NasaServer, tmp_path: Path) -> None:
    settings = sol.settings(tmp_path)
    pairs = resolve_pairs(payload(all_at_position=True, sclk="697121914"), settings)
    assert [p.source.sclk for p in pairs if p.source] == ["697121915.250", "697121990.000"]
    assert [p.index for p in pairs] == [0, 1]
    later = resolve_pairs(payload(all_at_position=True, sclk="697130000"), settings)
    assert len(later) == 1


def test_a_sol_of_several_positions_needs_an_anchor(sol: NasaServer, tmp_path: Path) -> None:
    with pytest.raises(RoverPositionAmbiguousError) as err:
        resolve_pairs(payload(all_at_position=True), sol.settings(tmp_path))
    assert "drive 364" in err.value.detail and "drive 420" in err.value.detail


def test_more_pairs_at_the_position_than_the_cap(sol: NasaServer, tmp_path: Path) -> None:
    with pytest.raises(TooManyPairsError) as err:
        resolve_pairs(payload(all_at_position=True, sclk="697121914"), sol.settings(tmp_path, max_pairs_per_job=1))
    assert err.value.fields == {"pairs": 2, "limit": 1}


def test_an_anchor_without_a_pair(sol: NasaServer, tmp_path: Path) -> None:
    with pytest.raises(SourceNotFoundError):
        resolve_pairs(payload(all_at_position=True, sclk="600000000"), sol.settings(tmp_path))


def test_position_filter_without_positions_keeps_the_anchor_only() -> None:
    from services.worker.sources.listing import ListedPair

    pairs = [ListedPair("10.000", None, "a", "b"), ListedPair("20.000", None, "c", "d")]
    assert [p.sclk for p in pairs_at_position(pairs, "20", 1.0)] == ["20.000"]
    assert pairs_at_position(pairs, None, 1.0) == []


def test_named_clocks_resolve_in_order(tmp_path: Path) -> None:
    from shared.config import Settings

    pairs = resolve_pairs(payload(sclks=["3", "1", "2"]), Settings(_env_file=None))
    assert [p.source.sclk for p in pairs if p.source] == ["3", "1", "2"]
    assert [p.label for p in pairs] == ["sclk 3", "sclk 1", "sclk 2"]
