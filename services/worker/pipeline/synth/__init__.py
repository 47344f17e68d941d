"""Synthetic Mars stereo scenes with exactly known geometry.

A procedural terrain (:mod:`.terrain`: fBm relief, craters, rocks, ripples, slope) with a
Mars-like albedo (:mod:`.texture`) is ray-cast (:mod:`.render`) through a rectified pinhole
stereo rig on a mast: the study's camera by default, or a Navcam-like one.  The result carries
the images, the left view's true depth and disparity, and the true surface mesh in the left
camera frame — the embedded demo scene and the test data for end-to-end accuracy.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Literal

import numpy as np
import numpy.typing as npt

from services.worker.pipeline.checks import check_shape
from services.worker.pipeline.jsonio import write_json
from services.worker.pipeline.params import SynthParams
from services.worker.pipeline.synth.noise import layered_noise, smoothstep
from services.worker.pipeline.synth.render import (
    RadianceFn,
    Rig,
    StereoRender,
    ground_region,
    make_rig,
    render_stereo,
    to_sensor,
)
from services.worker.pipeline.synth.scatter import CRATER_COLUMNS
from services.worker.pipeline.synth.terrain import (
    FEATURES,
    N_TILES,
    TILE_SIZE,
    Terrain,
    crater_field,
    fan_grid,
    ground_height,
    ripple_field,
    sample_terrain,
    surface_height,
    vertex_normals,
)
from services.worker.pipeline.synth.texture import Texture, albedo, sample_texture
from shared.errors import InputError, StageError
from shared.schemas import STUDY_CALIBRATION, Calibration

__all__ = ["FEATURES", "NAVCAM_CALIBRATION", "SyntheticScene", "make_scene", "write_scene"]

#: MSL Navcam: 1024 × 1024 px over a 45° field of view, so fx = 512 / tan 22.5° ≈ 1236.1 px;
#: stereo baseline 42.4 cm (Maki et al. 2012, "The Mars Science Laboratory Engineering Cameras").
NAVCAM_CALIBRATION = Calibration(
    fx=512.0 / math.tan(math.radians(22.5)),
    fy=512.0 / math.tan(math.radians(22.5)),
    cx=511.5,
    cy=511.5,
    baseline_m=0.424,
    width=1024,
    height=1024,
)

Rigs = Literal["study", "navcam"]


@dataclass(frozen=True)
class SyntheticScene:
    """A rendered stereo pair with its ground truth.

    Attributes
    ----------
    left, right : (H, W) uint8
        Rectified grey images.
    disparity_gt : (H, W) float32, pixels
        Left-view disparity fx·B/z, NaN where no surface or not visible in the right view.
    depth_gt : (H, W) float32, metres
        Depth along the optical axis of the left view, NaN where the ray meets no terrain.
    surface_vertices : (n, 3) float64, metres
        True terrain surface in the left camera frame (x = (u−cx)·z/fx right,
        y = −(v−cy)·z/fy up, z forward), cropped to the left view's frustum.
    surface_faces : (m, 3) int64
        Its triangles, wound so the right-hand-rule normal points up (along ``up``).
    calib : Calibration
        The rig's calibration.
    up : (3,) float64
        Gravity up (the height field's z axis) in camera coordinates, unit length.
    info : dict
        Seed, rig pose, sun, terrain parameters and ground-truth ranges (JSON-friendly).
    """

    left: npt.NDArray[np.uint8]
    right: npt.NDArray[np.uint8]
    disparity_gt: npt.NDArray[np.float32]
    depth_gt: npt.NDArray[np.float32]
    surface_vertices: npt.NDArray[np.float64]
    surface_faces: npt.NDArray[np.int64]
    calib: Calibration
    up: npt.NDArray[np.float64]
    info: dict[str, Any]

    def __post_init__(self) -> None:
        check_shape(self.left, (self.calib.height, self.calib.width), "left")
        check_shape(self.right, (self.calib.height, self.calib.width), "right")
        check_shape(self.disparity_gt, (self.calib.height, self.calib.width), "disparity_gt")
        check_shape(self.depth_gt, (self.calib.height, self.calib.width), "depth_gt")
        check_shape(self.surface_vertices, ("N", 3), "surface_vertices")
        check_shape(self.surface_faces, ("M", 3), "surface_faces")
        check_shape(self.up, (3,), "up")


def make_scene(
    seed: int = 0,
    *,
    calib: Calibration = STUDY_CALIBRATION,
    rig: Rigs = "study",
    features: Sequence[str] = FEATURES,
    params: SynthParams | None = None,
) -> SyntheticScene:
    """Generate and render a synthetic Mars stereo scene.

    Parameters
    ----------
    seed : int
        Non-negative seed; the same seed (and arguments) gives identical arrays.
    calib : Calibration
        Intrinsics and baseline.  With ``rig="navcam"`` the study's default is replaced by
        :data:`NAVCAM_CALIBRATION`; pass any other calibration to override either rig's.
    rig : {"study", "navcam"}
        Mounting: the study's camera at 1.5 m, or a Navcam-like mast at 1.9 m
        (``SynthParams.study_height_m`` / ``navcam_height_m``); both pitched so the top row
        looks ``top_depression_deg`` below the horizon.
    features : sequence of str
        Subset of ``("craters", "rocks", "ripples", "slope")``; fBm relief is always present.
        Dropping a feature leaves the rest of the scene unchanged.
    params : SynthParams, optional
        Generator knobs (defaults: ``SynthParams()``).

    Returns
    -------
    SyntheticScene

    Raises
    ------
    InputError
        Unknown rig or feature, negative seed, or a calibration too wide for the rig.
    """
    params = params or SynthParams()
    if rig not in ("study", "navcam"):
        raise InputError(f"unknown synthetic rig {rig!r}; choose 'study' or 'navcam'", rig=rig)
    unknown = [f for f in features if f not in FEATURES]
    if unknown:
        raise InputError(
            f"unknown terrain feature(s) {unknown}; choose from {list(FEATURES)}", features=list(features)
        )
    if seed < 0:
        raise InputError(f"seed must be non-negative, got {seed}", seed=seed)
    if rig == "navcam" and calib == STUDY_CALIBRATION:
        calib = NAVCAM_CALIBRATION
    height = params.study_height_m if rig == "study" else params.navcam_height_m

    rng = np.random.default_rng(seed)
    flat_rig = make_rig(calib, height, params.top_depression_deg)
    region = ground_region(flat_rig, params.mesh_cell_px)
    terrain = sample_terrain(rng, region, features, params)
    texture = sample_texture(rng, N_TILES, TILE_SIZE)
    sun_elev = np.radians(rng.uniform(*params.sun_elevation_deg))
    # Side light (50–140° off the view azimuth, either side) shows relief and shadows.
    sun_az = np.radians(rng.uniform(50.0, 140.0)) * rng.choice([-1.0, 1.0])
    sun = np.array([np.cos(sun_elev) * np.sin(sun_az), np.cos(sun_elev) * np.cos(sun_az), np.sin(sun_elev)])

    origin = np.zeros(1)
    ground_z = float(ground_height(terrain, origin, origin, 2.0 * region.spacing(np.full(1, region.y_min)))[0])
    cam = replace(flat_rig, ground_z=ground_z)

    x, y, faces = fan_grid(region)
    spacing = region.spacing(y)
    vertices, attributes = surface_mesh(terrain, texture, x, y, faces, spacing)
    radiance = radiance_fn(terrain, texture, sun, params.ambient)
    in_left, in_right = _in_frustum(cam, vertices, 0.0), _in_frustum(cam, vertices, calib.baseline_m)
    rendered = render_stereo(
        vertices, faces, attributes, spacing, sun, cam, radiance, params, in_view=in_left | in_right
    )
    left, right = to_sensor(rendered, rng, params)

    surf_v, surf_f = _crop_to_view(cam, vertices, faces, in_left)
    info = _scene_info(seed, rig, features, cam, terrain, sun_elev, sun_az, rendered, surf_v, surf_f)
    return SyntheticScene(
        left=left,
        right=right,
        disparity_gt=rendered.disparity,
        depth_gt=rendered.depth,
        surface_vertices=surf_v,
        surface_faces=surf_f,
        calib=calib,
        up=cam.up,
        info=info,
    )


def surface_mesh(
    terrain: Terrain,
    texture: Texture,
    x: npt.NDArray[np.float64],
    y: npt.NDArray[np.float64],
    faces: npt.NDArray[np.int64],
    spacing: npt.NDArray[np.float64],
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """Lift grid vertices onto the terrain and compute the attributes :func:`radiance_fn` reads.

    Parameters
    ----------
    terrain, texture : Terrain, Texture
        The scene.
    x, y : (n,) float64, metres
        Ground coordinates of the grid vertices.
    faces : (m, 3) int64
        The grid's triangles (counter-clockwise from above).
    spacing : (n,) float64, metres
        Grid spacing at each vertex (detail finer than twice it fades out).

    Returns
    -------
    vertices : (n, 3) float64, metres
    attributes : (n, 8) float64
        Unit normal, rock flag, rock tone, dust, ripple trough, crater floor.
    """
    z, rock, tone = surface_height(terrain, x, y, 2.0 * spacing)
    vertices = np.column_stack([x, y, z])
    normals = vertex_normals(vertices, faces)
    # Smooth albedo modulations are evaluated per vertex and interpolated, like the normals.
    dust = layered_noise(terrain.tiles, texture.dust, x, y)
    trough = np.zeros_like(x)
    if terrain.ripple.size:
        profile, patch = ripple_field(terrain, x, y)
        trough = (1.0 - profile) * patch * np.clip(terrain.ripple[0] / (2.0 * spacing) - 1.0, 0.0, 1.0)
    floor = smoothstep(0.0, 1.0, crater_field(terrain, x, y)[1])
    return vertices, np.column_stack([normals, rock, tone, dust, trough, floor])


def radiance_fn(terrain: Terrain, texture: Texture, sun: npt.NDArray[np.float64], ambient: float) -> RadianceFn:
    """Radiance of surface points: albedo × (sky light + Lambertian sun light where lit)."""

    def radiance(
        points: npt.NDArray[np.float64], attrs: npt.NDArray[np.float64], footprint: npt.NDArray[np.float64]
    ) -> npt.NDArray[np.float64]:
        normal, lit = attrs[:, :3], attrs[:, 8]
        a = albedo(
            texture,
            terrain.tiles,
            points[:, 0],
            points[:, 1],
            footprint,
            n_up=normal[:, 2],
            rock=attrs[:, 3],
            tone=attrs[:, 4],
            dust=attrs[:, 5],
            trough=attrs[:, 6],
            floor=attrs[:, 7],
        )
        # Skylight comes from the upper hemisphere: a surface facing up sees all of it.
        sky = ambient * (0.5 + 0.5 * normal[:, 2])
        direct = (1.0 - ambient) * np.maximum(normal @ sun, 0.0) * lit
        return np.asarray(a * (sky + direct), dtype=np.float64)

    return radiance


def _in_frustum(cam: Rig, vertices: npt.NDArray[np.float64], shift_m: float) -> npt.NDArray[np.bool_]:
    """Vertices (ground frame) projecting within 2 px of the image of the camera ``shift_m`` right of the left one."""
    cal = cam.calib
    pc = cam.to_camera(vertices)
    z = np.where(pc[:, 2] > 1e-6, pc[:, 2], np.nan)
    with np.errstate(invalid="ignore"):
        u = cal.cx + cal.fx * (pc[:, 0] - shift_m) / z
        v = cal.cy - cal.fy * pc[:, 1] / z
        return np.asarray((u >= -2) & (u <= cal.width + 1) & (v >= -2) & (v <= cal.height + 1))


def _crop_to_view(
    cam: Rig, vertices: npt.NDArray[np.float64], faces: npt.NDArray[np.int64], inside: npt.NDArray[np.bool_]
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.int64]]:
    """Return the mesh in the left camera frame, keeping faces with a vertex ``inside`` the left frustum."""
    kept = faces[inside[faces].any(axis=1)]
    used, inverse = np.unique(kept.ravel(), return_inverse=True)
    # The ground→camera map is a reflection (det −1: the camera frame is left-handed), so the
    # winding is reversed to keep right-hand-rule normals pointing up.
    new_faces = inverse.reshape(-1, 3)[:, [0, 2, 1]].astype(np.int64)
    return cam.to_camera(vertices[used]), new_faces


def _scene_info(
    seed: int,
    rig: str,
    features: Sequence[str],
    cam: Rig,
    terrain: Terrain,
    sun_elev: float,
    sun_az: float,
    rendered: StereoRender,
    surf_v: npt.NDArray[np.float64],
    surf_f: npt.NDArray[np.int64],
) -> dict[str, Any]:
    """JSON-friendly description of the scene (ground frame: x right, y forward, z up)."""
    disp, depth = rendered.disparity, rendered.depth
    finite_d, finite_z = disp[np.isfinite(disp)], depth[np.isfinite(depth)]
    craters = [dict(zip(CRATER_COLUMNS, map(float, row), strict=True)) for row in terrain.craters]
    ripple = None
    if terrain.ripple.size:
        ripple = {
            "wavelength_m": float(terrain.ripple[0]),
            "half_height_m": float(terrain.ripple[1]),
            "crest_normal_azimuth_deg": float(np.degrees(terrain.ripple[2])),
        }
    return {
        "seed": seed,
        "rig": rig,
        "features": list(features),
        "camera_height_m": cam.height_m,
        "pitch_deg": float(np.degrees(cam.pitch_rad)),
        "ground_to_camera": cam.ground_to_camera().tolist(),
        "sun_elevation_deg": float(np.degrees(sun_elev)),
        "sun_azimuth_deg": float(np.degrees(sun_az)),
        "slope_deg": float(np.degrees(np.arctan(np.hypot(*terrain.slope)))),
        "craters": craters,
        "rocks": int(terrain.rocks.shape[0]),
        "ripples": ripple,
        "surface": {"vertices": int(surf_v.shape[0]), "faces": int(surf_f.shape[0])},
        "disparity_px": [float(finite_d.min()), float(finite_d.max())] if finite_d.size else None,
        "depth_m": [float(finite_z.min()), float(finite_z.max())] if finite_z.size else None,
        "valid_disparity_fraction": float(finite_d.size / disp.size),
    }


def write_scene(scene: SyntheticScene, out_dir: Path) -> dict[str, Path]:
    """Write a scene's files.

    Parameters
    ----------
    scene : SyntheticScene
        The scene.
    out_dir : Path
        Directory (created if needed).

    Returns
    -------
    dict of str to Path
        ``left``, ``right`` (8-bit PNG), ``calib`` (the study's JSON format),
        ``disparity_gt``, ``depth_gt`` (float32 .npy, NaN unknown), ``surface_gt`` (binary PLY,
        left camera frame, metres), ``scene`` (JSON: ``info`` plus ``up``).

    Raises
    ------
    StageError
        If a file cannot be written.
    """
    import cv2
    import trimesh

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = {
        "left": out / "left.png",
        "right": out / "right.png",
        "calib": out / "calib.json",
        "disparity_gt": out / "disparity_gt.npy",
        "depth_gt": out / "depth_gt.npy",
        "surface_gt": out / "surface_gt.ply",
        "scene": out / "scene.json",
    }
    for key in ("left", "right"):
        if not cv2.imwrite(str(paths[key]), getattr(scene, key)):
            raise StageError(f"could not write {paths[key]}", stage="synth", path=str(paths[key]))
    write_json(paths["calib"], scene.calib.model_dump(mode="json", exclude_none=True))
    np.save(paths["disparity_gt"], scene.disparity_gt)
    np.save(paths["depth_gt"], scene.depth_gt)
    mesh = trimesh.Trimesh(scene.surface_vertices, scene.surface_faces, process=False)
    mesh.export(file_obj=str(paths["surface_gt"]), file_type="ply")
    write_json(paths["scene"], {**scene.info, "up": scene.up.tolist()})
    return paths
