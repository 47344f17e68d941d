import numpy as np
import pytest

from services.worker.pipeline.completion.cloud import (
    backproject,
    clean_cloud,
    depth_from_disparity,
    visible_cloud,
    voxel_downsample,
)
from services.worker.pipeline.params import CloudParams
from shared.errors import DegenerateGeometryError, InputShapeError, NoValidDepthError
from shared.schemas import STUDY_CALIBRATION

CALIB = STUDY_CALIBRATION.rescaled(160, 120)


def plane_depth(normal, offset, calib=CALIB):
    """Depth of the plane n·X = offset seen through every pixel."""
    vv, uu = np.mgrid[0 : calib.height, 0 : calib.width].astype(np.float64)
    rays = np.stack([(uu - calib.cx) / calib.fx, -(vv - calib.cy) / calib.fy, np.ones_like(uu)], axis=-1)
    return (offset / (rays @ np.asarray(normal, dtype=np.float64))).astype(np.float32)


def test_depth_from_disparity_formula_and_invalid():
    disparity = np.array([[10.0, 0.0, -2.0, np.nan]], dtype=np.float32)
    depth = depth_from_disparity(disparity, CALIB)
    assert depth.dtype == np.float32
    assert depth[0, 0] == pytest.approx(CALIB.fx * CALIB.baseline_m / 10.0, rel=1e-6)
    assert np.isnan(depth[0, 1:]).all()


def test_depth_from_disparity_adds_doffs():
    calib = CALIB.model_copy(update={"doffs": 5.0})
    depth = depth_from_disparity(np.array([[5.0, -5.0]], dtype=np.float32), calib)
    assert depth[0, 0] == pytest.approx(calib.fx * calib.baseline_m / 10.0, rel=1e-6)
    assert np.isnan(depth[0, 1])


def test_depth_from_disparity_rejects_bad_shape():
    with pytest.raises(InputShapeError):
        depth_from_disparity(np.zeros((2, 3, 1), dtype=np.float32), CALIB)


def test_backproject_round_trip_on_tilted_plane():
    normal = np.array([0.2, 0.6, -0.77])
    normal /= np.linalg.norm(normal)
    offset = -2.0
    depth = plane_depth(normal, offset)
    points, pixels = backproject(depth, CALIB, stride=1, depth_range_m=(0.05, 100.0))
    assert points.shape == (CALIB.width * CALIB.height, 3)
    np.testing.assert_allclose(points @ normal, offset, atol=1e-5)
    # The study's conventions: x grows with u, y shrinks with v, z is the depth.
    u, v = pixels[:, 0], pixels[:, 1]
    np.testing.assert_allclose(points[:, 2], depth[v, u], rtol=1e-6)
    np.testing.assert_allclose(points[:, 0], (u - CALIB.cx) * points[:, 2] / CALIB.fx, rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(points[:, 1], -(v - CALIB.cy) * points[:, 2] / CALIB.fy, rtol=1e-6, atol=1e-9)


def test_backproject_stride_and_range():
    depth = np.full((10, 12), 2.0, dtype=np.float32)
    depth[0, 0] = np.nan
    depth[0, 2] = 20.0  # beyond the range
    depth[2, 0] = 0.01  # nearer than the range
    points, pixels = backproject(depth, CALIB, stride=2, depth_range_m=(0.05, 10.0))
    assert points.shape[0] == 5 * 6 - 3
    assert (pixels % 2 == 0).all()
    assert ((points[:, 2] > 0.05) & (points[:, 2] < 10.0)).all()


def test_voxel_downsample_averages_each_voxel():
    pts = np.array([[0.0, 0, 0], [0.1, 0, 0], [1.05, 0, 0], [1.15, 0, 0]])
    out = voxel_downsample(pts, 0.5)
    np.testing.assert_allclose(out, [[0.05, 0, 0], [1.1, 0, 0]])


def test_clean_cloud_deterministic_caps_and_drops_outliers():
    rng = np.random.default_rng(3)
    pts = np.c_[rng.uniform(0, 1, (20000, 2)), rng.normal(0, 1e-3, 20000)]
    pts = np.r_[pts, [[0.5, 0.5, 0.4]]]  # one far outlier above the sheet
    params = CloudParams(max_points=2000)
    a, b = clean_cloud(pts, params), clean_cloud(pts, params)
    np.testing.assert_array_equal(a, b)
    assert a.shape == (2000, 3)
    assert np.abs(a[:, 2]).max() < 0.01
    uncapped = clean_cloud(pts, CloudParams())
    assert np.abs(uncapped[:, 2]).max() < 0.01
    # Voxel 0.006 × diag on a unit square leaves roughly (1 / 0.0085)² cells.
    assert 8000 < uncapped.shape[0] < 20000


def test_clean_cloud_too_few_points():
    with pytest.raises(DegenerateGeometryError):
        clean_cloud(np.random.default_rng(0).random((5, 3)), CloudParams())
    with pytest.raises(DegenerateGeometryError, match="zero extent"):
        clean_cloud(np.ones((100, 3)), CloudParams())


def test_visible_cloud_all_nan():
    with pytest.raises(NoValidDepthError, match="no valid pixels"):
        visible_cloud(np.full((20, 30), np.nan, dtype=np.float32), CALIB, CloudParams())


def test_visible_cloud_out_of_range():
    with pytest.raises(NoValidDepthError, match="range"):
        visible_cloud(np.full((20, 30), 50.0, dtype=np.float32), CALIB, CloudParams())


def test_visible_cloud_on_plane():
    normal = np.array([0.0, 0.5, -0.87])
    normal /= np.linalg.norm(normal)
    depth = plane_depth(normal, -2.0)
    cloud = visible_cloud(depth, CALIB, CloudParams())
    assert cloud.shape[0] > 500
    np.testing.assert_allclose(cloud @ normal, -2.0, atol=1e-6)
