from __future__ import annotations

from pathlib import Path

import pytest
import torch

from services.worker.pipeline.learned.device import select_device
from shared.errors import StageError


def test_default_is_cuda_when_present_else_cpu() -> None:
    device = select_device(None)
    assert device.type == ("cuda" if torch.cuda.is_available() else "cpu")


def test_override_cpu() -> None:
    assert select_device("cpu") == torch.device("cpu")


@pytest.mark.parametrize("name", ["cuda:7", "tpu", "mps"])
def test_exception_unavailable_or_unsupported_override(name: str, tmp_path: Path) -> None:
    if name == "cuda:7" and torch.cuda.device_count() > 7:
        pytest.skip("this machine has eight GPUs")
    with pytest.raises(StageError, match="MARSPRINT_DEVICE"):
        select_device(name)
