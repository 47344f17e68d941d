from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from services.worker.pipeline.learned.raft.config import MIDDLEBURY, REALTIME
from services.worker.pipeline.learned.raft.infer import infer_disparity
from services.worker.pipeline.params import LearnedParams
from shared.errors import InputShapeError, InvalidWeightsError, MissingWeightsError
from tests.pipeline.learned.helpers import config_for, shifted_pair


def test_smoke_small_pair(raft_checkpoints: dict[str, Path]) -> None:
    left, right = shifted_pair(64, 96, 4)
    config = config_for(raft_checkpoints["middlebury"])
    run = infer_disparity(left, right, MIDDLEBURY, iters=2, config=config)
    disp, info = run.disparity, run.info
    assert disp.shape == (64, 96) and disp.dtype == np.float32
    assert not np.any(disp <= 0)  # non-positive disparities carry no depth: NaN
    assert info["iterations"] == 2 and info["device"] == "cpu" and info["bands"] == 1
    assert info["method"] == "raftstereo-middlebury" and info["seconds"] > 0


def test_realtime_640x480_reports_iterations_and_time(raft_checkpoints: dict[str, Path]) -> None:
    left, right = shifted_pair(480, 640, 12)
    run = infer_disparity(left, right, REALTIME, config=config_for(raft_checkpoints["realtime"]))
    disp, info = run.disparity, run.info
    assert disp.shape == (480, 640) and disp.dtype == np.float32
    assert info["iterations"] == REALTIME.valid_iters == 7
    assert info["mixed_precision"] is False  # CPU never runs float16
    assert 0 < info["seconds"] < 600


@pytest.mark.slow
def test_middlebury_640x480_on_cpu(raft_checkpoints: dict[str, Path]) -> None:
    left, right = shifted_pair(480, 640, 12)
    config = config_for(raft_checkpoints["middlebury"])
    run = infer_disparity(left, right, MIDDLEBURY, iters=2, config=config)
    assert run.disparity.shape == (480, 640)
    assert run.info["iterations"] == 2


def test_iterations_precedence(raft_checkpoints: dict[str, Path]) -> None:
    left, right = shifted_pair(32, 64, 2)
    config = config_for(raft_checkpoints["realtime"])
    assert infer_disparity(left, right, REALTIME, iters=1, config=config).info["iterations"] == 1
    # The job's raft_iters unset: the checkpoint's own count.
    assert infer_disparity(left, right, REALTIME, config=config).info["iterations"] == REALTIME.valid_iters


def test_large_frames_run_in_row_bands(raft_checkpoints: dict[str, Path]) -> None:
    left, right = shifted_pair(200, 64, 3)
    config = config_for(raft_checkpoints["realtime"])
    params = LearnedParams(raft_tile_max_pixels=96 * 64, tile_overlap_rows=16)
    whole = infer_disparity(left, right, REALTIME, iters=2, config=config)
    banded = infer_disparity(left, right, REALTIME, iters=2, config=config, params=params)
    assert banded.disparity.shape == whole.disparity.shape
    assert banded.info["bands"] == 3 and whole.info["bands"] == 1


def test_max_disparity_bounds_validity(raft_checkpoints: dict[str, Path]) -> None:
    left, right = shifted_pair(32, 64, 2)
    config = config_for(raft_checkpoints["realtime"])
    free = infer_disparity(left, right, REALTIME, iters=1, config=config).disparity
    assert np.isfinite(free).any()
    cap = float(np.nanmedian(free))
    bounded = infer_disparity(left, right, REALTIME, iters=1, config=config, max_disparity=cap).disparity
    assert np.nanmax(bounded) <= cap
    assert np.array_equal(np.isfinite(bounded), np.isfinite(free) & (np.nan_to_num(free) <= cap))


def test_exception_without_weights() -> None:
    left, right = shifted_pair(32, 64, 2)
    with pytest.raises(MissingWeightsError) as err:
        infer_disparity(left, right, MIDDLEBURY, config=config_for(None))
    assert err.value.code == "raft_weights_missing"


def test_exception_wrong_checkpoint_for_config(raft_checkpoints: dict[str, Path]) -> None:
    left, right = shifted_pair(32, 64, 2)
    with pytest.raises(InvalidWeightsError, match="does not fit RAFTStereo"):
        infer_disparity(left, right, REALTIME, config=config_for(raft_checkpoints["middlebury"]))


def test_exception_bad_shapes(raft_checkpoints: dict[str, Path]) -> None:
    config = config_for(raft_checkpoints["realtime"])
    with pytest.raises(InputShapeError):
        infer_disparity(np.zeros((8, 8, 3), np.float32), np.zeros((8, 8, 3), np.float32), REALTIME, config=config)
    with pytest.raises(InputShapeError):
        infer_disparity(np.zeros((8, 8), np.float32), np.zeros((8, 9), np.float32), REALTIME, config=config)


@pytest.mark.gpu
@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
def test_cuda_mixed_precision(raft_checkpoints: dict[str, Path]) -> None:
    left, right = shifted_pair(480, 640, 12)
    config = config_for(raft_checkpoints["middlebury"]).model_copy(update={"device": "cuda"})
    run = infer_disparity(left, right, MIDDLEBURY, config=config)
    disp, info = run.disparity, run.info
    assert disp.shape == (480, 640) and disp.dtype == np.float32
    assert info["device"].startswith("cuda") and info["mixed_precision"] is True and info["iterations"] == 32
