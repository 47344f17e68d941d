"""Helpers shared by the learned matchers: input checks, padding, output validity, timing."""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

from services.worker.pipeline.checks import check_same_shape, check_shape
from services.worker.pipeline.learned.tiling import run_in_row_bands
from shared.errors import InputError

if TYPE_CHECKING:
    import torch

Float32Array = npt.NDArray[np.float32]


def check_pair(left: np.ndarray, right: np.ndarray) -> tuple[Float32Array, Float32Array]:
    """Validate a grey pair and return it as contiguous float32.

    Parameters
    ----------
    left, right : (H, W) float, grey levels in [0, 1]

    Raises
    ------
    InputShapeError
        Not 2-D, or the shapes differ.
    InputError
        Non-finite values.
    """
    check_shape(left, ("H", "W"), "left")
    check_shape(right, ("H", "W"), "right")
    check_same_shape(left, right, ("left", "right"))
    out = []
    for name, img in (("left", left), ("right", right)):
        arr = np.ascontiguousarray(img, dtype=np.float32)
        if not np.isfinite(arr).all():
            raise InputError(f"{name} image has non-finite grey levels", name=name)
        out.append(arr)
    return out[0], out[1]


def finalize_disparity(disparity: np.ndarray, max_disparity: float | None) -> Float32Array:
    """Return float32 disparity with NaN where it gives no depth (≤ 0) or exceeds ``max_disparity``."""
    disp = np.asarray(disparity, dtype=np.float32).copy()
    bad = ~np.isfinite(disp) | (disp <= 0)
    if max_disparity is not None:
        bad |= disp > max_disparity
    disp[bad] = np.nan
    return disp


def pad_to_multiple(
    x: torch.Tensor, multiple: int, min_size: int = 0
) -> tuple[torch.Tensor, tuple[int, int, int, int]]:
    """Replicate-pad the last two axes of ``x`` (…, H, W) up to a multiple (and at least ``min_size``).

    Padding is split evenly between the two sides, so the image stays centred in the
    network's field of view.  Returns the padded tensor and ``(left, right, top, bottom)``.
    """
    import torch.nn.functional as F

    h, w = x.shape[-2:]
    ht = max(-(-h // multiple) * multiple, -(-min_size // multiple) * multiple)
    wd = max(-(-w // multiple) * multiple, -(-min_size // multiple) * multiple)
    pad = ((wd - w) // 2, wd - w - (wd - w) // 2, (ht - h) // 2, ht - h - (ht - h) // 2)
    if pad == (0, 0, 0, 0):
        return x, pad
    return F.pad(x, pad, mode="replicate"), pad


def unpad(x: torch.Tensor, pad: tuple[int, int, int, int]) -> torch.Tensor:
    """Undo :func:`pad_to_multiple` on the last two axes."""
    h, w = x.shape[-2:]
    return x[..., pad[2] : h - pad[3], pad[0] : w - pad[1]]


def run_network_on_pair(
    network: Callable[[torch.Tensor, torch.Tensor], torch.Tensor],
    left: Float32Array,
    right: Float32Array,
    *,
    device: torch.device,
    normalise: Callable[[torch.Tensor], torch.Tensor],
    multiple: int,
    min_size: int = 0,
    max_pixels: int,
    overlap: int,
) -> tuple[Float32Array, int, float]:
    """Run a disparity network on a grey pair: RGB stacking, padding, row bands, no gradients, timing.

    Parameters
    ----------
    network : callable
        ``(left, right)`` (1, 3, h, w) normalised tensors → (1, h, w) disparity tensor, pixels.
    left, right : (H, W) float32
        Grey images, levels in [0, 1].
    device : torch.device
        Where the network runs.
    normalise : callable
        Maps the (2, 3, h, w) grey-stacked pair to the network's input scale.
    multiple, min_size : int
        Padded band sizes are multiples of ``multiple`` and at least ``min_size`` (replicate padding).
    max_pixels, overlap : int
        Row-band tiling (see :func:`run_in_row_bands`).

    Returns
    -------
    disparity : (H, W) float32
    bands : int
        Network calls.
    seconds : float
        Wall time, CUDA synchronised.
    """
    import torch

    def run_band(lb: Float32Array, rb: Float32Array) -> Float32Array:
        pair = torch.from_numpy(np.stack([lb, rb])).to(device)[:, None].expand(2, 3, *lb.shape)
        pair, pad = pad_to_multiple(normalise(pair), multiple, min_size)
        with torch.inference_mode():
            disp = network(pair[:1], pair[1:])
        return np.asarray(unpad(disp, pad)[0].float().cpu().numpy(), dtype=np.float32)

    start = time.perf_counter()
    disparity, bands = run_in_row_bands(
        run_band, left, right, max_pixels=max_pixels, overlap=overlap, multiple=multiple
    )
    if device.type == "cuda":
        torch.cuda.synchronize(device)
    return disparity, bands, time.perf_counter() - start

