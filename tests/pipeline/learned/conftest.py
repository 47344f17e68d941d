"""Fixtures for the learned matchers."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from tests.pipeline.learned.helpers import random_checkpoint


@pytest.fixture(scope="session")
def raft_checkpoints(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """Random-valued checkpoints saved as upstream saves them: ``torch.save(model.state_dict())``."""
    root = tmp_path_factory.mktemp("raft-weights")
    paths = {}
    for name in ("middlebury", "realtime"):
        paths[name] = root / f"raftstereo-{name}.pth"
        torch.save(random_checkpoint(name), paths[name])
    return paths
