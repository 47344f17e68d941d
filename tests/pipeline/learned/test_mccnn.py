from __future__ import annotations

import numpy as np
import pytest

from services.worker.pipeline.learned import mccnn
from services.worker.pipeline.learned.runtime import LearnedConfig
from services.worker.pipeline.params import LearnedParams
from shared.errors import InputError
from tests.pipeline.learned.helpers import motorcycle, shifted_pair

pytest.importorskip("mc_cnn", reason="mccnn package absent: run scripts/setup_extras.sh")
pytest.importorskip("c_libsgm", reason="libsgm package absent: run scripts/setup_extras.sh")

CPU = LearnedConfig(device="cpu")


def test_feature_constant_shift_recovered() -> None:
    left, right = shifted_pair(60, 120, 7)
    disp = mccnn.infer_disparity(left, right, config=CPU, max_disparity=20).disparity
    inner = disp[8:-8, 30:-8]
    assert np.isfinite(inner).mean() > 0.95
    assert np.nanmax(np.abs(inner - 7)) < 0.5


def test_feature_motorcycle_sensible_disparity() -> None:
    left, right, gt = motorcycle(0.35)
    run = mccnn.infer_disparity(left, right, config=CPU, max_disparity=25)
    disp, info = run.disparity, run.info
    assert disp.shape == left.shape and disp.dtype == np.float32
    known = np.isfinite(gt)
    valid = known & np.isfinite(disp)
    # Measured: valid 0.91, MAE 0.63 px, Bad-4 0.042 at this size.
    assert valid.sum() / known.sum() > 0.8
    err = np.abs(disp - gt)[valid]
    assert err.mean() < 2.0 and np.mean(err > 4) < 0.15
    assert info["method"] == "mccnn" and info["max_disparity"] == 25


def test_right_view_cost_is_the_left_one_reindexed() -> None:
    _, kernel, _ = mccnn._extras()
    rng = np.random.default_rng(0)
    fl = rng.standard_normal((5, 30, 8)).astype(np.float32)
    fr = rng.standard_normal((5, 30, 8)).astype(np.float32)
    left = mccnn.cost_volume(fl, fr, 6, kernel)
    assert left.shape == (5, 30, 6)
    assert np.isclose(left[2, 10, 3], -np.dot(fl[2, 10], fr[2, 7]))
    assert np.isnan(left[2, 2, 3])
    direct = kernel.cv_pixelmajor(fr, fl, 0, 5)  # right view: right(x) against left(x + d)
    assert np.allclose(mccnn.right_view_cost(left), direct, equal_nan=True)


def test_winner_subpixel_finds_parabola_vertex() -> None:
    d = np.arange(10, dtype=np.float32)
    cost = ((d - 4.3) ** 2)[None, None, :]
    assert np.isclose(mccnn.winner_subpixel(cost)[0, 0], 4.3, atol=1e-4)


def test_left_right_check_rejects_inconsistent_pixels() -> None:
    dl = np.full((3, 10), 2.0, np.float32)
    dr = np.full((3, 10), 2.0, np.float32)
    dr[1, 3] = 6.0  # left pixel (1, 5) maps to right column 3
    ok = mccnn.left_right_check(dl, dr, 1.0)
    assert not ok[1, 5] and ok[0, 5]
    assert not ok[:, :2].any()  # matches off the right image's left edge


def test_penalties_drop_at_edges_and_on_vertical_paths() -> None:
    params = LearnedParams()
    img = np.zeros((6, 6), np.float32)
    img[:, 3:] = 1.0  # a vertical edge between columns 2 and 3
    p1, p2 = mccnn.penalties(img, img, params)
    assert p1.shape == p2.shape == (6, 6, 8)
    assert np.isclose(p1[2, 1, 0], params.mccnn_p1)  # flat: full penalty along the row
    assert np.isclose(p1[2, 3, 0], params.mccnn_p1 / (params.mccnn_q1 * params.mccnn_q2))  # both images edge
    assert np.isclose(p1[2, 1, 1], params.mccnn_p1 / params.mccnn_vertical)


def test_exception_too_narrow_range() -> None:
    left, right = shifted_pair(20, 30, 1)
    with pytest.raises(InputError, match="disparity candidates"):
        mccnn.infer_disparity(left, right, config=CPU, max_disparity=1)
