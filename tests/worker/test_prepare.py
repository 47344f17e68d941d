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
