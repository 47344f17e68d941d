"""Learned stereo matchers: RAFT-Stereo (user checkpoints), PSMNet and MC-CNN (registry weights).

The stereo stage dispatches ``raft``, ``raft-realtime``, ``psmnet`` and ``mccnn`` to
:func:`infer_learned` with a :class:`LearnedConfig` (local weights files, device, network cache)
built by the worker layer; the result carries the disparity and what the run did (device,
iterations, seconds) for the report.  Torch, the networks and their weights load on first use,
so importing this package stays light.
"""

from __future__ import annotations

import numpy as np

from services.worker.pipeline.learned.runtime import LearnedConfig, LearnedRun
from services.worker.pipeline.params import DEFAULT_PARAMS, LearnedParams
from shared.errors import InputError
from shared.schemas import StereoMethod

__all__ = ["LEARNED_METHODS", "LearnedConfig", "LearnedRun", "infer_learned"]

#: The stereo methods this package serves.
LEARNED_METHODS = frozenset({StereoMethod.raft, StereoMethod.raft_realtime, StereoMethod.psmnet, StereoMethod.mccnn})


def infer_learned(
    left: np.ndarray,
    right: np.ndarray,
    method: StereoMethod,
    config: LearnedConfig,
    *,
    max_disparity: int | None = None,
    iters: int | None = None,
    params: LearnedParams = DEFAULT_PARAMS.learned,
) -> LearnedRun:
    """Left-view disparity of a rectified grey pair with a learned matcher.

    Parameters
    ----------
    left, right : (H, W) float32
        Rectified grey images, levels in [0, 1].
    method : StereoMethod
        ``raft`` (Middlebury-family checkpoint), ``raft-realtime``, ``psmnet`` or ``mccnn``.
    config : LearnedConfig
        Weights files, device and network cache.
    max_disparity : int, optional
        Largest plausible disparity, px: the search range of ``mccnn`` and ``psmnet`` (beyond
        their defaults), and an upper validity bound for all.
    iters : int, optional
        RAFT-Stereo GRU iterations (the job's ``raft_iters``; default the checkpoint's 32 / realtime 7).
    params : LearnedParams
        Tiling, search and post-processing knobs.

    Returns
    -------
    LearnedRun
        ``disparity`` (H, W) float32 in pixels, NaN invalid, and the run's ``info``.

    Raises
    ------
    MissingWeightsError
        ``raft*`` without a checkpoint file (code ``raft_weights_missing``), or
        ``psmnet``/``mccnn`` before ``scripts/setup_extras.sh`` (code ``extras_missing``).
    """
    if method in (StereoMethod.raft, StereoMethod.raft_realtime):
        from services.worker.pipeline.learned.raft.config import MIDDLEBURY, REALTIME
        from services.worker.pipeline.learned.raft.infer import infer_disparity as raft

        cfg = MIDDLEBURY if method is StereoMethod.raft else REALTIME
        return raft(left, right, cfg, config=config, iters=iters, max_disparity=max_disparity, params=params)
    if method is StereoMethod.psmnet:
        from services.worker.pipeline.learned.psmnet.infer import infer_disparity as psmnet

        return psmnet(left, right, config=config, max_disparity=max_disparity, params=params)
    if method is StereoMethod.mccnn:
        from services.worker.pipeline.learned.mccnn import infer_disparity as mccnn

        return mccnn(left, right, config=config, max_disparity=max_disparity, params=params)
    raise InputError(f"{method} is not a learned stereo method", method=str(method))
