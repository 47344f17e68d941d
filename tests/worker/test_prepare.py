"""The worker layer's half of a job (services/worker/prepare.py): decoding, limits, configuration."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from services.worker import prepare
from shared.config import Settings
from shared.errors import ImageTooLargeError
from shared.schemas import JobOptions


def _png(path: Path, h: int, w: int) -> Path:
    Image.fromarray(np.random.default_rng(0).integers(0, 255, (h, w), np.uint8)).save(path)
    return path


def test_load_pair_refuses_what_the_settings_refuse(tmp_path: Path) -> None:
    left, right = _png(tmp_path / "l.png", 40, 50), _png(tmp_path / "r.png", 40, 50)
    job = prepare.load_pair(left, right, None, Settings(_env_file=None, max_image_pixels=2000))
    assert job.left.shape == (40, 50) and job.calibration is None and job.camera_models is None
    with pytest.raises(ImageTooLargeError):
        prepare.load_pair(left, right, None, Settings(_env_file=None, max_image_pixels=1999))


def test_run_context_carries_the_deployment_limits_and_learned_configuration(tmp_path: Path) -> None:
    settings = Settings(_env_file=None, max_work_pixels=999, device="cpu", raft_weights="a.pth", weights_dir=tmp_path)
    ctx = prepare.run_context(settings, JobOptions(), tmp_path / "out")
    assert ctx.max_work_pixels == 999 and ctx.options == JobOptions()
    assert (ctx.learned.device, ctx.learned.raft_weights, ctx.learned.weights_dir) == ("cpu", "a.pth", tmp_path)
    assert prepare.learned_config(settings, raft_weights="b.pth").raft_weights == "b.pth"


def test_raw_pairs_carry_where_the_rover_stood(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import json

    from services.worker import sources
    from services.worker.sources.fetch import FetchedPair
    from shared.schemas import RoverSource
    from tests.pipeline.camera.helpers import m2020_record

    record = m2020_record()
    left, right = _png(tmp_path / "l.png", 40, 50), _png(tmp_path / "r.png", 40, 50)
    (tmp_path / "rec.json").write_text(json.dumps(record))
    pose = {"site": 9, "drive": "364", "rover_xyz": [0.717466, -20.9614, -1.13208],
            "rover_attitude": [0.342374, 0.0459087, 0.0248574, -0.938112]}  # fmt: skip
    assert prepare.rover_pose_from_file(tmp_path / "rec.json") == pose
    assert prepare.rover_pose_from_file(left) == {}  # not a record: no pose, no error
    raw = prepare.load_raw_pair(left, right, tmp_path / "rec.json", tmp_path / "rec.json", Settings(_env_file=None))
    assert raw.source == pose and raw.camera_models is not None

    from services.worker.pipeline.camera.parsers import from_api_record

    model = from_api_record(record)
    fetched = FetchedPair(
        "m2020", "navcam", 340, "697121914", left, right, model, model, left, right, record, record,
        {"left_image_id": "L", "right_image_id": "R"}, False,
    )  # fmt: skip
    monkeypatch.setattr(sources, "fetch_stereo_pair", lambda *a, **k: fetched)
    source = RoverSource(mission="m2020", sol=340, sclk="697121914", camera="navcam")
    job = prepare.fetch_rover_pair(source, Settings(_env_file=None), tmp_path)
    assert job.source is not None and {k: job.source[k] for k in pose} == pose
    assert job.source["sclk"] == "697121914" and job.source["left_image_id"] == "L"
