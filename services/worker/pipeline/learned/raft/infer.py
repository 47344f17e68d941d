"""Run RAFT-Stereo on a grey pair: the one entry point the stereo stage uses for ``raft*``."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from services.worker.pipeline.learned.common import (
    check_pair,
    finalize_disparity,
    run_network_on_pair,
)
from services.worker.pipeline.learned.device import select_device
from services.worker.pipeline.learned.raft.config import RaftStereoConfig
from services.worker.pipeline.learned.runtime import LearnedConfig, LearnedRun
from services.worker.pipeline.learned.weights import (
    ModelCache,
    cached_model,
    load_strict,
    raft_weights_file,
    read_state_dict,
)
from services.worker.pipeline.params import DEFAULT_PARAMS, LearnedParams
from shared.errors import InputError

if TYPE_CHECKING:
    from services.worker.pipeline.learned.raft.model import RAFTStereo

#: Inputs are padded to this multiple: the 1/32 GRU level of the accurate model needs it.
PAD_MULTIPLE = 32


def load_raft(cfg: RaftStereoConfig, path: Path, device_name: str, models: ModelCache | None = None) -> RAFTStereo:
    """Return the RAFT-Stereo network for ``cfg`` with the checkpoint at ``path`` on ``device_name``.

    Built and loaded (``strict=True``, ``module.`` stripped) once per ``models`` cache and
    device (every call when None).
    """

    def build() -> RAFTStereo:
        from services.worker.pipeline.learned.raft.model import RAFTStereo

        model = RAFTStereo(cfg)
        load_strict(model, read_state_dict(path), path)
        return model.eval().to(device_name)

    model: RAFTStereo = cached_model(models, ("raft", cfg, str(path.resolve()), device_name), build)
    return model


def infer_disparity(
    left: np.ndarray,
    right: np.ndarray,
    cfg: RaftStereoConfig,
    *,
    config: LearnedConfig,
    iters: int | None = None,
    max_disparity: float | None = None,
    params: LearnedParams = DEFAULT_PARAMS.learned,
) -> LearnedRun:
    """Left-view disparity of a rectified grey pair with RAFT-Stereo.

    Grey levels are stacked to RGB and scaled to [-1, 1]; each frame (or row band of a large
    frame, see ``params.raft_tile_max_pixels``) is replicate-padded to a multiple of 32, run
    without gradients on CUDA when present (float16 autocast when ``cfg.mixed_precision``)
    or on CPU, and unpadded.  Disparity is −(horizontal flow).

    Parameters
    ----------
    left, right : (H, W) float32
        Rectified grey images, levels in [0, 1].
    cfg : RaftStereoConfig
        Architecture of the configured checkpoint (``MIDDLEBURY`` or ``REALTIME``).
    config : LearnedConfig
        Checkpoint file, device and network cache.
    iters : int, optional
        GRU iterations (the job's ``raft_iters``); default ``cfg.valid_iters``.
    max_disparity : float, optional
        Disparities above it (px) are set invalid: nearer than the job's depth range allows.
    params : LearnedParams
        Tiling knobs.

    Returns
    -------
    LearnedRun
        ``disparity`` (H, W) float32 in pixels, NaN where ≤ 0 (no depth) or above
        ``max_disparity``; ``info``: method, device, iterations, seconds, bands, weights.

    Raises
    ------
    MissingWeightsError
        No checkpoint given, or its file is absent.
    InvalidWeightsError
        Unreadable file or layout mismatch.
    """
    import torch

    left32, right32 = check_pair(left, right)
    n_iters = iters or cfg.valid_iters
    if n_iters < 1:
        raise InputError(f"RAFT-Stereo needs at least one iteration, got {n_iters}", iters=n_iters)
    path = raft_weights_file(config.raft_weights)
    device = select_device(config.device)
    model = load_raft(cfg, path, str(device), config.models)
    autocast = device.type == "cuda" and cfg.mixed_precision

    def network(image1: torch.Tensor, image2: torch.Tensor) -> torch.Tensor:
        flow: torch.Tensor = model(image1, image2, iters=n_iters, autocast=autocast)
        return -flow[:, 0]  # disparity = −(horizontal flow)

    disparity, bands, seconds = run_network_on_pair(
        network,
        left32,
        right32,
        device=device,
        normalise=lambda pair: pair * 2.0 - 1.0,  # upstream's 2·(I/255) − 1
        multiple=PAD_MULTIPLE,
        max_pixels=params.raft_tile_max_pixels,
        overlap=params.tile_overlap_rows,
    )
    info = {
        "method": cfg.name,
        "device": str(device),
        "iterations": int(n_iters),
        "seconds": round(seconds, 3),
        "bands": bands,
        "mixed_precision": autocast,
        "weights": path.name,
    }
    return LearnedRun(finalize_disparity(disparity, max_disparity), info)
