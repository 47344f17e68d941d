"""Cases of the synthetic ablation: the study's 12 (4 terrains × 3 masks) and a randomised family.

Protocol (the study's, paper-notes "Synthetic ground-truth ablation"):

* **Camera.** The study's pinhole (``STUDY_CALIBRATION``, 640×480, fx = fy = 452.67) looks
  straight down at a patch of terrain from ``CAMERA_HEIGHT_M`` (a 2.8 m × 2.1 m footprint, all
  depths well inside its 0.05–10 m range).  A terrain is a height field ``h(x, y)`` over the
  ground coordinates of that footprint and the true depth is ``z(u, v) = CAMERA_HEIGHT_M − h``:
  every pixel sees the surface, the mask alone decides what is hidden.
* **Reference.** The true surface is the full-resolution grid mesh of the true depth (hidden
  part included); the reference is ``REFERENCE_POINTS`` = 30 000 points sampled on it
  uniformly by area (the study: "metrics against points sampled on the true surface"; 30 000
  is its cloud cap).  Every mesh is scored against it with the study's metric (5 000 area
  samples, τ = 1 % of the reference diagonal).  The true surface itself then scores the
  study's protocol floor, Chamfer 0.0067 (the study: 0.0067, coverage 0.966, novelty 0).
* **The study's 12 cases** (:func:`study_cases`): its four height fields — a sinusoidal ridge,
  a crater (depression with a rim), ripples, a smooth step — and its three masks — a centred
  hole, a diagonal shadow, the right third of the columns missing.  The study does not publish
  their amplitudes and sizes; ours (``STUDY_TERRAINS``) are the combination, among 27–45
  variants per terrain drawn by :func:`draw_terrain` with seeds ``[999, terrain, i]`` (and the
  previous choice), scored on this camera, these masks and this reference, under which all three
  of the study's own methods — alpha, Poisson and diffusion — land nearest its table on all five
  of its metrics, Chamfer, coverage, novelty, components and the largest component's share of
  the faces (LCC): the smallest worst relative error, every metric within 9 % (components
  counted through shared edges, the study's count — see
  :func:`~services.worker.pipeline.metrics.completion.topology_metrics`).
  ``benchmarks/ablation_select.py`` scores the variants and ranks the combinations.  So the
  protocol is checked against the study before it judges anything.  Alpha's LCC is what most
  constrains the choice: a sharp, narrow scarp between flat plateaus leaves alpha a few large
  pieces (LCC 0.1–0.4 per case), a broad, low step fragments it as the study's terrains did
  (≈ 0.01–0.05).
* **The family** (:func:`family_cases`): terrains of six kinds (ridge, crater, ripples, step,
  slope, rocks — amplitudes, wavelengths, positions, orientations and a regional tilt drawn per
  seed) × masks of four kinds (a hole anywhere, a shadow band at any angle, an edge band of
  15–45 % of the width or height on any side, scattered dropouts), every seed deterministic.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from services.worker.pipeline.completion.grid import grid_points, triangulate_grid
from services.worker.pipeline.metrics.completion import sample_mesh
from services.worker.pipeline.types import BoolArray, Float32Array, FloatArray, IntArray
from shared.schemas import STUDY_CALIBRATION, Calibration

#: Camera height above the mean ground, metres: Navcam's ~2 m mast.
CAMERA_HEIGHT_M = 2.0
#: Reference points sampled on the true surface (the study's cloud cap) and their seed (not the
#: metric's sampling seed, so a mesh's samples are not the reference's).
REFERENCE_POINTS = 30_000
REFERENCE_SEED = 1
TERRAINS = ("ridge", "crater", "ripples", "step")
MASKS = ("hole", "shadow", "band")
FAMILY_TERRAINS = (*TERRAINS, "slope", "rocks")
FAMILY_MASKS = ("hole", "shadow", "band", "dropout")

__all__ = [
    "FAMILY_MASKS",
    "FAMILY_TERRAINS",
    "MASKS",
    "STUDY_MASKS",
    "STUDY_TERRAINS",
    "TERRAINS",
    "AblationCase",
    "Spec",
    "draw_mask",
    "draw_terrain",
    "family_cases",
    "make_case",
    "occlusion_mask",
    "study_cases",
    "terrain_height",
    "true_depth",
    "true_surface",
]


@dataclass(frozen=True)
class Spec:
    """A terrain or a mask: its kind and its parameters (metres, radians or image fractions).

    Attributes
    ----------
    kind : str
    values : tuple of (str, float)
        Parameter name and value, in a fixed order (hashable, JSON-friendly).
    """

    kind: str
    values: tuple[tuple[str, float], ...]

    def get(self, name: str, default: float = 0.0) -> float:
        """Value of one parameter (``default`` when absent)."""
        return dict(self.values).get(name, default)

    def as_dict(self) -> dict[str, Any]:
        """``{"kind": ..., name: value, ...}``."""
        return {"kind": self.kind, **{k: round(v, 5) for k, v in self.values}}


def _spec(kind: str, **values: float) -> Spec:
    return Spec(kind, tuple((k, float(v)) for k, v in values.items()))


#: The study's four height fields (see the module docstring for how the values were chosen).
STUDY_TERRAINS: dict[str, Spec] = {
    # Full precision (the drawn values): alpha's fragments (CC, LCC) move with a parameter's fifth decimal.
    "ridge": _spec("ridge", amp=0.2781519631310855, wavelength=1.495439524756196, phase=1.9744732011104627,
                   theta=2.0085372913848123, tx=-0.11553073517841904, ty=-0.03056095139815669),
    "crater": _spec("crater", depth=0.1759447889610629, radius=0.5247516150343827, rim=0.022664640803516826,
                    x0=0.3946495614160441, y0=-0.12410143613653035, tx=0.06754406964877552, ty=-0.04243369442888517),
    "ripples": _spec("ripples", amp=0.02393, wavelength=0.51935, theta=1.45019, amp2=0.0005, theta2=0.96342,
                     tx=-0.14602, ty=-0.11114),
    "step": _spec("step", height=0.07331481731944062, width=0.13763940552345047, offset=0.4066419516741189,
                  theta=1.9043263068461818, tx=-0.04438978659910016, ty=0.018877587263812723),
}
#: The study's three masks: a centred disc of radius 0.3 H, a diagonal band 0.3 H wide, the
#: right third of the columns.
STUDY_MASKS: dict[str, Spec] = {
    "hole": _spec("hole", cu=0.5, cv=0.5, radius=0.3),
    "shadow": _spec("shadow", angle=float(np.arctan2(480, 640)), offset=0.0, width=0.3),
    "band": _spec("band", side=0.0, fraction=1.0 / 3.0),
}


@dataclass(frozen=True)
class AblationCase:
    """One terrain × mask case.

    Attributes
    ----------
    name : str
        ``terrain/mask`` (with ``#seed`` for family cases).
    terrain, mask_spec : Spec
    calib : Calibration
    depth_true : (H, W) float32, metres
    depth : (H, W) float32, metres
        ``depth_true`` with the hidden pixels NaN (the input of a completion).
    mask : (H, W) bool
        True where hidden.
    surface_vertices : (n, 3) float64, metres
        True surface, camera frame.
    surface_faces : (m, 3) int64
    reference : (R, 3) float64, metres
        ``REFERENCE_POINTS`` points sampled by area on the whole true surface (the hidden part
        included).
    """

    name: str
    terrain: Spec
    mask_spec: Spec
    calib: Calibration
    depth_true: Float32Array
    depth: Float32Array
    mask: BoolArray
    surface_vertices: FloatArray
    surface_faces: IntArray
    reference: FloatArray


def _along(spec: Spec, x: FloatArray, y: FloatArray) -> FloatArray:
    theta = spec.get("theta")
    return np.asarray(x * np.cos(theta) + y * np.sin(theta), dtype=np.float64)


def terrain_height(spec: Spec, x: FloatArray, y: FloatArray) -> FloatArray:
    """Height field of a terrain.

    Parameters
    ----------
    spec : Spec
        Kind ``ridge`` (``amp``, ``wavelength``, ``phase``, ``theta``: a sinusoidal ridge),
        ``crater`` (``depth``, ``radius``, ``rim``, ``x0``, ``y0``), ``ripples`` (``amp``,
        ``wavelength``, ``theta``, ``amp2``, ``theta2``: up to two crossing trains), ``step``
        (``height``, ``width``, ``offset``, ``theta``: a logistic scarp), ``slope`` (tilt only)
        or ``rocks`` (``count`` domes of radius ``size`` and height ``rise``, ``seed``); every
        kind adds the regional tilt ``tx·x + ty·y``.
    x, y : (...) float64, metres
        Ground coordinates (x right, y up across the footprint, origin under the camera).

    Returns
    -------
    h : (...) float64, metres
        Height above the reference ground plane (toward the camera).

    Raises
    ------
    ValueError
        Unknown kind.
    """
    x, y = np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64)
    g = spec.get
    kind = spec.kind
    if kind == "ridge":
        relief = g("amp") * np.sin(2.0 * np.pi * _along(spec, x, y) / g("wavelength") + g("phase"))
    elif kind == "crater":
        r = np.hypot(x - g("x0"), y - g("y0"))
        radius = g("radius")
        relief = -g("depth") * np.exp(-0.5 * (r / radius) ** 2) + g("rim") * np.exp(
            -0.5 * ((r - 1.5 * radius) / (0.4 * radius)) ** 2
        )
    elif kind == "ripples":
        s2 = x * np.cos(g("theta2")) + y * np.sin(g("theta2"))
        relief = g("amp") * np.sin(2.0 * np.pi * _along(spec, x, y) / g("wavelength")) + g("amp2") * np.sin(
            2.0 * np.pi * s2 / g("wavelength")
        )
    elif kind == "step":
        relief = g("height") / (1.0 + np.exp(-(_along(spec, x, y) - g("offset")) / g("width")))
    elif kind == "slope":
        relief = np.zeros_like(x)
    elif kind == "rocks":
        rng = np.random.default_rng(int(g("seed")))
        relief = np.zeros_like(x)
        for _ in range(int(g("count"))):
            cx, cy = rng.uniform(-1.3, 1.3), rng.uniform(-1.0, 1.0)
            a = g("size") * rng.uniform(0.5, 1.5)
            dome = np.clip(1.0 - ((x - cx) ** 2 + (y - cy) ** 2) / a**2, 0.0, None) ** 1.5
            relief = np.maximum(relief, g("rise") * a * dome)
    else:
        raise ValueError(f"unknown terrain {kind!r}; expected one of {FAMILY_TERRAINS}")
    return np.asarray(g("tx") * x + g("ty") * y + relief, dtype=np.float64)


def occlusion_mask(spec: Spec, height: int, width: int) -> BoolArray:
    """Hidden pixels of a mask.

    Parameters
    ----------
    spec : Spec
        Kind ``hole`` (centre ``cu``, ``cv`` as image fractions, ``radius`` / image height),
        ``shadow`` (a band through the point ``offset`` × height from the image centre, at
        ``angle`` from the rows, ``width`` × height wide), ``band`` (``fraction`` of the
        columns or rows missing on ``side`` 0 right, 1 left, 2 top, 3 bottom) or ``dropout``
        (``count`` discs of radius ``radius`` × height scattered by ``seed``).
    height, width : int
        Image size, pixels.

    Returns
    -------
    mask : (height, width) bool
        True where the depth is hidden.

    Raises
    ------
    ValueError
        Unknown kind.
    """
    vv, uu = np.mgrid[0:height, 0:width].astype(np.float64)
    g = spec.get
    if spec.kind == "hole":
        mask = np.hypot(uu - g("cu") * (width - 1), vv - g("cv") * (height - 1)) < g("radius") * height
    elif spec.kind == "shadow":
        angle = g("angle")
        # Signed distance to the line through the centre (shifted by offset) at `angle` (v down).
        dist = (vv - (height - 1) / 2) * np.cos(angle) - (uu - (width - 1) / 2) * np.sin(angle)
        mask = np.abs(dist - g("offset") * height) < 0.5 * g("width") * height
    elif spec.kind == "band":
        side, frac = int(g("side")), g("fraction")
        mask = [
            uu >= (1.0 - frac) * width,
            uu < frac * width,
            vv < frac * height,
            vv >= (1.0 - frac) * height,
        ][side]
    elif spec.kind == "dropout":
        rng = np.random.default_rng(int(g("seed")))
        mask = np.zeros((height, width), dtype=bool)
        for _ in range(int(g("count"))):
            cu, cv = rng.uniform(0, width), rng.uniform(0, height)
            mask |= np.hypot(uu - cu, vv - cv) < g("radius") * height * rng.uniform(0.5, 1.5)
    else:
        raise ValueError(f"unknown mask {spec.kind!r}; expected one of {FAMILY_MASKS}")
    return np.asarray(mask, dtype=bool)


def true_depth(spec: Spec, calib: Calibration, camera_height_m: float = CAMERA_HEIGHT_M) -> Float32Array:
    """Depth map of a terrain seen straight down from ``camera_height_m``.

    Parameters
    ----------
    spec : Spec
        Terrain.
    calib : Calibration
    camera_height_m : float

    Returns
    -------
    depth : (H, W) float32, metres
    """
    vv, uu = np.mgrid[0 : calib.height, 0 : calib.width].astype(np.float64)
    # A rescaled camera (fx scaled with the width) sees the same ground patch, more coarsely.
    x = (uu - calib.cx) / calib.fx * camera_height_m
    y = -(vv - calib.cy) / calib.fy * camera_height_m
    return (camera_height_m - terrain_height(spec, x, y)).astype(np.float32)


def true_surface(depth_true: Float32Array, calib: Calibration) -> tuple[FloatArray, IntArray]:
    """Full-resolution grid mesh of a true depth map (every pixel a vertex).

    Parameters
    ----------
    depth_true : (H, W) float32, metres
        NaN pixels are left out.
    calib : Calibration

    Returns
    -------
    vertices : (n, 3) float64, metres
    faces : (m, 3) int64
    """
    u = np.arange(calib.width, dtype=np.float64)
    v = np.arange(calib.height, dtype=np.float64)
    depth = depth_true.astype(np.float64)
    vertices, faces, _ = triangulate_grid(grid_points(depth, u, v, calib), np.isfinite(depth))
    return vertices, faces


def make_case(
    terrain: Spec,
    mask_spec: Spec,
    calib: Calibration = STUDY_CALIBRATION,
    *,
    name: str | None = None,
) -> AblationCase:
    """Build one ablation case.

    Parameters
    ----------
    terrain, mask_spec : Spec
    calib : Calibration
        The study's camera by default (a rescaled one gives a smaller, faster case).
    name : str, optional
        Defaults to ``terrain.kind/mask.kind``.

    Returns
    -------
    AblationCase
    """
    depth_true = true_depth(terrain, calib)
    mask = occlusion_mask(mask_spec, calib.height, calib.width)
    vertices, faces = true_surface(depth_true, calib)
    return AblationCase(
        name=name or f"{terrain.kind}/{mask_spec.kind}",
        terrain=terrain,
        mask_spec=mask_spec,
        calib=calib,
        depth_true=depth_true,
        depth=np.where(mask, np.nan, depth_true).astype(np.float32),
        mask=mask,
        surface_vertices=vertices,
        surface_faces=faces,
        reference=sample_mesh(vertices, faces, REFERENCE_POINTS, REFERENCE_SEED),
    )


def study_cases() -> list[tuple[str, Spec, Spec]]:
    """The study's 12 cases, terrain-major: ``(name, terrain, mask)``."""
    return [(f"{t}/{m}", STUDY_TERRAINS[t], STUDY_MASKS[m]) for t in TERRAINS for m in MASKS]


def draw_terrain(kind: str, rng: np.random.Generator) -> Spec:
    """Draw a terrain of one kind: amplitudes, wavelengths, positions and tilt per seed.

    Ranges span the study's cases (``STUDY_TERRAINS``) and beyond: relief up to ±0.4 m under
    a 2 m camera, wavelengths from a third of the footprint to beyond it, any orientation,
    regional tilts up to ±0.15 (8.5°) per axis.

    Parameters
    ----------
    kind : str
        One of ``FAMILY_TERRAINS``.
    rng : numpy Generator

    Returns
    -------
    Spec
    """
    tilt = {"tx": rng.uniform(-0.15, 0.15), "ty": rng.uniform(-0.15, 0.15)}
    theta = rng.uniform(0.0, np.pi)
    if kind == "ridge":
        return _spec(kind, amp=rng.uniform(0.05, 0.3), wavelength=rng.uniform(1.0, 3.5),
                     phase=rng.uniform(0, 2 * np.pi), theta=theta, **tilt)
    if kind == "crater":
        return _spec(kind, depth=rng.uniform(0.1, 0.4), radius=rng.uniform(0.25, 0.7), rim=rng.uniform(0.0, 0.08),
                     x0=rng.uniform(-0.8, 0.8), y0=rng.uniform(-0.5, 0.5), **tilt)
    if kind == "ripples":
        return _spec(kind, amp=rng.uniform(0.005, 0.05), wavelength=rng.uniform(0.2, 0.6), theta=theta,
                     amp2=rng.uniform(0.0, 0.02), theta2=rng.uniform(0.0, np.pi), **tilt)
    if kind == "step":
        return _spec(kind, height=rng.uniform(0.05, 0.4), width=rng.uniform(0.02, 0.2),
                     offset=rng.uniform(-0.8, 0.8), theta=theta, **tilt)
    if kind == "slope":
        return _spec(kind, tx=rng.uniform(-0.3, 0.3), ty=rng.uniform(-0.3, 0.3))
    if kind == "rocks":
        return _spec(kind, count=int(rng.integers(3, 12)), size=rng.uniform(0.08, 0.3), rise=rng.uniform(0.3, 0.8),
                     seed=int(rng.integers(0, 2**31)), **tilt)
    raise ValueError(f"unknown terrain {kind!r}; expected one of {FAMILY_TERRAINS}")


def draw_mask(kind: str, rng: np.random.Generator) -> Spec:
    """Draw a mask of one kind.

    Parameters
    ----------
    kind : str
        ``hole`` (radius 0.15–0.35 H, centre in the middle 40 %), ``shadow`` (width 0.15–0.35 H
        at any angle, offset ±0.2 H), ``band`` (15–45 % of the width or height, any side) or
        ``dropout`` (8–30 discs of radius 0.03–0.08 H).
    rng : numpy Generator

    Returns
    -------
    Spec
    """
    if kind == "hole":
        return _spec(kind, cu=rng.uniform(0.3, 0.7), cv=rng.uniform(0.3, 0.7), radius=rng.uniform(0.15, 0.35))
    if kind == "shadow":
        return _spec(kind, angle=rng.uniform(0.0, np.pi), offset=rng.uniform(-0.2, 0.2), width=rng.uniform(0.15, 0.35))
    if kind == "band":
        return _spec(kind, side=int(rng.integers(0, 4)), fraction=rng.uniform(0.15, 0.45))
    if kind == "dropout":
        return _spec(kind, count=int(rng.integers(8, 31)), radius=rng.uniform(0.03, 0.08),
                     seed=int(rng.integers(0, 2**31)))
    raise ValueError(f"unknown mask {kind!r}; expected one of {FAMILY_MASKS}")


def family_cases(seeds: range | list[int]) -> list[tuple[str, Spec, Spec]]:
    """Every terrain kind × mask kind for each seed: ``(name, terrain, mask)``.

    Parameters
    ----------
    seeds : iterable of int
        Each seed draws its own parameters for every kind (``default_rng([seed, i, j])``), so a
        case does not change when other seeds or kinds are added.

    Returns
    -------
    list of (str, Spec, Spec)
        Names ``terrain/mask#seed``.
    """
    out = []
    for seed in seeds:
        for i, terrain in enumerate(FAMILY_TERRAINS):
            for j, mask in enumerate(FAMILY_MASKS):
                rng = np.random.default_rng([int(seed), i, j])
                out.append((f"{terrain}/{mask}#{seed}", draw_terrain(terrain, rng), draw_mask(mask, rng)))
    return out
