"""Running a matcher the way the benchmarks compare them, and the study's job as our options.

Owns :func:`match` (the study's matchers with its fixed range, or ours with the calibrated
one; a learned matcher that cannot run here says why), :func:`study_options` and
:func:`parse_methods`.
"""

from __future__ import annotations

import time

import numpy as np

from benchmarks.common.study import DEPTH_RANGE, STUDY_STEREO
from services.worker.pipeline.params import DEFAULT_PARAMS
from shared.errors import ExtrasMissingError, MissingWeightsError
from shared.schemas import Calibration, CompletionMethod, JobOptions, OutputFormat, PrintMode, StereoMethod

__all__ = ["learned_status", "match", "parse_methods", "study_options"]


def learned_status(method: StereoMethod) -> str | None:
    """Why a learned matcher cannot run here (``"not configured"`` …), or None when it can."""
    from shared.config import get_settings

    if method in (StereoMethod.raft, StereoMethod.raft_realtime) and not get_settings().raft_weights:
        return "not configured (MARSPRINT_RAFT_WEIGHTS unset)"
    return None


def match(
    left: np.ndarray, right: np.ndarray, method: StereoMethod, calib: Calibration | None, *, study_range: bool
) -> tuple[np.ndarray | None, float, str | None]:
    """Run one matcher the way the benchmark compares them.

    Parameters
    ----------
    left, right : (H, W) float32
        Grey pair in [0, 1].
    method : StereoMethod
    calib : Calibration or None
        Calibration of the pair (bounds the search with the depth range, as ``run.reconstruct``).
    study_range : bool
        Give the study's matchers its fixed 96 disparities (its way), ignoring ``calib``.

    Returns
    -------
    disparity : (H, W) float32 or None
        NaN invalid; None when the method cannot run here.
    seconds : float
    status : str or None
        Why it did not run (weights not configured, extras missing), else None.
    """
    from services.worker.pipeline.stereo import compute_disparity
    from services.worker.prepare import learned_config
    from shared.config import get_settings

    reason = learned_status(method)
    if reason:
        return None, 0.0, reason
    params = DEFAULT_PARAMS.stereo
    start = time.perf_counter()
    try:
        if study_range and method in STUDY_STEREO:
            disp = compute_disparity(left, right, method, params)
        else:
            disp = compute_disparity(
                left, right, method, params, calib=calib, depth_range_m=DEPTH_RANGE,
                learned=learned_config(get_settings(), method), learned_params=DEFAULT_PARAMS.learned,
            )  # fmt: skip
    except (MissingWeightsError, ExtrasMissingError) as exc:
        return None, 0.0, f"{exc.code}: {exc.detail}"
    return disp, time.perf_counter() - start, None


def study_options(completion: CompletionMethod = CompletionMethod.poisson) -> JobOptions:
    """The study's job as our pipeline's options: SGBM-WLS, ``completion``, voxel print at 220, OBJ."""
    return JobOptions(
        stereo=StereoMethod.sgbm_wls,
        completion=completion,
        print_mode=PrintMode.voxel,
        voxel_resolution=DEFAULT_PARAMS.printing.voxel_resolution,
        formats=[OutputFormat.obj],
    )


def parse_methods(text: str) -> list[StereoMethod]:
    """Parse a comma-separated list of stereo method names."""
    return [StereoMethod(m.strip()) for m in text.split(",") if m.strip()]
