"""Analytic terrain sheets, spheres and fragments seen from a rover camera, for the printable tests."""

from __future__ import annotations

import numpy as np
import trimesh

from services.worker.pipeline.params import DEFAULT_PARAMS
from services.worker.pipeline.types import Mesh

PARAMS = DEFAULT_PARAMS.printing
TILT = np.radians(30.0)
CAMERA_HEIGHT = 1.5
# World (x right, y forward, z up) axes expressed in the study's camera frame (x right, y up,
# z forward) for a camera 1.5 m up, pitched 30° down.
RIGHT = np.array([1.0, 0.0, 0.0])
WORLD_UP_IN_CAMERA = np.array([0.0, np.cos(TILT), -np.sin(TILT)])


def to_camera(points: np.ndarray) -> np.ndarray:
    forward = np.array([0.0, np.cos(TILT), -np.sin(TILT)])
    up = np.array([0.0, np.sin(TILT), np.cos(TILT)])
    d = points - np.array([0.0, 0.0, CAMERA_HEIGHT])
    return np.column_stack([d @ RIGHT, d @ up, d @ forward])


def grid_faces(nx: int, ny: int) -> np.ndarray:
    idx = np.arange(nx * ny).reshape(ny, nx)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel()
    return np.concatenate([np.column_stack([a, b, d]), np.column_stack([a, d, c])]).astype(np.int64)


def sine_sheet(nx: int = 121, ny: int = 81, amp: float = 0.05, observed_right: bool = False) -> Mesh:
    """A 2 m × 1.6 m full-period sine terrain (mean 0, min −amp), seen obliquely from 1.5 m."""
    xs, ys = np.linspace(-1.0, 1.0, nx), np.linspace(1.5, 3.1, ny)
    x, y = np.meshgrid(xs, ys)
    z = amp * np.sin(2 * np.pi * (x + 1.0) / 2.0) * np.cos(2 * np.pi * (y - 1.5) / 1.6)
    world = np.column_stack([x.ravel(), y.ravel(), z.ravel()])
    observed = world[:, 0] > 0 if observed_right else np.ones(len(world), dtype=bool)
    return Mesh(to_camera(world), grid_faces(nx, ny), observed)


def sheet_volume(size: float, base: float, amp: float, exaggeration: float) -> float:
    scale = size / 2.0  # longest side 2 m
    return (2.0 * scale) * (1.6 * scale) * (base + amp * scale * exaggeration)


def icosphere_mesh(radius: float = 0.5, centre: tuple[float, float, float] = (0.0, -0.3, 3.0)) -> Mesh:
    sphere = trimesh.creation.icosphere(subdivisions=4, radius=radius)
    vertices = np.asarray(sphere.vertices) + np.array(centre)
    return Mesh(vertices, np.asarray(sphere.faces, dtype=np.int64), np.ones(len(vertices), dtype=bool))


def fragments(seed: int = 0) -> Mesh:
    """Hundreds of small disjoint patches of a gently sloping sheet plus one far stray patch."""
    rng = np.random.default_rng(seed)
    sheet = sine_sheet(nx=101, ny=81, amp=0.03)
    faces = sheet.faces.reshape(2, -1, 3)
    # Keep random cells: at 45 % of cells the patches are small and mostly disjoint.
    keep = rng.random(faces.shape[1]) < 0.45
    kept = faces[:, keep].reshape(-1, 3)
    stray = np.array([[3.0, 9.0, 0.0], [3.05, 9.0, 0.0], [3.0, 9.05, 0.0]])
    vertices = np.concatenate([sheet.vertices, to_camera(stray)])
    n = sheet.n_vertices
    faces_all = np.concatenate([kept, [[n, n + 1, n + 2]]])
    return Mesh(vertices, faces_all, np.ones(len(vertices), dtype=bool))
