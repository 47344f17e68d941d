"""Shared helpers of the learned-matcher tests: official-layout checkpoints, stereo pairs, configurations."""

from __future__ import annotations

import gzip
import json
from collections import OrderedDict
from pathlib import Path
from typing import Any

import numpy as np
import torch

from services.worker.pipeline.learned.runtime import LearnedConfig

#: Names, shapes and dtypes of every tensor in the official RAFT-Stereo checkpoints, derived from
#: the upstream state_dict() of the DataParallel-wrapped model (princeton-vl/RAFT-Stereo@6068c1a).
LAYOUTS = Path(__file__).resolve().parents[2] / "fixtures" / "raftstereo_state_dict_layouts.json.gz"


def layout(name: str) -> list[tuple[str, tuple[int, ...], str]]:
    """``[(key, shape, dtype)]`` of the ``middlebury`` or ``realtime`` checkpoint, in file order."""
    with gzip.open(LAYOUTS, "rt", encoding="utf-8") as fh:
        data = json.load(fh)
    return [(k, tuple(s), t) for k, s, t in data[name]["keys"]]


def random_checkpoint(name: str, seed: int = 0) -> OrderedDict[str, torch.Tensor]:
    """A state dict with exactly the official keys (``module.`` prefixes) and random values.

    Values are small so 32 random GRU iterations stay finite; BatchNorm variances positive;
    ``norm3`` and ``downsample.1`` (one module upstream) hold equal values, as in the real files.
    """
    gen = torch.Generator().manual_seed(seed)
    state: OrderedDict[str, torch.Tensor] = OrderedDict()
    for key, shape, dtype in layout(name):
        if dtype == "int64":
            state[key] = torch.zeros(shape, dtype=torch.int64)
        elif key.endswith("running_var"):
            state[key] = 0.5 + torch.rand(shape, generator=gen)
        else:
            state[key] = 0.05 * torch.randn(shape, generator=gen)
    for key in state:
        if ".downsample.1." in key:
            # One module under two names upstream: both keys hold the same tensor values.
            state[key] = state[key.replace(".downsample.1.", ".norm3.")].clone()
    return state


def config_for(path: Path | None, **extra: Any) -> LearnedConfig:
    """A learned-matcher configuration pointing RAFT at the local checkpoint ``path``, CPU device, no cache."""
    return LearnedConfig(raft_weights=path, device="cpu", **extra)


def shifted_pair(height: int, width: int, shift: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Smoothed random texture and the same texture seen ``shift`` px to the left (disparity = shift)."""
    from scipy import ndimage

    rng = np.random.default_rng(seed)
    texture = ndimage.gaussian_filter(rng.random((height, width + shift)), 1.0)
    texture = (texture - texture.min()) / np.ptp(texture)
    left = texture[:, :width].astype(np.float32)
    right = texture[:, shift : shift + width].astype(np.float32)  # right(x - shift) = left(x)
    return left, right


def motorcycle(scale: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """scikit-image's Middlebury motorcycle pair, grey, resized by ``scale``, with GT disparity (NaN unknown)."""
    import cv2
    from skimage import data

    left, right, gt = data.stereo_motorcycle()  # type: ignore[no-untyped-call]
    h, w = round(gt.shape[0] * scale), round(gt.shape[1] * scale)
    grey = [
        cv2.resize(cv2.cvtColor(im, cv2.COLOR_RGB2GRAY), (w, h), interpolation=cv2.INTER_AREA).astype(np.float32) / 255
        for im in (left, right)
    ]
    # Nearest-neighbour keeps GT values (no blending across depth edges); disparities scale with width.
    gt_small = cv2.resize(gt, (w, h), interpolation=cv2.INTER_NEAREST) * np.float32(w / gt.shape[1])
    return grey[0], grey[1], np.where(np.isfinite(gt_small), gt_small, np.nan).astype(np.float32)
