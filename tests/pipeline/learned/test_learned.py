"""The package entry point (services/worker/pipeline/learned/__init__.py)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from services.worker.pipeline import learned
from services.worker.pipeline.learned.runtime import LearnedConfig
from services.worker.pipeline.learned.weights import ModelCache
from shared.errors import InputError, MissingWeightsError
from shared.schemas import StereoMethod
from tests.pipeline.learned.helpers import config_for, shifted_pair


@pytest.mark.parametrize("method", [StereoMethod.raft, StereoMethod.raft_realtime])
def test_exception_raft_without_weights(method: StereoMethod) -> None:
    left, right = shifted_pair(32, 64, 2)
    with pytest.raises(MissingWeightsError) as err:
        learned.infer_learned(left, right, method, LearnedConfig())
    assert err.value.code == "raft_weights_missing"


def test_config_points_raft_at_a_checkpoint_and_the_run_reports_back(raft_checkpoints: dict[str, Path]) -> None:
    config = config_for(raft_checkpoints["realtime"])
    left, right = shifted_pair(32, 64, 2)
    run = learned.infer_learned(left, right, StereoMethod.raft_realtime, config, iters=2)
    assert run.disparity.shape == (32, 64) and run.disparity.dtype == np.float32
    assert run.info["iterations"] == 2 and run.info["device"] == "cpu"
    assert learned.infer_learned(left, right, StereoMethod.raft_realtime, config, iters=1).info["iterations"] == 1


def test_networks_are_built_once_per_cache_the_caller_passes(raft_checkpoints: dict[str, Path]) -> None:
    models = ModelCache()
    config = config_for(raft_checkpoints["realtime"], models=models)
    left, right = shifted_pair(32, 64, 2)
    first = learned.infer_learned(left, right, StereoMethod.raft_realtime, config, iters=1)
    again = learned.infer_learned(left, right, StereoMethod.raft_realtime, config, iters=1)
    assert len(models) == 1
    # Without a cache the network is built afresh: the same weights, the same disparity.
    fresh = learned.infer_learned(left, right, StereoMethod.raft_realtime, config_for(config.raft_weights), iters=1)
    np.testing.assert_array_equal(first.disparity, again.disparity)
    np.testing.assert_array_equal(first.disparity, fresh.disparity)


def test_config_is_validated() -> None:
    with pytest.raises(ValueError):
        LearnedConfig(raft_iters=2)  # type: ignore[call-arg]  # iterations are a job option, not configuration


def test_package_reads_no_process_state() -> None:
    import inspect

    source = "".join(inspect.getsource(m) for m in (learned, learned.runtime))
    assert "get_settings" not in source and "threading.local" not in source and "global " not in source


def test_exception_classical_method() -> None:
    left, right = shifted_pair(8, 16, 1)
    with pytest.raises(InputError, match="not a learned"):
        learned.infer_learned(left, right, StereoMethod.sgbm, LearnedConfig())
    assert StereoMethod.sgbm not in learned.LEARNED_METHODS and StereoMethod.mccnn in learned.LEARNED_METHODS
