from __future__ import annotations

import numpy as np
import pytest

from services.worker.pipeline.learned.psmnet.infer import infer_disparity, load_psmnet, search_depth
from services.worker.pipeline.learned.weights import ModelCache
from services.worker.pipeline.params import LearnedParams
from services.worker.prepare import learned_config
from services.worker.weights import psmnet_weights_path
from shared.config import get_settings
from shared.errors import MissingWeightsError
from shared.schemas import StereoMethod
from tests.pipeline.learned.helpers import motorcycle


def _weights_or_skip() -> None:
    try:
        psmnet_weights_path(get_settings().weights_dir)
    except MissingWeightsError as exc:
        pytest.skip(f"PSMNet KITTI weights absent (scripts/setup_extras.sh extracts them): {exc.detail}")


def test_search_depth_is_trained_depth_or_deeper() -> None:
    params = LearnedParams()
    assert search_depth(None, params) == 192
    assert search_depth(50, params) == 192
    assert search_depth(200.5, params) == 208


def test_real_checkpoint_loads_strict() -> None:
    _weights_or_skip()
    models = ModelCache()
    model = load_psmnet(psmnet_weights_path(get_settings().weights_dir), "cpu", models)  # load_strict inside
    assert model is load_psmnet(psmnet_weights_path(get_settings().weights_dir), "cpu", models)  # loaded once per cache


def test_feature_motorcycle_sensible_disparity() -> None:
    _weights_or_skip()
    left, right, gt = motorcycle(0.35)
    run = infer_disparity(left, right, config=learned_config(get_settings(), StereoMethod.psmnet))
    disp, info = run.disparity, run.info
    assert disp.shape == left.shape and disp.dtype == np.float32
    known = np.isfinite(gt)
    assert np.isfinite(disp[known]).mean() > 0.95
    err = np.abs(disp - gt)[known & np.isfinite(disp)]
    # Measured: MAE 1.35 px, Bad-4 0.073, r 0.90 at this size; a zero-disparity guess has MAE 12 px.
    assert err.mean() < 3.0
    assert np.mean(err > 4) < 0.2
    assert np.corrcoef(disp[known & np.isfinite(disp)], gt[known & np.isfinite(disp)])[0, 1] > 0.8
    assert info["method"] == "psmnet" and info["max_disparity"] == 192 and info["bands"] == 1
