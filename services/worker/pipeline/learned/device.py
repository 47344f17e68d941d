"""Torch device choice for the learned matchers: CUDA when present, else CPU; a configured device wins."""

from __future__ import annotations

from typing import TYPE_CHECKING

from shared.errors import StageError

if TYPE_CHECKING:
    import torch


def select_device(requested: str | None) -> torch.device:
    """Return the device the learned matchers run on.

    ``requested`` (``LearnedConfig.device``: ``cpu``, ``cuda``, ``cuda:1``) wins; without it
    the first CUDA device is used when one is present, else the CPU.  An override naming an
    absent or invalid device raises :class:`StageError` rather than silently running elsewhere.
    """
    import torch

    if requested is None:
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    try:
        device = torch.device(requested)
    except RuntimeError as exc:
        raise StageError(
            f"MARSPRINT_DEVICE={requested!r} is not a torch device", stage="stereo", device=requested
        ) from exc
    if device.type == "cuda":
        index = device.index or 0
        if not torch.cuda.is_available() or index >= torch.cuda.device_count():
            raise StageError(
                f"MARSPRINT_DEVICE={requested!r} asks for a CUDA device this machine does not have",
                stage="stereo",
                device=requested,
                cuda_devices=torch.cuda.device_count(),
            )
    elif device.type != "cpu":
        raise StageError(
            f"MARSPRINT_DEVICE={requested!r}: only cpu and cuda devices are supported",
            stage="stereo",
            device=requested,
        )
    return device
