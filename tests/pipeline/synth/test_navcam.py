"""Synthetic Navcam panoramas: frames look where their CAHVORE models say, pairs overlap, the DEM is the mesh."""

from __future__ import annotations

import numpy as np
import pytest

from services.worker.pipeline.synth.navcam import (
    MAST_AXIS_XY,
    NAVCAM_SIZE,
    NavcamPanorama,
    make_panorama,
    navcam_models,
)
from services.worker.pipeline.synth.panorama import (
    Disc,
    FrameRays,
    _Tracer,
    render_view,
    sector_grid,
    view_sector,
)
from shared.errors import InputError

BINNING = 4  # 322 × 242 frames: the geometry is the same, the tests are quick


@pytest.fixture(scope="module")
def panorama() -> NavcamPanorama:
    return make_panorama(3, 2, binning=BINNING, dem_cell_m=0.05)


def enu_to_jpl(points: np.ndarray) -> np.ndarray:
    return np.column_stack([points[:, 1], points[:, 0], -points[:, 2]])


def dem_height_at(pano: NavcamPanorama, e: np.ndarray, n: np.ndarray) -> np.ndarray:
    """Bilinear height of the true DEM at (e, n)."""
    dem = pano.dem
    fj, fi = (e - dem.origin[0]) / dem.cell_m, (n - dem.origin[1]) / dem.cell_m
    j, i = np.floor(fj).astype(int), np.floor(fi).astype(int)
    tj, ti = fj - j, fi - i
    h = dem.height
    return (
        h[i, j] * (1 - tj) * (1 - ti)
        + h[i, j + 1] * tj * (1 - ti)
        + h[i + 1, j] * (1 - tj) * ti
        + h[i + 1, j + 1] * tj * ti
    )


def test_models_are_the_sol395_navcam_and_pan_about_the_mast() -> None:
    left, right = navcam_models(0.0)
    assert (left.width, left.height) == NAVCAM_SIZE
    assert left.kind == "CAHVORE" and left.mtype == 2
    assert np.linalg.norm(left.c - right.c) == pytest.approx(0.424, abs=0.002)
    assert -left.c[2] == pytest.approx(1.9, abs=0.02)  # rover z is down
    assert np.mean(left.focal_length_px) == pytest.approx(1479, abs=2)
    assert left.pointing_az_el()[1] == pytest.approx(-33.0, abs=0.5)
    turned, _ = navcam_models(74.74)
    # Panning keeps the height and the distance to the mast axis, and turns the pointing by the pan.
    axis = np.array(MAST_AXIS_XY)
    assert np.linalg.norm(turned.c[:2] - axis) == pytest.approx(np.linalg.norm(left.c[:2] - axis), abs=1e-9)
    assert turned.c[2] == pytest.approx(left.c[2])
    d_az = (turned.pointing_az_el()[0] - left.pointing_az_el()[0]) % 360
    assert d_az == pytest.approx(74.74, abs=1e-6)
    # ... which is where sol 395's second pair (sclk 702014384) had its left camera.
    assert turned.c == pytest.approx([1.0504, 0.630833, -1.89606], abs=2e-3)


def test_a_rendered_frame_looks_where_its_camera_model_says() -> None:
    """Flat ground whose radiance is its east coordinate: the image at project(p) reads p's east."""
    left, _ = navcam_models(0.0, BINNING)
    disc = Disc(np.array([MAST_AXIS_XY[1], MAST_AXIS_XY[0]]), 1.5, 30.0, 2.5 * BINNING / 1479.0)
    az0, az1, r_near = view_sector((left,), disc)
    e, n, faces, _ = sector_grid(disc, az0, az1, r_near)
    vertices = np.column_stack([e, n, np.zeros_like(e)])
    table = np.column_stack([vertices, np.tile([0.0, 0.0, 1.0], (e.size, 1)), np.ones(e.size)]).astype(np.float32)

    def radiance(points: np.ndarray, attrs: np.ndarray, footprint: np.ndarray) -> np.ndarray:
        return points[:, 0] + 50.0

    rays = FrameRays.of(left, 2)
    view = render_view(_Tracer(vertices, faces), table, faces, rays, np.array([0.5, 0.9, 1.9]), radiance)
    rng = np.random.default_rng(0)
    ground = np.column_stack([rng.uniform(-12, 0, 4000), rng.uniform(3, 12, 4000), np.zeros(4000)])
    px = left.project(enu_to_jpl(ground))
    w, h = left.width, left.height
    assert w is not None and h is not None
    inside = np.all(np.isfinite(px), axis=1) & (px[:, 0] > 1) & (px[:, 0] < w - 2) & (px[:, 1] > 1) & (px[:, 1] < h - 2)
    assert inside.sum() > 500
    u, v = px[inside, 0], px[inside, 1]
    j, i = np.floor(u).astype(int), np.floor(v).astype(int)
    tu, tv = u - j, v - i
    img = view.radiance
    read = img[i, j] * (1 - tu) * (1 - tv) + img[i, j + 1] * tu * (1 - tv) + img[i + 1, j] * (1 - tu) * tv
    read += img[i + 1, j + 1] * tu * tv
    # One pixel spans range/f metres of ground (≈ 3 cm at 10 m here); the image is read within a third of it.
    rng_m = np.linalg.norm(ground[inside] - np.array([0.34, 0.94, 1.9]), axis=1)
    err = np.abs(read - (ground[inside, 0] + 50.0)) / (rng_m / np.mean(left.focal_length_px))
    assert np.median(err) < 0.35
    assert np.percentile(err, 95) < 1.0
    # The rays that miss the mesh (above the horizon) are sky; none below the horizon are.
    assert view.sky[0].mean() > 0.9 and view.sky[-1].max() == 0.0


def test_pixel_rays_meet_the_terrain_where_the_model_projects_them(panorama: NavcamPanorama) -> None:
    pair = panorama.pairs[0]
    pts = pair.left_points.reshape(-1, 3)
    hit = np.isfinite(pts[:, 0])
    assert 0.5 < hit.mean() < 0.95  # ground below, sky above the horizon
    vv, uu = np.mgrid[0 : pair.left.shape[0], 0 : pair.left.shape[1]]
    px = pair.models[0].project(enu_to_jpl(pts[hit].astype(np.float64)))
    err = np.hypot(px[:, 0] - uu.ravel()[hit], px[:, 1] - vv.ravel()[hit])
    assert np.percentile(err, 99) < 0.05
    # The right eye sees the same points 42 cm to the side: positive disparity, shrinking with range.
    right_px = pair.models[1].project(enu_to_jpl(pts[hit].astype(np.float64)))
    near = np.linalg.norm(pts[hit, :2], axis=1) < 6.0
    assert np.median(px[near, 0] - right_px[near, 0]) > np.median(px[~near, 0] - right_px[~near, 0]) > 0


def test_the_true_dem_is_the_rendered_surface(panorama: NavcamPanorama) -> None:
    pts = np.concatenate([p.left_points.reshape(-1, 3) for p in panorama.pairs])
    pts = pts[np.isfinite(pts[:, 0])].astype(np.float64)
    pts = pts[np.hypot(pts[:, 0], pts[:, 1]) < 11.0]
    dz = pts[:, 2] - dem_height_at(panorama, pts[:, 0], pts[:, 1])
    assert np.median(np.abs(dz)) < 0.003
    # Rock flanks seen side-on differ by up to a cell's slope; the bulk is within a centimetre.
    assert np.percentile(np.abs(dz), 90) < 0.01
    assert panorama.dem.frame == "rover(site=1,drive=0)"
    assert np.nanmax(np.abs(panorama.dem.height)) < 1.5 and np.all(
        panorama.dem.measured == np.isfinite(panorama.dem.height)
    )


def test_neighbouring_pairs_overlap_by_a_few_degrees(panorama: NavcamPanorama) -> None:
    dem = panorama.dem
    seen = []
    for pair in panorama.pairs:
        pts = pair.left_points.reshape(-1, 3)
        pts = pts[np.isfinite(pts[:, 0]) & (np.hypot(pts[:, 0], pts[:, 1]) < 10.0)]
        cells = set(
            zip(
                ((pts[:, 0] - dem.origin[0]) / 0.5).astype(int),
                ((pts[:, 1] - dem.origin[1]) / 0.5).astype(int),
                strict=True,
            )
        )
        seen.append(cells)
    shared = len(seen[0] & seen[1])
    assert 0.05 * len(seen[0]) < shared < 0.6 * len(seen[0])


def test_frames_are_textured_and_carry_record_like_sources(panorama: NavcamPanorama) -> None:
    for k, pair in enumerate(panorama.pairs):
        ground = pair.left[np.isfinite(pair.left_points[..., 0])]
        assert ground.std() > 8.0 and 60 < np.median(ground) < 160
        src = pair.source
        assert {"site", "drive", "rover_xyz", "rover_attitude", "sclk", "sol"} <= set(src)
        assert src["mast_azimuth_deg"] == pytest.approx((357.819 + 30.0 * k) % 360)
    a, b = panorama.pairs
    assert a.source["sclk"] != b.source["sclk"] and a.source["site"] == b.source["site"]


def test_same_seed_same_first_pairs() -> None:
    one = make_panorama(5, 1, binning=8, dem_radius_m=3.0, dem_cell_m=0.1)
    two = make_panorama(5, 2, binning=8, dem_radius_m=3.0, dem_cell_m=0.1)
    assert np.array_equal(one.pairs[0].left, two.pairs[0].left)
    assert np.array_equal(one.dem.height, two.dem.height, equal_nan=True)


@pytest.mark.parametrize("kwargs", [{"n_pairs": 0}, {"n_pairs": 9}, {"seed": -1}, {"binning": 5}])
def test_bad_arguments_are_refused(kwargs: dict) -> None:
    with pytest.raises(InputError):
        make_panorama(**{"seed": 0, "n_pairs": 1, **kwargs})
