"""Crater and rock draws shared by the single-view (fan) and panorama (disc) terrains.

Each terrain places its craters and rocks its own way (:mod:`.terrain` over one view's fan,
:mod:`.panorama` over a disc around the mast); what they are once placed is drawn here: crater
radii, depths and rims; rock diameters (a truncated power law), outlines, facets, albedo tones
and seating on the ground; ejecta blocks around the larger craters.  Each function draws from
the caller's Generator in a fixed order, so a seed still fixes the scene.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from services.worker.pipeline.params import SynthParams

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]

#: Rock columns: centre x, y; semi-axes a ≥ b; orientation; dome height; base z; albedo tone;
#: outline harmonics 2–4 (amplitude, phase).
ROCK_COLUMNS = ("x", "y", "a", "b", "angle", "height", "base", "tone", "c2", "c3", "c4", "p2", "p3", "p4")
CRATER_COLUMNS = ("x", "y", "radius", "depth", "rim")
#: Planar facets per rock: six around the sides and one across the top give angular clasts.
ROCK_FACETS = 7


def crater_radii(rng: np.random.Generator, n_big: int, n_small: int) -> FloatArray:
    """Radii of ``n_big`` degraded craters (1.2–3 m) then ``n_small`` fresh ones (0.15–0.6 m): (K,) float64, metres."""
    return np.concatenate([rng.uniform(1.2, 3.0, n_big), rng.uniform(0.15, 0.6, n_small)])


def crater_table(
    rng: np.random.Generator, x: FloatArray, y: FloatArray, radius: FloatArray, n_big: int, spacing: FloatArray
) -> FloatArray:
    """Draw the depth and rim of placed craters and keep those the mesh resolves.

    Parameters
    ----------
    rng : numpy Generator
        Source of the depths and rims.
    x, y : (K,) float64, metres
        Crater centres.
    radius : (K,) float64, metres
        From :func:`crater_radii`: the first ``n_big`` are degraded, the rest fresh.
    n_big : int
        How many craters lead ``radius``.
    spacing : (K,) float64, metres
        Mesh spacing at each centre; a crater narrower than four cells is dropped.

    Returns
    -------
    (k, 5) float64
        Columns :data:`CRATER_COLUMNS`, metres.
    """
    # Depth/diameter 0.05–0.1 for degraded large craters, 0.08–0.16 for fresh small ones.
    depth_ratio = np.concatenate([rng.uniform(0.05, 0.1, n_big), rng.uniform(0.08, 0.16, radius.size - n_big)])
    rim = rng.uniform(0.015, 0.035, radius.size) * 2.0 * radius
    keep = radius >= 4.0 * spacing
    return np.stack([x, y, radius, depth_ratio * 2.0 * radius, rim], axis=1)[keep]


def rock_diameters(rng: np.random.Generator, n: int, params: SynthParams) -> FloatArray:
    """``n`` rock diameters, (n,) float64 metres, from a truncated Pareto law on ``params.rock_diameter_m``."""
    d_min, d_max = params.rock_diameter_m
    q = params.rock_size_exponent
    # Truncated Pareto: N(>D) ∝ D^-q on [d_min, d_max].
    u = rng.uniform(0, 1, n)
    return np.asarray(d_min * (1.0 - u * (1.0 - (d_min / d_max) ** q)) ** (-1.0 / q), dtype=np.float64)


def rock_table(
    rng: np.random.Generator,
    x: FloatArray,
    y: FloatArray,
    diameter: FloatArray,
    spacing: FloatArray,
    inside: BoolArray,
    ground: FloatArray,
) -> tuple[FloatArray, FloatArray]:
    """Draw the shape and tone of placed rocks, seat them on the ground, keep those the mesh shows.

    Every rock is drawn, kept or not, so what the mesh drops does not shift later draws.

    Parameters
    ----------
    rng : numpy Generator
        Source of the outlines, heights, tones and facets.
    x, y : (K,) float64, metres
        Rock centres.
    diameter : (K,) float64, metres
        Major-axis diameters.
    spacing : (K,) float64, metres
        Mesh spacing at each centre; a rock narrower than three cells is dropped.
    inside : (K,) bool
        Where the caller's mesh reaches; rocks elsewhere are dropped.
    ground : (K,) float64, metres
        Ground height under each centre (sampled at a footprint of two cells).

    Returns
    -------
    rocks : (k, 14) float64
        Columns :data:`ROCK_COLUMNS`.
    facets : (k, ROCK_FACETS, 4) float64
        See :func:`~.terrain.rock_tops`.
    """
    k = x.size
    a = diameter / 2.0
    b = a * rng.uniform(0.55, 1.0, k)
    angle = rng.uniform(0, np.pi, k)
    height = a * rng.uniform(0.5, 0.9, k)
    tone = rng.uniform(0.7, 1.25, k)
    harm = rng.uniform(-0.09, 0.09, (k, 3)) / np.array([1.0, 1.5, 2.0])
    phase = rng.uniform(0, 2 * np.pi, (k, 3))
    facets = _sample_facets(rng, k)
    # A rock spans at least three grid cells, or the mesh could not show its shape.
    keep = (diameter >= 3.0 * spacing) & inside
    # Rocks sit a fifth of their height deep in the ground under their centre.
    base = ground - 0.2 * height
    cols = [x, y, a, b, angle, height, base, tone, harm[:, 0], harm[:, 1], harm[:, 2]]
    cols += [phase[:, 0], phase[:, 1], phase[:, 2]]
    return np.stack(cols, axis=1)[keep], facets[keep]


def crater_ejecta(rng: np.random.Generator, craters: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Scatter ejecta blocks in a ring of 1-2 radii around every crater wider than 1 m.

    Parameters
    ----------
    rng : numpy Generator
        Drawn from in a fixed order, so a scene stays the same for its seed.
    craters : (K, >= 3) float64
        Crater centres x, y and radius, metres.

    Returns
    -------
    x, y, diameter : (M,) float64
        Block centres and diameters, metres (about six blocks per metre of crater radius).
    """
    big = craters[craters[:, 2] > 1.0]
    per = np.floor(6.0 * big[:, 2]).astype(np.int64)
    owner = np.repeat(np.arange(big.shape[0]), per)
    ring = rng.uniform(1.0, 2.0, owner.size) * big[owner, 2]
    theta = rng.uniform(0, 2 * np.pi, owner.size)
    return (
        big[owner, 0] + ring * np.cos(theta),
        big[owner, 1] + ring * np.sin(theta),
        rng.uniform(0.06, 0.3, owner.size),
    )


def _sample_facets(rng: np.random.Generator, k: int) -> FloatArray:
    """Cutting planes for ``k`` rocks: (k, ROCK_FACETS, 4) normals and cut depths."""
    n_side = ROCK_FACETS - 1
    az = (np.arange(n_side) + rng.uniform(-0.35, 0.35, (k, n_side))) * (2 * np.pi / n_side)
    az = az + rng.uniform(0, 2 * np.pi, (k, 1))
    elev = np.concatenate([rng.uniform(0.35, 0.95, (k, n_side)), rng.uniform(1.2, 1.57, (k, 1))], axis=1)
    az = np.concatenate([az, rng.uniform(0, 2 * np.pi, (k, 1))], axis=1)
    cut = np.concatenate([rng.uniform(0.02, 0.15, (k, n_side)), rng.uniform(0.05, 0.35, (k, 1))], axis=1)
    normal = np.stack([np.cos(elev) * np.cos(az), np.cos(elev) * np.sin(az), np.sin(elev)], axis=-1)
    return np.concatenate([normal, cut[..., None]], axis=-1)
