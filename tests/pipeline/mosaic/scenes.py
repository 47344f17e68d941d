"""Synthetic multi-view point sets with known terrain: a mast camera's rays cast on a height field.

Each view casts a fan of rays from a camera 1.9 m above the rover frame's origin, marches them
to the first intersection with the terrain (so rocks cast range shadows, as in a real view) and
moves every hit along its ray by Gaussian range noise σ_r = r²·σ_d / (f·B), as stereo does.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from services.worker.pipeline.geometry.dem import FramePoints

#: Navcam-like stereo: f·B in pixel·metres (1450 px × 0.42 m) and a sub-pixel σ_d.
FB_PX_M = 610.0
SIGMA_D_PX = 0.25
MAST_M = 1.9


@dataclass(frozen=True)
class Terrain:
    """Height u(e, n), metres: a tilt, a gentle swell and Gaussian rocks (e, n, radius, height)."""

    rocks: np.ndarray  # (k, 4)
    tilt: tuple[float, float] = (0.02, -0.01)

    def height(self, e: np.ndarray, n: np.ndarray) -> np.ndarray:
        h = self.tilt[0] * e + self.tilt[1] * n + 0.05 * np.sin(0.7 * e) * np.cos(0.5 * n)
        for re, rn, radius, rh in self.rocks:
            h = h + rh * np.exp(-((e - re) ** 2 + (n - rn) ** 2) / (2.0 * (radius / 2.0) ** 2))
        return h


def rocky_terrain(seed: int = 0, count: int = 25, extent: float = 14.0) -> Terrain:
    rng = np.random.default_rng(seed)
    e = rng.uniform(-extent, extent, count)
    n = rng.uniform(-extent, extent, count)
    keep = np.hypot(e, n) > 2.5
    radius = rng.uniform(0.25, 0.6, count)
    rocks = np.column_stack([e, n, radius, 0.6 * radius])[keep]
    return Terrain(rocks)


def cast_view(
    terrain: Terrain,
    azimuth_deg: float,
    *,
    seed: int = 0,
    fov_deg: float = 80.0,
    rows: int = 90,
    cols: int = 160,
    max_range: float = 16.0,
    sigma_d: float = SIGMA_D_PX,
    centre: tuple[float, float] = (0.0, 0.0),
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Cast a view; return noisy points (N, 3), range σ (N,), true hits (N, 3), camera centre (3,).

    Azimuth is clockwise from north (n axis) in the (e, n) plane; rays span ``fov_deg`` in
    azimuth and depression angles from 5° to 60° below the horizon.
    """
    rng = np.random.default_rng(seed)
    cam = np.array([centre[0], centre[1], MAST_M + float(terrain.height(np.array(centre[0]), np.array(centre[1])))])
    az = np.radians(azimuth_deg + np.linspace(-fov_deg / 2, fov_deg / 2, cols))
    dep = np.radians(np.geomspace(5.0, 60.0, rows))
    aa, dd = np.meshgrid(az, dep)
    dirs = np.stack([np.sin(aa) * np.cos(dd), np.cos(aa) * np.cos(dd), -np.sin(dd)], -1).reshape(-1, 3)
    t = np.full(dirs.shape[0], np.nan)
    step = 0.1  # thinner than any rock (radius >= 0.25 m), then bisected
    alive = np.arange(dirs.shape[0])
    for s in np.arange(0.3, max_range * 1.2, step):
        p = cam + dirs[alive] * s
        below = p[:, 2] <= terrain.height(p[:, 0], p[:, 1])
        if below.any():
            idx = alive[below]
            lo, hi = np.full(idx.size, s - step), np.full(idx.size, s)
            for _ in range(14):  # bisection to ~0.01 mm
                mid = 0.5 * (lo + hi)
                q = cam + dirs[idx] * mid[:, None]
                inside = q[:, 2] <= terrain.height(q[:, 0], q[:, 1])
                hi, lo = np.where(inside, mid, hi), np.where(inside, lo, mid)
            t[idx] = 0.5 * (lo + hi)
            alive = alive[~below]
        if alive.size == 0:
            break
    hit = np.isfinite(t) & (t <= max_range)
    true = cam + dirs[hit] * t[hit, None]
    r = t[hit]
    sigma_r = r**2 * sigma_d / FB_PX_M
    noisy = cam + dirs[hit] * (r + rng.normal(0.0, 1.0, r.size) * sigma_r)[:, None]
    return noisy, sigma_r, true, cam


def view_points(
    terrain: Terrain, azimuth_deg: float, *, pair_id: str, frame: str = "rover(site=1,drive=1)", **kwargs: object
) -> FramePoints:
    """One view's noisy points as a FramePoints in ``frame`` (grey colours)."""
    noisy, sigma, _, cam = cast_view(terrain, azimuth_deg, **kwargs)  # type: ignore[arg-type]
    colors = np.full((noisy.shape[0], 3), 128, dtype=np.uint8)
    return FramePoints(pair_id, noisy, sigma, colors, cam, frame, {"site": 1, "drive": 1})
