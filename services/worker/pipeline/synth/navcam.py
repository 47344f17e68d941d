"""Synthetic Perseverance Navcam panoramas: raw stereo frames at N mast azimuths, with the true DEM.

The geometry is the real camera's.  The two CAHVORE models below are those of the Mars 2020
Navcam pair of sol 395, spacecraft clock 702014201 (image ids ``NLF_/NRF_0395_0702014201_
058ECM_N0171064NCAM03395_01_195J``; the raw-image API's ``camera_model_component_list``, in
the rover navigation frame): tile 1 of a 2 × 2-binned frame, 1288 × 968 pixels, the optical
centre at the tile's lower-right corner, focal length ≈ 1479 px, a fish-eye CAHVORE lens
(model type 2) with radial terms ρ1 ≈ 0.050, ρ2 ≈ −0.017, the eyes 42.4 cm apart and
1.90 m above the rover-frame origin, the mast pitched 32.5° down.  Panning the mast turns both
models about its azimuth axis, which sits at rover (x, y) = (0.805, 0.559) m: the one vertical
axis that carries sol 395's first pair onto its second (sclk 702014384, 74.74° further round),
solved from the two pairs' camera centres (both eyes agree within 0.4 mm).

A panorama of N pairs pans by ``step_deg`` (default 30°: a tile spans ≈ 45–53° of azimuth, but a
matcher loses the left image's first max-disparity columns, ≈ 15°, so what is measured spans
≈ 35° and neighbours overlap by a few degrees, like a rover's tightly spaced mosaic) over a
procedural terrain of rocks, craters and ripples
(:mod:`.panorama`), each frame ray-cast through its own model (distortion included), shaded
and digitised like the single-view scenes.  Each pair carries its models and a ``source`` like
a real record's (site, drive, rover position and attitude), so the pipeline rectifies and
places it exactly as it would a downloaded pair; the panorama carries the terrain's true DEM.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
import numpy.typing as npt

from services.worker.pipeline.camera import CameraModel
from services.worker.pipeline.geometry.dem import JPL_TO_ENU, Dem
from services.worker.pipeline.params import SynthParams
from services.worker.pipeline.synth import radiance_fn, surface_mesh
from services.worker.pipeline.synth.panorama import (
    Disc,
    FrameRays,
    make_disc,
    render_view,
    sample_disc_terrain,
    sector_grid,
    view_sector,
)
from services.worker.pipeline.synth.render import RadianceFn, StereoRender, _Tracer, _vertex_shadows, to_sensor
from services.worker.pipeline.synth.terrain import FEATURES, N_TILES, TILE_SIZE, Terrain, ground_height, surface_height
from services.worker.pipeline.synth.texture import Texture, sample_texture
from shared.errors import InputError

FloatArray = npt.NDArray[np.float64]

__all__ = [
    "MAST_AXIS_XY",
    "NAVCAM_LEFT_CAHVORE",
    "NAVCAM_RIGHT_CAHVORE",
    "NavcamPair",
    "NavcamPanorama",
    "make_panorama",
    "navcam_models",
    "true_dem",
]

#: Left Navcam, sol 395 sclk 702014201, tile 1 at 2 × 2 binning (raw-image API record).
NAVCAM_LEFT_CAHVORE: dict[str, Any] = {
    "C": (0.938897, 0.34155, -1.89784),
    "A": (0.838505, -0.0197104, 0.544552),
    "H": (1125.57, 1453.18, 701.64),
    "V": (9.27146, 5.19882, 1769.2),
    "O": (0.838484, -0.0182928, 0.544633),
    "R": (1.736e-06, 0.0501396, -0.0171254),
    "E": (-8e-09, 1e-08, -2.9e-08),
    "mtype": 2,
    "mparm": 0.0,
}
#: Right Navcam of the same pair.
NAVCAM_RIGHT_CAHVORE: dict[str, Any] = {
    "C": (0.949336, 0.765784, -1.89849),
    "A": (0.839359, -0.0199901, 0.543224),
    "H": (1118.85, 1449.33, 697.493),
    "V": (16.4756, 2.71858, 1767.68),
    "O": (0.839765, -0.0203769, 0.542582),
    "R": (4.24e-07, 0.0517186, -0.0187155),
    "E": (1.2e-08, 3e-08, -3e-09),
    "mtype": 2,
    "mparm": 0.0,
}
#: Image size of those models, pixels.
NAVCAM_SIZE = (1288, 968)
#: The mast's azimuth axis in the rover frame (x forward, y right), metres (see the module text).
MAST_AXIS_XY = (0.805, 0.559)
#: Mast azimuth of the models above, degrees clockwise from the rover's forward axis.
BASE_MAST_AZIMUTH_DEG = 357.819
#: The synthetic rover's site, drive, position in the site frame and attitude (w, x, y, z): level,
#: facing north at the site origin, so its rover frame and site frame share their axes.
SYNTHETIC_SITE, SYNTHETIC_DRIVE = 1, 0
#: Focal length of those models, pixels (|A × H| ≈ |A × V| ≈ 1479): sets the terrain mesh's cells.
NAVCAM_FOCAL_PX = 1479.0


@dataclass(frozen=True)
class NavcamPair:
    """One raw stereo pair of a panorama.

    Attributes
    ----------
    left, right : (H, W) uint8
        Raw (distorted, unrectified) grey frames.
    models : (CameraModel, CameraModel)
        Their CAHVORE models in the rover frame.
    source : dict
        Record-like provenance: mission, camera, sol, sclk, site, drive, ``rover_xyz`` (metres,
        site frame), ``rover_attitude`` (w, x, y, z quaternion), ``mast_azimuth_deg``, seed.
    left_points : (H, W, 3) float32
        Where each left pixel centre's ray meets the terrain, (e, n, u) metres; NaN for sky.
    info : dict
        Mesh size, view sector, seconds, sky fraction.
    """

    left: npt.NDArray[np.uint8]
    right: npt.NDArray[np.uint8]
    models: tuple[CameraModel, CameraModel]
    source: dict[str, Any]
    left_points: npt.NDArray[np.float32]
    info: dict[str, Any]


@dataclass(frozen=True)
class NavcamPanorama:
    """Pairs at N mast azimuths over one terrain, and that terrain's true DEM.

    Attributes
    ----------
    pairs : tuple of NavcamPair
    dem : Dem
        True heights (e, n, u of the rover frame; ``sigma`` 0, every cell measured) out to
        ``dem_radius_m`` from the rover-frame origin, NaN beyond.
    terrain : Terrain
        The procedural terrain (heights shifted by ``info["z_offset_m"]``).
    info : dict
        Seed, sun, step, crater and rock counts, seconds.
    """

    pairs: tuple[NavcamPair, ...]
    dem: Dem
    terrain: Terrain
    info: dict[str, Any]


def _model(spec: dict[str, Any]) -> CameraModel:
    """Build a rover-frame CAHVORE model from one of the specs above."""
    w, h = NAVCAM_SIZE
    return CameraModel(
        kind="CAHVORE",
        c=np.array(spec["C"]),
        a=np.array(spec["A"]),
        h=np.array(spec["H"]),
        v=np.array(spec["V"]),
        o=np.array(spec["O"]),
        r=np.array(spec["R"]),
        e=np.array(spec["E"]),
        mtype=int(spec["mtype"]),
        mparm=float(spec["mparm"]),
        width=w,
        height=h,
        meta={"instrument": "NAVCAM", "source": "synthetic (sol 395 sclk 702014201 models, panned)"},
    )


def navcam_models(azimuth_offset_deg: float, binning: int = 1) -> tuple[CameraModel, CameraModel]:
    """Return the sol-395 Navcam pair's models with the mast panned by ``azimuth_offset_deg``.

    Parameters
    ----------
    azimuth_offset_deg : float
        Turn about the mast's azimuth axis, degrees clockwise seen from above (toward +y).
    binning : int
        Further pixel binning (1: 1288 × 968; 2: 644 × 484, ...), for quick scenes.

    Returns
    -------
    (CameraModel, CameraModel)
        Left and right models in the rover frame.
    """
    if binning < 1 or NAVCAM_SIZE[0] % binning or NAVCAM_SIZE[1] % binning:
        raise InputError(f"binning must divide 1288 × 968, got {binning}", binning=binning)
    rot = _mast_turn(azimuth_offset_deg)
    axis = np.array([*MAST_AXIS_XY, 0.0])
    out = []
    for spec in (NAVCAM_LEFT_CAHVORE, NAVCAM_RIGHT_CAHVORE):
        m = _model(spec)
        assert m.o is not None
        m = replace(m, c=axis + rot @ (m.c - axis), a=rot @ m.a, h=rot @ m.h, v=rot @ m.v, o=rot @ m.o)
        if binning > 1:
            m = m.resized(NAVCAM_SIZE[0] // binning, NAVCAM_SIZE[1] // binning)
        out.append(m)
    return out[0], out[1]


def _mast_turn(azimuth_offset_deg: float) -> FloatArray:
    """(3, 3) rover-frame rotation of a mast pan by ``azimuth_offset_deg`` (clockwise from above)."""
    a = np.radians(azimuth_offset_deg)
    # Rover z points down, so a clockwise turn seen from above is +a about z.
    return np.array([[np.cos(a), -np.sin(a), 0.0], [np.sin(a), np.cos(a), 0.0], [0.0, 0.0, 1.0]])


def true_dem(terrain: Terrain, disc: Disc, z_offset: float, radius_m: float, cell_m: float, frame: str) -> Dem:
    """Sample the terrain's heights on a square grid about the rover-frame origin.

    Parameters
    ----------
    terrain : Terrain
        The terrain.
    disc : Disc
        The grid the frames' meshes were built on: detail they could not show (finer than
        twice its spacing there) is left out here too, so the DEM is the surface rendered.
    z_offset : float
        Subtracted from the terrain's heights (puts the ground under the origin at u = 0).
    radius_m, cell_m : float
        Cells whose centre lies within ``radius_m`` of the origin hold a height; others NaN.
    frame : str
        The DEM's frame name.

    Returns
    -------
    Dem
        ``sigma`` 0, ``count`` 1 and ``measured`` True on every cell with a height.
    """
    n_half = int(np.ceil(radius_m / cell_m))
    axis = cell_m * np.arange(-n_half, n_half + 1, dtype=np.float64)
    e, n = np.meshgrid(axis, axis)  # row i northward, column j eastward
    inside = np.hypot(e, n) <= radius_m
    height = np.full(e.shape, np.nan)
    ei, ni = e[inside], n[inside]
    z, _, _ = surface_height(terrain, ei, ni, np.maximum(cell_m, 2.0 * disc.spacing(ei, ni)))
    height[inside] = z - z_offset
    return Dem(
        height=height,
        sigma=np.where(inside, 0.0, np.nan),
        count=inside.astype(np.int32),
        measured=inside,
        origin=np.array([axis[0], axis[0]]),
        cell_m=float(cell_m),
        frame=frame,
    )


def make_panorama(
    seed: int = 0,
    n_pairs: int = 8,
    *,
    step_deg: float = 30.0,
    binning: int = 1,
    features: tuple[str, ...] = FEATURES,
    dem_radius_m: float = 12.0,
    dem_cell_m: float = 0.02,
    params: SynthParams | None = None,
) -> NavcamPanorama:
    """Render a synthetic Navcam panorama of ``n_pairs`` stereo pairs and its true DEM.

    Parameters
    ----------
    seed : int
        Non-negative; the same arguments give identical arrays.  The terrain and sun depend on
        the seed alone, so a panorama of fewer pairs shows the first pairs of a larger one.
    n_pairs : int
        Mast positions, 1–8.
    step_deg : float
        Mast azimuth step between pairs, degrees (pair k is panned by k · step_deg).
    binning : int
        Extra binning of the frames (1: 1288 × 968, as the sol-395 records).
    features : tuple of str
        Terrain features (see :data:`~.terrain.FEATURES`).
    dem_radius_m, dem_cell_m : float
        Extent and cell of the true DEM, metres.
    params : SynthParams, optional
        Terrain, shading and sensor knobs (``mesh_cell_px``, ``supersample``, noise, sun).

    Returns
    -------
    NavcamPanorama

    Raises
    ------
    InputError
        Negative seed, an unknown feature, or ``n_pairs`` outside 1–8.
    """
    params = params or SynthParams()
    if seed < 0:
        raise InputError(f"seed must be non-negative, got {seed}", seed=seed)
    if not 1 <= n_pairs <= 8:
        raise InputError(f"a synthetic panorama has 1 to 8 pairs, got {n_pairs}", n_pairs=n_pairs)
    unknown = [f for f in features if f not in FEATURES]
    if unknown:
        raise InputError(f"unknown terrain feature(s) {unknown}; choose from {list(FEATURES)}")
    started = time.perf_counter()
    rng = np.random.default_rng(seed)
    centre = (np.array([*MAST_AXIS_XY, 0.0]) @ JPL_TO_ENU.T)[:2]
    disc = make_disc(centre, NAVCAM_FOCAL_PX / binning, params.mesh_cell_px * binning)
    # The terrain is drawn at full resolution whatever the binning, so binning changes only the frames.
    terrain = sample_disc_terrain(rng, make_disc(centre, NAVCAM_FOCAL_PX, params.mesh_cell_px), features,
                                  params)  # fmt: skip
    texture = sample_texture(rng, N_TILES, TILE_SIZE)
    sun_elev = np.radians(rng.uniform(*params.sun_elevation_deg))
    sun_az = rng.uniform(0.0, 2.0 * np.pi)
    sun = np.array([np.cos(sun_elev) * np.sin(sun_az), np.cos(sun_elev) * np.cos(sun_az), np.sin(sun_elev)])
    z_offset = float(ground_height(terrain, np.zeros(1), np.zeros(1), np.full(1, 0.01))[0])
    frame = f"rover(site={SYNTHETIC_SITE},drive={SYNTHETIC_DRIVE})"
    radiance = radiance_fn(terrain, texture, sun, params.ambient)
    pair_seeds = rng.integers(0, 2**31, 8)
    # CAHVORE's inverse is the costly part of a frame's rays: cast once, then turn with the mast.
    base_left, base_right = navcam_models(0.0, binning)
    base_rays = (FrameRays.of(base_left, params.supersample), FrameRays.of(base_right, params.supersample))
    pairs = tuple(
        _render_pair(k, seed, step_deg, binning, disc, terrain, z_offset, sun, radiance, params,
                     base_rays, (texture, np.random.default_rng(int(pair_seeds[k]))))
        for k in range(n_pairs)
    )  # fmt: skip
    dem = true_dem(terrain, disc, z_offset, dem_radius_m, dem_cell_m, frame)
    info = {
        "seed": seed,
        "n_pairs": n_pairs,
        "step_deg": step_deg,
        "binning": binning,
        "features": list(features),
        "sun_elevation_deg": float(np.degrees(sun_elev)),
        "sun_azimuth_deg": float(np.degrees(sun_az)),
        "craters": int(terrain.craters.shape[0]),
        "rocks": int(terrain.rocks.shape[0]),
        "z_offset_m": z_offset,
        "frame": frame,
        "seconds": round(time.perf_counter() - started, 2),
    }
    return NavcamPanorama(pairs, dem, terrain, info)


def _render_pair(
    k: int,
    seed: int,
    step_deg: float,
    binning: int,
    disc: Disc,
    terrain: Terrain,
    z_offset: float,
    sun: FloatArray,
    radiance: RadianceFn,
    params: SynthParams,
    base_rays: tuple[FrameRays, FrameRays],
    texture_rng: tuple[Texture, np.random.Generator],
) -> NavcamPair:
    """Mesh the sector pair ``k`` sees, ray-cast both raw frames, expose and digitise them."""
    t0 = time.perf_counter()
    texture, rng = texture_rng
    models = navcam_models(k * step_deg, binning)
    az0, az1, r_near = view_sector(models, disc)
    e, n, faces, spacing = sector_grid(disc, az0, az1, r_near)
    vertices, attributes = surface_mesh(terrain, texture, e, n, faces, spacing)
    vertices[:, 2] -= z_offset
    tracer = _Tracer(vertices, faces)
    shadow = _vertex_shadows(tracer, vertices, attributes[:, :3], spacing, sun)
    table = np.column_stack([vertices, attributes, shadow]).astype(np.float32)
    mid = (models[0].c + models[1].c) / 2.0 @ JPL_TO_ENU.T
    turn = JPL_TO_ENU @ _mast_turn(k * step_deg) @ JPL_TO_ENU.T
    pivot = np.array([*MAST_AXIS_XY, 0.0]) @ JPL_TO_ENU.T
    views = [render_view(tracer, table, faces, r.turned(turn, pivot), mid, radiance) for r in base_rays]
    empty = np.zeros((0,), dtype=np.float32)
    stereo = StereoRender(views[0].radiance, views[1].radiance, views[0].sky, views[1].sky, empty, empty, shadow)
    left, right = to_sensor(stereo, rng, params)
    azimuth = (BASE_MAST_AZIMUTH_DEG + k * step_deg) % 360.0
    source = {
        "mission": "m2020",
        "camera": "navcam",
        "synthetic": True,
        "seed": seed,
        "sol": 0,
        "sclk": 700000000 + 100 * k,
        "pair_id": f"synthetic-{seed}-az{azimuth:05.1f}",
        "site": SYNTHETIC_SITE,
        "drive": SYNTHETIC_DRIVE,
        "rover_xyz": [0.0, 0.0, 0.0],
        "rover_attitude": [1.0, 0.0, 0.0, 0.0],
        "mast_azimuth_deg": azimuth,
    }
    info = {
        "mesh_vertices": int(vertices.shape[0]),
        "sector_deg": [float(np.degrees(az0)), float(np.degrees(az1))],
        "r_near_m": r_near,
        "sky_fraction": float(views[0].sky.mean()),
        "seconds": round(time.perf_counter() - t0, 2),
    }
    return NavcamPair(left, right, models, source, views[0].points, info)
