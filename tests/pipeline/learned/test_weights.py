"""Reading checkpoints, the typed errors of absent files, and the caller-owned network cache."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from services.worker.pipeline.learned import weights
from services.worker.pipeline.learned.psmnet.infer import infer_disparity as psmnet
from services.worker.pipeline.learned.runtime import LearnedConfig
from shared.errors import ExtrasMissingError, InvalidWeightsError, MissingWeightsError
from tests.pipeline.learned.helpers import shifted_pair


def test_read_state_dict_unwraps_and_strips(tmp_path: Path) -> None:
    path = tmp_path / "wrapped.tar"
    torch.save({"state_dict": {"module.x.weight": torch.zeros(1)}}, path)
    assert list(weights.read_state_dict(path)) == ["x.weight"]
    junk = tmp_path / "junk.pth"
    junk.write_bytes(b"not a checkpoint")
    with pytest.raises(InvalidWeightsError, match="cannot read"):
        weights.read_state_dict(junk)


def test_model_cache_builds_once_per_key() -> None:
    calls: list[str] = []

    def build(name: str) -> object:
        calls.append(name)
        return object()

    cache = weights.ModelCache()
    assert cache.get("a", lambda: build("a")) is cache.get("a", lambda: build("a"))
    assert cache.get("b", lambda: build("b")) is not cache.get("a", lambda: build("a"))
    assert calls == ["a", "b"] and len(cache) == 2
    assert weights.cached_model(None, "a", lambda: build("a")) is not cache.get("a", lambda: build("a"))
    assert calls == ["a", "b", "a"]  # no cache: built every time
    cache.clear()
    assert len(cache) == 0


def test_exception_raft_file_not_given_or_absent(tmp_path: Path) -> None:
    with pytest.raises(MissingWeightsError) as err:
        weights.raft_weights_file(None)
    assert err.value.code == "raft_weights_missing" and "MARSPRINT_RAFT_WEIGHTS" in err.value.detail
    with pytest.raises(MissingWeightsError, match="does not exist") as err:
        weights.raft_weights_file(tmp_path / "nope.pth")
    assert err.value.code == "raft_weights_missing"


def test_exception_psmnet_file_not_given_or_absent(tmp_path: Path) -> None:
    for path in (None, tmp_path / "psmnet.tar"):
        with pytest.raises(ExtrasMissingError, match="setup_extras.sh") as err:
            weights.psmnet_weights_file(path)
        assert err.value.code == "extras_missing"
    # The matcher raises it too, before loading torch's network.
    left, right = shifted_pair(8, 16, 1)
    with pytest.raises(ExtrasMissingError):
        psmnet(left, right, config=LearnedConfig(device="cpu"))
