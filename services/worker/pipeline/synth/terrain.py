"""Procedural Mars terrain: a height field z = h(x, y) in a ground frame, metres.

Ground frame: x right, y forward (horizontal, the rig's viewing azimuth), z up (gravity);
the origin lies on the plane of the rig, below the midpoint of the stereo baseline.  The
height is the sum of an overall slope, fBm relief, craters (bowl, raised rim, ejecta falloff)
and aeolian ripples, with rocks (rounded, irregular bumps) merged in by a maximum so they
stand on the ground and occlude what lies behind them.  Everything is drawn from one numpy
Generator, so a seed fixes the terrain.  The terrain is sampled on a "fan" grid whose spacing
grows with distance like the pixel footprint, and each component fades where the grid cannot
resolve it (level of detail), so the mesh neither aliases nor wastes triangles.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np
import numpy.typing as npt

from services.worker.pipeline.params import SynthParams
from services.worker.pipeline.synth import scatter
from services.worker.pipeline.synth.noise import NoiseLayers, layered_noise, make_layers, noise_tiles, octaves

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]

#: Terrain features a scene may contain (the fBm base relief is always there).
FEATURES = ("craters", "rocks", "ripples", "slope")
#: Side of the periodic noise tiles, texels: 256² keeps tile repeats ≥ 29 wavelengths apart.
TILE_SIZE = 256
N_TILES = 4
#: Mean of |cos φ|³, the raw ripple profile, so ripples add no net height.
_RIPPLE_MEAN = 4.0 / (3.0 * np.pi)


@dataclass(frozen=True)
class Region:
    """Ground area the rig sees, and the fan grid that samples it.

    The fan has its apex ``y_offset`` behind the mast, on the y axis; a point is addressed by
    w = y + y_offset and a = x / w.  The grid is uniform in a and in ln w, so a cell is a
    near-square of side ``step · w`` metres, growing with distance like the pixel footprint.

    Attributes
    ----------
    a_min, a_max : float
        Bounds of a over the fan (the field of view of both cameras, widened).
    y_min, y_max : float, metres
        Forward extent of the mesh.
    y_near, y_far : float, metres
        Flat-ground distance of the bottom and the top image rows.
    y_offset : float, metres
        Distance of the fan's apex behind the mast.
    step : float
        Grid step in a and in ln w.
    """

    a_min: float
    a_max: float
    y_min: float
    y_max: float
    y_near: float
    y_far: float
    y_offset: float
    step: float

    def spacing(self, y: FloatArray) -> FloatArray:
        """Grid spacing (metres) at forward distance ``y`` (metres)."""
        return np.asarray((np.abs(y) + self.y_offset) * self.step, dtype=np.float64)


@dataclass(frozen=True)
class Terrain:
    """Parameters of one procedural height field.

    Attributes
    ----------
    tiles : (t, S, S) float32
        Periodic noise tiles every noise layer samples.
    relief : NoiseLayers
        fBm base relief, metres.
    slope : (2,) float64
        Overall gradient (dz/dx, dz/dy).
    craters : (n, 5) float64
        Columns :data:`~.scatter.CRATER_COLUMNS`, metres.
    ripple : (3,) float64 or (0,)
        Wavelength (m), half-height (m), crest-normal azimuth (rad); empty without ripples.
    ripple_warp, ripple_patch : NoiseLayers
        Crest sinuosity (cycles) and the patchiness of the ripple field.
    rocks : (k, 14) float64
        Columns :data:`~.scatter.ROCK_COLUMNS`.
    rock_facets : (k, f, 4) float64
        Facets cutting each rock: unit normal (x, y, z) and cut depth, in the rock's unit-sphere
        coordinates (see :func:`rock_tops`).
    """

    tiles: npt.NDArray[np.float32]
    relief: NoiseLayers
    slope: FloatArray
    craters: FloatArray
    ripple: FloatArray
    ripple_warp: NoiseLayers
    ripple_patch: NoiseLayers
    rocks: FloatArray
    rock_facets: FloatArray


def sample_terrain(
    rng: np.random.Generator, region: Region, features: Sequence[str], params: SynthParams
) -> Terrain:
    """Draw a terrain for ``region``.

    Every component is drawn whatever ``features`` asks for, then the ones not asked for are
    dropped, so switching a feature off leaves the rest of the scene unchanged.

    Parameters
    ----------
    rng : numpy Generator
        Source of every random choice.
    region : Region
        What the rig sees.
    features : sequence of str
        Subset of :data:`FEATURES`.
    params : SynthParams
        Terrain knobs.

    Returns
    -------
    Terrain
    """
    tiles = noise_tiles(rng, N_TILES, TILE_SIZE)
    lam = octaves(0.25, 16.0)
    relief = make_layers(
        rng, lam, params.relief_amplitude_m * (lam / 10.0) ** params.relief_hurst, N_TILES, TILE_SIZE
    )
    slope_mag = np.tan(np.radians(rng.uniform(0.3, params.slope_max_deg)))
    slope_az = rng.uniform(0.0, 2.0 * np.pi)
    slope = slope_mag * np.array([np.cos(slope_az), np.sin(slope_az)])
    craters = _sample_craters(rng, region, params)
    ripple = np.array(
        [rng.uniform(*params.ripple_wavelength_m), rng.uniform(*params.ripple_amplitude_m), rng.uniform(0, np.pi)]
    )
    ripple_warp = make_layers(rng, [2.5, 6.0], [0.3, 0.2], N_TILES, TILE_SIZE)
    ripple_patch = make_layers(rng, [4.0, 9.0], [0.6, 0.8], N_TILES, TILE_SIZE)
    terrain = Terrain(
        tiles=tiles,
        relief=relief,
        slope=slope if "slope" in features else np.zeros(2),
        craters=craters if "craters" in features else np.zeros((0, len(scatter.CRATER_COLUMNS))),
        ripple=ripple if "ripples" in features else np.zeros(0),
        ripple_warp=ripple_warp,
        ripple_patch=ripple_patch,
        rocks=np.zeros((0, len(scatter.ROCK_COLUMNS))),
        rock_facets=np.zeros((0, scatter.ROCK_FACETS, 4)),
    )
    rocks, facets = _sample_rocks(rng, region, terrain, params)
    return replace(terrain, rocks=rocks, rock_facets=facets) if "rocks" in features else terrain


def _sample_craters(rng: np.random.Generator, region: Region, params: SynthParams) -> FloatArray:
    """One degraded crater in the mid field and a few fresher small ones nearer the rig."""
    n_small = int(rng.integers(params.small_craters[0], params.small_craters[1] + 1))
    radius = scatter.crater_radii(rng, 1, n_small)
    y = np.concatenate(
        [[rng.uniform(0.45, 0.8) * region.y_far], rng.uniform(1.6 * region.y_near, 0.7 * region.y_far, n_small)]
    )
    # Keep every crater clear of the rover: its near rim stays ≥ 0.5 m ahead of the wheels.
    y = np.maximum(y, 1.5 * radius + 0.5)
    spread = np.concatenate([[0.5], np.full(n_small, 0.8)])
    x = rng.uniform(region.a_min, region.a_max, n_small + 1) * spread * (y + region.y_offset)
    return scatter.crater_table(rng, x, y, radius, 1, region.spacing(y))


def _sample_rocks(
    rng: np.random.Generator, region: Region, terrain: Terrain, params: SynthParams
) -> tuple[FloatArray, FloatArray]:
    """Scatter rocks: a power-law field, near-field boulders and ejecta blocks around craters."""
    w0, w1 = 0.9 * region.y_near + region.y_offset, 1.05 * region.y_far + region.y_offset
    area = (region.a_max - region.a_min) * (w1**2 - w0**2) / 2.0
    n = int(rng.poisson(params.rock_density_m2 * area))
    # Uniform over the fan's area: the fan's width grows like w = y + y_offset.
    w = np.sqrt(w0**2 + rng.uniform(0, 1, n) * (w1**2 - w0**2))
    x = rng.uniform(region.a_min, region.a_max, n) * w
    y = w - region.y_offset
    diam = scatter.rock_diameters(rng, n, params)

    nb = params.boulders
    yb_lo = max(1.8, 2.0 * region.y_near)
    yb = rng.uniform(yb_lo, max(yb_lo + 0.5, 0.5 * region.y_far), nb)
    xb = rng.uniform(0.5 * region.a_min, 0.5 * region.a_max, nb) * (yb + region.y_offset)
    db = rng.uniform(0.3, 0.6, nb)

    xe, ye, de = scatter.crater_ejecta(rng, terrain.craters)

    x, y, diam = np.concatenate([x, xb, xe]), np.concatenate([y, yb, ye]), np.concatenate([diam, db, de])
    spacing = region.spacing(y)
    ground = ground_height(terrain, x, y, 2.0 * spacing)
    return scatter.rock_table(rng, x, y, diam, spacing, (y > region.y_min) & (y < region.y_max), ground)


def ground_height(terrain: Terrain, x: FloatArray, y: FloatArray, footprint: FloatArray) -> FloatArray:
    """Height of the ground without rocks.

    Parameters
    ----------
    terrain : Terrain
        The terrain.
    x, y : (N,) float64, metres
        Ground coordinates.
    footprint : (N,) float64, metres
        Sampling interval; relief octaves and ripples shorter than it fade out.

    Returns
    -------
    (N,) float64, metres
    """
    z = terrain.slope[0] * x + terrain.slope[1] * y
    z = z + layered_noise(terrain.tiles, terrain.relief, x, y, footprint, cubic=True)
    z = z + crater_field(terrain, x, y)[0]
    if terrain.ripple.size:
        profile, patch = ripple_field(terrain, x, y)
        lam, amp = terrain.ripple[0], terrain.ripple[1]
        z = z + 2.0 * amp * (profile - _RIPPLE_MEAN) * patch * np.clip(lam / footprint - 1.0, 0.0, 1.0)
    return np.asarray(z, dtype=np.float64)


def crater_field(terrain: Terrain, x: FloatArray, y: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Crater relief and crater-floor weight at ground points.

    The profile in r = distance / radius is a parabolic bowl ``rim − (rim + depth)(1 − r²)``
    inside, and ejecta falling off as ``rim · r⁻³`` outside (tapered to zero by r = 5), the
    classic simple-crater shape.

    Parameters
    ----------
    terrain : Terrain
        The terrain.
    x, y : (N,) float64, metres
        Ground coordinates.

    Returns
    -------
    height : (N,) float64, metres
        Summed crater relief.
    floor : (N,) float64
        1 on crater floors (r < 0.5), 0 outside the bowl: dust collects there.
    """
    height = np.zeros(x.shape, dtype=np.float64)
    floor = np.zeros(x.shape, dtype=np.float64)
    for cx, cy, radius, depth, rim in terrain.craters:
        r = np.hypot(x - cx, y - cy) / radius
        inside = r < 1.0
        taper = 1.0 - np.clip((r - 3.0) / 2.0, 0.0, 1.0)
        outer = rim * np.maximum(r, 1.0) ** -3 * taper
        height += np.where(inside, rim - (rim + depth) * (1.0 - r * r), outer)
        floor = np.maximum(floor, np.clip((0.8 - r) / 0.3, 0.0, 1.0))
    return height, floor


def ripple_field(terrain: Terrain, x: FloatArray, y: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Ripple profile and patch weight at ground points.

    Parameters
    ----------
    terrain : Terrain
        The terrain (with ripples).
    x, y : (N,) float64, metres
        Ground coordinates.

    Returns
    -------
    profile : (N,) float64
        ``|cos(π·phase)|³`` in [0, 1]: sharp crests (1), broad troughs (0).
    patch : (N,) float64
        Ripple strength in [0, 1]: ripples gather in patches.
    """
    lam, _, az = terrain.ripple
    phase = (np.cos(az) * x + np.sin(az) * y) / lam
    phase = phase + layered_noise(terrain.tiles, terrain.ripple_warp, x, y)
    profile = np.abs(np.cos(np.pi * phase)) ** 3
    patch_noise = layered_noise(terrain.tiles, terrain.ripple_patch, x, y)
    patch = np.clip((patch_noise + 0.2) / 0.7, 0.0, 1.0)
    return profile, patch * patch * (3.0 - 2.0 * patch)


def rock_tops(terrain: Terrain, x: FloatArray, y: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Top surface of the rocks over ground points (−inf where no rock).

    In a rock's unit coordinates (offsets along its semi-axes divided by an outline wobble of
    harmonics 2–4, heights by its dome height) a rock is the unit hemisphere cut by planar
    facets ``m·p ≤ 1 − c``: an angular clast on an irregular outline.

    Parameters
    ----------
    terrain : Terrain
        The terrain.
    x, y : (N,) float64, metres
        Ground coordinates.

    Returns
    -------
    top : (N,) float64, metres
        Highest rock surface above each point, −inf where none.
    tone : (N,) float64
        Albedo tone of that rock (1 where none).
    """
    from scipy.spatial import cKDTree

    top = np.full(x.shape, -np.inf)
    tone = np.ones(x.shape)
    rocks = terrain.rocks
    if rocks.shape[0] == 0 or x.size == 0:
        return top, tone
    tree = cKDTree(np.column_stack([x, y]))
    # The outline wobble reaches at most 1 + Σ|c_k| < 1.2 of the major semi-axis.
    hits = tree.query_ball_point(rocks[:, :2], r=1.2 * rocks[:, 2])
    counts = np.fromiter((len(h) for h in hits), dtype=np.int64, count=len(hits))
    if counts.sum() == 0:
        return top, tone
    point = np.concatenate([np.asarray(h, dtype=np.int64) for h in hits])
    rk = rocks[np.repeat(np.arange(rocks.shape[0]), counts)]  # (pairs, 14)
    dx, dy = x[point] - rk[:, 0], y[point] - rk[:, 1]
    c, s = np.cos(rk[:, 4]), np.sin(rk[:, 4])
    ex = (c * dx + s * dy) / rk[:, 2]
    ey = (-s * dx + c * dy) / rk[:, 3]
    theta = np.arctan2(ey, ex)
    k = np.array([2.0, 3.0, 4.0])
    wobble = 1.0 + np.sum(rk[:, 8:11] * np.cos(k * theta[:, None] + rk[:, 11:14]), axis=1)
    px, py = ex / wobble, ey / wobble
    dome = np.sqrt(np.maximum(1.0 - px * px - py * py, 0.0))
    fac = terrain.rock_facets[np.repeat(np.arange(rocks.shape[0]), counts)]  # (pairs, f, 4)
    cuts = (1.0 - fac[..., 3] - fac[..., 0] * px[:, None] - fac[..., 1] * py[:, None]) / fac[..., 2]
    unit = np.minimum(dome, cuts.min(axis=1))
    inside = (px * px + py * py < 1.0) & (unit > 0.0)
    val = rk[inside, 6] + rk[inside, 5] * unit[inside]
    point, rtone = point[inside], rk[inside, 7]
    np.maximum.at(top, point, val)
    # Tone of the rock that wins the maximum at each point.
    order = np.lexsort((val, point))
    last = np.r_[point[order][1:] != point[order][:-1], True]
    tone[point[order][last]] = rtone[order][last]
    return top, tone


def surface_height(
    terrain: Terrain, x: FloatArray, y: FloatArray, footprint: FloatArray
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Height of the terrain surface (ground merged with rocks by a maximum).

    Parameters
    ----------
    terrain : Terrain
        The terrain.
    x, y : (N,) float64, metres
        Ground coordinates.
    footprint : (N,) float64, metres
        Sampling interval (see :func:`ground_height`).

    Returns
    -------
    z : (N,) float64, metres
        Surface height.
    rock : (N,) float64
        1 where a rock is the surface, 0 on the ground.
    tone : (N,) float64
        Rock albedo tone (1 on the ground).
    """
    ground = ground_height(terrain, x, y, footprint)
    top, tone = rock_tops(terrain, x, y)
    rock = top > ground
    return np.where(rock, top, ground), rock.astype(np.float64), np.where(rock, tone, 1.0)


def fan_grid(region: Region) -> tuple[FloatArray, FloatArray, IntArray]:
    """Vertices and faces of the fan grid over ``region``.

    Columns are uniform in a and rows uniform in ln w (see :class:`Region`), so cells grow
    with distance like the pixel footprint and project to a near-uniform size in the image.

    Returns
    -------
    x, y : (n,) float64, metres
        Ground coordinates of the vertices (row-major, rows ordered by y).
    faces : (m, 3) int64
        Two triangles per cell, counter-clockwise seen from above (+z).
    """
    na = int(np.ceil((region.a_max - region.a_min) / region.step)) + 1
    w0, w1 = region.y_min + region.y_offset, region.y_max + region.y_offset
    ns = int(np.ceil(np.log(w1 / w0) / region.step)) + 1
    a = np.linspace(region.a_min, region.a_max, na)
    wrow = w0 * np.exp(np.linspace(0.0, np.log(w1 / w0), ns))
    x = (wrow[:, None] * a[None, :]).ravel()
    y = np.repeat(wrow - region.y_offset, na)
    idx = np.arange(ns * na, dtype=np.int64).reshape(ns, na)
    q00, q01 = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel()
    q10, q11 = idx[1:, :-1].ravel(), idx[1:, 1:].ravel()
    # Columns step +x and rows step +y, so (00, 01, 11) and (00, 11, 10) turn counter-clockwise.
    faces = np.concatenate([np.stack([q00, q01, q11], 1), np.stack([q00, q11, q10], 1)])
    return x, y, faces


def vertex_normals(vertices: FloatArray, faces: IntArray) -> FloatArray:
    """Area-weighted unit vertex normals.

    Parameters
    ----------
    vertices : (n, 3) float64
        Vertex positions.
    faces : (m, 3) int64
        Triangles; the normal follows the right-hand rule.

    Returns
    -------
    (n, 3) float64
    """
    v0, v1, v2 = vertices[faces[:, 0]], vertices[faces[:, 1]], vertices[faces[:, 2]]
    e1, e2 = v1 - v0, v2 - v0
    # The cross product written out: np.cross is several times slower on (m, 3) arrays.
    fn = np.stack(
        [
            e1[:, 1] * e2[:, 2] - e1[:, 2] * e2[:, 1],
            e1[:, 2] * e2[:, 0] - e1[:, 0] * e2[:, 2],
            e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0],
        ],
        axis=1,
    )  # (m, 3), length = twice the area
    flat = faces.ravel()
    vn = np.stack(
        [np.bincount(flat, weights=np.repeat(fn[:, c], 3), minlength=vertices.shape[0]) for c in range(3)], axis=1
    )
    norm = np.linalg.norm(vn, axis=1, keepdims=True)
    return np.asarray(vn / np.maximum(norm, 1e-300), dtype=np.float64)
