"""Procedural terrain all around a rover, and exact ray casting of it through JPL camera models.

The single-view scenes (:mod:`~services.worker.pipeline.synth`) sample the terrain on a fan in
front of one rectified rig.  A panorama needs the same terrain over a whole disc around the
mast, seen through raw (distorted) CAHVORE cameras: here craters and rocks are scattered over
the disc (the relief, ripples and slope of :func:`~.terrain.sample_terrain` are kept), each
view's mesh is a polar sector grid around the mast axis whose cells grow with range like the
pixel footprint, and every pixel's rays come from the camera model's own ``cast`` (lens
distortion and moving pupil included), so a raw frame looks where its model says it does.

Frame: east/north/up of the rover frame (:func:`~..geometry.dem.jpl_to_enu` of JPL's x
forward, y right, z down), metres; the ground under the rover-frame origin is at u = 0.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
import numpy.typing as npt

from services.worker.pipeline.camera import CameraModel
from services.worker.pipeline.params import SynthParams
from services.worker.pipeline.synth import scatter
from services.worker.pipeline.synth.render import RadianceFn, _interpolate, _Tracer, rotate
from services.worker.pipeline.synth.terrain import Region, Terrain, ground_height, sample_terrain

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]

__all__ = [
    "Disc",
    "FrameRays",
    "ViewRender",
    "enu_rays",
    "render_view",
    "sample_disc_terrain",
    "sector_grid",
    "view_sector",
]

#: Rays that meet no terrain within this many metres of the mast see sky (the mesh ends there).
_HORIZON_M = 30.0


@dataclass(frozen=True)
class Disc:
    """The ground around the mast that views of a panorama may see, and its grid step.

    Attributes
    ----------
    centre : (2,) float64
        (e, n) of the mast's azimuth axis, metres: the polar grids' centre.
    r_min, r_max : float
        Radii (metres) between which terrain features are scattered and meshes are built.
    step : float
        Polar grid step in azimuth (radians) and in ln r: a cell is a near-square of side
        ``step · r`` metres, which a camera near the centre sees ≤ ``step · f`` pixels wide.
    """

    centre: FloatArray
    r_min: float
    r_max: float
    step: float

    def spacing(self, e: FloatArray, n: FloatArray) -> FloatArray:
        """Grid spacing (metres) at ground points (e, n): ``step`` × distance from the centre."""
        r = np.hypot(np.asarray(e) - self.centre[0], np.asarray(n) - self.centre[1])
        return np.asarray(np.maximum(r, self.r_min) * self.step, dtype=np.float64)


def make_disc(centre: FloatArray, focal_px: float, cell_px: float, r_min: float = 1.5) -> Disc:
    """Return the disc out to the horizon distance, with cells of ``cell_px`` pixels at focal ``focal_px``."""
    return Disc(np.asarray(centre, dtype=np.float64), r_min, _HORIZON_M, cell_px / focal_px)


def sample_disc_terrain(
    rng: np.random.Generator, disc: Disc, features: tuple[str, ...], params: SynthParams
) -> Terrain:
    """Draw a terrain with craters and rocks scattered over ``disc``.

    The relief, slope and ripples are those of :func:`~.terrain.sample_terrain`; craters and
    rocks keep its size laws and densities but are spread over the whole disc instead of one
    view's fan.

    Parameters
    ----------
    rng : numpy Generator
        Source of every random choice.
    disc : Disc
        Where the views look.
    features : tuple of str
        Subset of ``("craters", "rocks", "ripples", "slope")``.
    params : SynthParams
        Terrain knobs.

    Returns
    -------
    Terrain
    """
    # A small fan stands in for the base draw; its craters and rocks are replaced below.
    fan = Region(-0.5, 0.5, 1.0, 4.0, 1.0, 3.0, 0.0, 0.05)
    base = sample_terrain(rng, fan, tuple(f for f in features if f != "rocks"), params)
    craters = _disc_craters(rng, disc, params) if "craters" in features else np.zeros((0, len(scatter.CRATER_COLUMNS)))
    terrain = replace(base, craters=craters)
    if "rocks" in features:
        rocks, facets = _disc_rocks(rng, disc, terrain, params)
        terrain = replace(terrain, rocks=rocks, rock_facets=facets)
    return terrain


def _polar(rng: np.random.Generator, disc: Disc, r: FloatArray) -> tuple[FloatArray, FloatArray]:
    """(e, n) at radii ``r`` and uniform random azimuths about the disc's centre."""
    az = rng.uniform(0.0, 2.0 * np.pi, r.size)
    return disc.centre[0] + r * np.sin(az), disc.centre[1] + r * np.cos(az)


def _disc_craters(rng: np.random.Generator, disc: Disc, params: SynthParams) -> FloatArray:
    """Two degraded craters in the mid field and fresh small ones, clear of the rover."""
    # The single-view scene's counts are for a ≈ 50° view; a disc holds about seven of them.
    lo, hi = params.small_craters
    n_small = int(rng.integers(4 * lo, 4 * hi + 1))
    n_big = 2
    radius = scatter.crater_radii(rng, n_big, n_small)
    r = np.concatenate([rng.uniform(5.0, 9.0, n_big), rng.uniform(2.5, 14.0, n_small)])
    # Near rims stay ≥ 1 m from the mast (the rover stands there).
    r = np.maximum(r, radius + 1.0 + disc.r_min)
    e, n = _polar(rng, disc, r)
    return scatter.crater_table(rng, e, n, radius, n_big, disc.spacing(e, n))


def _disc_rocks(
    rng: np.random.Generator, disc: Disc, terrain: Terrain, params: SynthParams
) -> tuple[FloatArray, FloatArray]:
    """Scatter a power-law rock field over the disc, near-field boulders and ejecta blocks around craters."""
    r0, r1 = disc.r_min, disc.r_max
    # Rocks smaller than three cells could not be meshed; the cell grows with r, so the smallest
    # drawable diameter does too: draw only what the grid can show (the same law, thinned).
    n = int(rng.poisson(params.rock_density_m2 * np.pi * (r1**2 - r0**2)))
    r = np.sqrt(r0**2 + rng.uniform(0, 1, n) * (r1**2 - r0**2))
    e, nn = _polar(rng, disc, r)
    diam = scatter.rock_diameters(rng, n, params)

    nb = 4 * params.boulders
    rb = rng.uniform(2.5, 7.0, nb)
    eb, nb_ = _polar(rng, disc, rb)
    db = rng.uniform(0.3, 0.6, nb)

    ee, ne, de = scatter.crater_ejecta(rng, terrain.craters)

    x, y = np.concatenate([e, eb, ee]), np.concatenate([nn, nb_, ne])
    diam = np.concatenate([diam, db, de])
    spacing = disc.spacing(x, y)
    rr = np.hypot(x - disc.centre[0], y - disc.centre[1])
    inside = (rr > disc.r_min + diam / 2.0) & (rr < disc.r_max)
    return scatter.rock_table(rng, x, y, diam, spacing, inside, ground_height(terrain, x, y, 2.0 * spacing))


def _to_enu(vectors: FloatArray) -> FloatArray:
    """(N, 3) JPL rover-frame vectors (x forward, y right, z down) in (e, n, u), by column shuffling."""
    return np.column_stack([vectors[:, 1], vectors[:, 0], -vectors[:, 2]])


def enu_rays(model: CameraModel, u: FloatArray, v: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Rays of pixels (u, v) through a rover-frame camera model, in east/north/up.

    Parameters
    ----------
    model : CameraModel
        A model in JPL's rover frame (x forward, y right, z down).
    u, v : (N,) float64
        Column and row, pixels (JPL: centre of the upper-left pixel at (0, 0)).

    Returns
    -------
    origins, directions : (N, 3) float64
        Ray starts (metres) and unit directions in (e, n, u); a pixel without a ray (outside
        the lens model's domain) looks straight up, into the sky.
    """
    origins, directions = model.cast(np.column_stack([u, v]))
    bad = ~np.isfinite(directions[:, 0])
    directions[bad] = [0.0, 0.0, -1.0]
    origins[bad] = model.c
    return _to_enu(origins), _to_enu(directions)


@dataclass(frozen=True)
class FrameRays:
    """Every ray a frame is rendered with: ``supersample``² per pixel, then the pixel centres.

    Attributes
    ----------
    origins, directions : (S + 1, H·W, 3) float32
        (e, n, u) ray starts (metres) and unit directions, row-major pixels; the last of the
        S = supersample² sets goes through the pixel centres.
    width, height : int
        Frame size, pixels.
    focal_px : float
        Geometric-mean focal length, pixels (sets the texture footprint).
    """

    origins: npt.NDArray[np.float32]
    directions: npt.NDArray[np.float32]
    width: int
    height: int
    focal_px: float

    @classmethod
    def of(cls, model: CameraModel, supersample: int) -> FrameRays:
        """Cast every ray of ``model``'s frame (the slow part: CAHVORE's inverse, once per model)."""
        assert model.width is not None and model.height is not None
        w, h = model.width, model.height
        v0, u0 = np.mgrid[0:h, 0:w].astype(np.float64)
        u0, v0 = u0.ravel(), v0.ravel()
        offsets = (np.arange(supersample) + 0.5) / supersample - 0.5
        shifts = [(du, dv) for du in offsets for dv in offsets] + [(0.0, 0.0)]
        origins = np.empty((len(shifts), u0.size, 3), dtype=np.float32)
        directions = np.empty_like(origins)
        for i, (du, dv) in enumerate(shifts):
            o, d = enu_rays(model, u0 + du, v0 + dv)
            origins[i], directions[i] = o, d
        return cls(origins, directions, w, h, float(np.sqrt(np.prod(model.focal_length_px))))

    def turned(self, rotation: FloatArray, pivot: FloatArray) -> FrameRays:
        """Return the same rays after the camera turns rigidly by ``rotation`` (3, 3, e/n/u) about ``pivot`` (3,)."""
        rt = np.ascontiguousarray(rotation.T, dtype=np.float64)
        pv = pivot.astype(np.float64)
        origins = np.stack([rotate(o - pv, rt) + pv for o in self.origins.astype(np.float64)]).astype(np.float32)
        directions = np.stack([rotate(d, rt) for d in self.directions.astype(np.float64)]).astype(np.float32)
        return replace(self, origins=origins, directions=directions)


def view_sector(models: tuple[CameraModel, ...], disc: Disc, margin_deg: float = 4.0) -> tuple[float, float, float]:
    """Azimuth interval and nearest radius of the ground that ``models`` see, about ``disc.centre``.

    Returns
    -------
    az0, az1 : float
        Azimuths (radians clockwise from north; ``az0 < az1``, possibly beyond ±π) bounding the
        views' flat-ground footprints, widened by ``margin_deg``.
    r_near : float
        Smallest footprint radius, metres, shrunk by 30 % (relief can come nearer).
    """
    azimuths, radii = [], []
    for model in models:
        assert model.width is not None and model.height is not None
        w, h = model.width, model.height
        eu, ev = np.linspace(0, w - 1, 33), np.linspace(0, h - 1, 25)
        u = np.concatenate([eu, eu, np.zeros_like(ev), np.full_like(ev, w - 1)])
        v = np.concatenate([np.zeros_like(eu), np.full_like(eu, h - 1), ev, ev])
        o, d = enu_rays(model, u, v)
        descent = np.minimum(d[:, 2], -1e-3)
        t = np.minimum(-o[:, 2] / descent, disc.r_max / np.maximum(np.hypot(d[:, 0], d[:, 1]), 1e-9))
        g = o[:, :2] + t[:, None] * d[:, :2] - disc.centre
        azimuths.append(np.arctan2(g[:, 0], g[:, 1]))
        radii.append(np.hypot(g[:, 0], g[:, 1]))
    az = np.concatenate(azimuths)
    ref = az[0]
    rel = np.angle(np.exp(1j * (az - ref)))
    margin = np.radians(margin_deg)
    return float(ref + rel.min() - margin), float(ref + rel.max() + margin), float(0.7 * np.concatenate(radii).min())


def sector_grid(
    disc: Disc, az0: float, az1: float, r_near: float
) -> tuple[FloatArray, FloatArray, IntArray, FloatArray]:
    """Build a polar grid over azimuths [az0, az1] and radii [r_near, disc.r_max], uniform in az and ln r.

    Returns
    -------
    e, n : (k,) float64, metres
        Vertex ground coordinates, row-major (rows outward in r, columns clockwise in az).
    faces : (m, 3) int64
        Two triangles per cell, counter-clockwise seen from above (+u).
    spacing : (k,) float64, metres
        Grid spacing at each vertex.
    """
    r0 = max(r_near, disc.r_min)
    na = int(np.ceil((az1 - az0) / disc.step)) + 1
    nr = int(np.ceil(np.log(disc.r_max / r0) / disc.step)) + 1
    az = np.linspace(az0, az1, na)
    r = r0 * np.exp(np.linspace(0.0, np.log(disc.r_max / r0), nr))
    e = (disc.centre[0] + r[:, None] * np.sin(az)[None, :]).ravel()
    n = (disc.centre[1] + r[:, None] * np.cos(az)[None, :]).ravel()
    idx = np.arange(nr * na, dtype=np.int64).reshape(nr, na)
    q00, q01 = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel()
    q10, q11 = idx[1:, :-1].ravel(), idx[1:, 1:].ravel()
    # Columns step clockwise and rows outward: (column, row) directions are right-handed like
    # (e, n), so (00, 01, 11) and (00, 11, 10) turn counter-clockwise seen from above.
    faces = np.concatenate([np.stack([q00, q01, q11], 1), np.stack([q00, q11, q10], 1)])
    spacing = np.repeat(r * disc.step, na)
    return e, n, faces, spacing


@dataclass(frozen=True)
class ViewRender:
    """One raw frame's linear radiance and the terrain its pixel centres see.

    Attributes
    ----------
    radiance : (H, W) float64
        Mean radiance of the rays that hit terrain, weighted by their share of the pixel.
    sky : (H, W) float64
        Share of each pixel's rays that met no terrain.
    points : (H, W, 3) float32
        Where the pixel-centre ray meets the terrain, (e, n, u) metres; NaN for sky.
    """

    radiance: FloatArray
    sky: FloatArray
    points: npt.NDArray[np.float32]


def render_view(
    tracer: _Tracer,
    table: npt.NDArray[np.float32],
    faces: IntArray,
    rays: FrameRays,
    footprint_from: FloatArray,
    radiance: RadianceFn,
) -> ViewRender:
    """Ray-cast one raw frame: average the radiance of each pixel's rays.

    Parameters
    ----------
    tracer : _Tracer
        The terrain mesh (e, n, u).
    table : (k, 3 + a) float32
        Per-vertex position and attributes (normal first, sun visibility last).
    faces : (m, 3) int64
        Mesh triangles.
    rays : FrameRays
        The frame's rays (from its camera model).
    footprint_from : (3,) float64
        (e, n, u) point the texture footprint is measured from (the stereo baseline's middle,
        so both eyes filter a surface point alike).
    radiance : RadianceFn
        Radiance of surface points.

    Returns
    -------
    ViewRender
    """
    n_pix = rays.width * rays.height
    total, sky = np.zeros(n_pix), np.zeros(n_pix)
    n_sub = rays.origins.shape[0] - 1
    for i in range(n_sub):
        t, prim, uv = tracer.cast(rays.origins[i], rays.directions[i])
        hit = np.isfinite(t)
        row = _interpolate(table, faces, prim[hit], uv[hit])
        points, a = row[:, :3], row[:, 3:]
        normal = a[:, :3] / np.linalg.norm(a[:, :3], axis=1, keepdims=True)
        a[:, :3] = normal
        to_rig = footprint_from - points
        dist = np.linalg.norm(to_rig, axis=1)
        cos = np.abs(np.sum(normal * to_rig, axis=1)) / dist
        footprint = dist / rays.focal_px / np.sqrt(np.maximum(cos, 0.05))
        total[hit] += radiance(points, a, footprint)
        sky[~hit] += 1.0
    t, _, _ = tracer.cast(rays.origins[-1], rays.directions[-1])
    points_c = np.full((n_pix, 3), np.nan, dtype=np.float32)
    hit = np.isfinite(t)
    points_c[hit] = rays.origins[-1][hit] + t[hit, None].astype(np.float32) * rays.directions[-1][hit]
    shape = (rays.height, rays.width)
    return ViewRender((total / n_sub).reshape(shape), (sky / n_sub).reshape(shape), points_c.reshape(*shape, 3))
