"""The study's way of running one job, re-implemented as its notes describe it (the speed baseline).

One 640 × 480 job the study's way (``../shared/paper-notes.md``, "Pipeline as the study ran it"):

1. **inputs** — grey, resized to 640 × 480 (``cv2.resize``), its fixed calibration;
2. **stereo** — OpenCV SGBM + WLS with its settings (the same OpenCV calls marsprint's
   ``sgbm-wls`` makes: this step was kept, not replaced);
3. **depth** — ``z = fx·B/d``, stride-2 back-projection, ``0.05 < z < 10`` m;
4. **clean-up** — open3d voxel down-sampling (0.006 × diagonal), statistical outliers (20, 2σ),
   a random cap at 30 000 points;
5. **Poisson** — open3d screened Poisson (depth 7, scale 1.2, 2 % density trim, crop): the
   same function the pipeline's ``poisson`` uses;
6. **printable** — trimesh repair, ``mesh.voxelized(pitch)`` (trimesh's subdivision voxeliser)
   at pitch = longest side / 220, ``fill``, marching cubes, largest component, OBJ export;
7. **metrics** — 5 000 area-weighted samples and the study's Chamfer / coverage / novelty with a
   per-point Python loop over KD-tree queries.

Steps 4, 6 and 7 are the ones marsprint replaced (vectorised clean-up, its own voxeliser,
one batched KD-tree query per direction); :func:`study_job` times every step so the speed
table can give the ratio per step as well as per job.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from services.worker.pipeline.completion import backproject, depth_from_disparity
from services.worker.pipeline.completion.pointset import poisson_mesh
from services.worker.pipeline.geometry.image import to_grey
from services.worker.pipeline.params import DEFAULT_PARAMS, CloudParams
from services.worker.pipeline.resources import StageClock
from services.worker.pipeline.stereo import compute_disparity
from shared.schemas import STUDY_CALIBRATION, Calibration, StereoMethod

__all__ = ["study_chamfer_loop", "study_cleanup", "study_job", "study_printable"]


def study_cleanup(points: np.ndarray, params: CloudParams = DEFAULT_PARAMS.cloud) -> np.ndarray:
    """The study's cloud clean-up with open3d.

    Parameters
    ----------
    points : (N, 3) float64, metres
    params : CloudParams
        Voxel fraction, outlier statistics, cap and its seed (the study's values by default).

    Returns
    -------
    cleaned : (M, 3) float64, metres
        ``M ≤ params.max_points`` (the study: 30 000).
    """
    import open3d as o3d

    p = params
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    diagonal = float(np.linalg.norm(points.max(axis=0) - points.min(axis=0)))
    pcd = pcd.voxel_down_sample(p.voxel_fraction * diagonal)
    pcd, _ = pcd.remove_statistical_outlier(nb_neighbors=p.outlier_neighbors, std_ratio=p.outlier_std_ratio)
    cloud = np.asarray(pcd.points)
    if cloud.shape[0] > p.max_points:
        cloud = cloud[np.random.default_rng(p.seed).choice(cloud.shape[0], p.max_points, replace=False)]
    return cloud


def study_printable(vertices: np.ndarray, faces: np.ndarray, out_path: Path, resolution: int = 220) -> dict[str, Any]:
    """The study's printable: trimesh repair, subdivision voxeliser, fill, marching cubes, LCC, OBJ.

    Parameters
    ----------
    vertices : (n, 3) float64, metres
    faces : (m, 3) int64
    out_path : Path
        OBJ written here.
    resolution : int
        Voxels along the longest bbox side (the study: 220).

    Returns
    -------
    dict
        ``vertices``, ``faces``, ``watertight``, ``pitch``.
    """
    import trimesh

    mesh = trimesh.Trimesh(vertices, faces, process=True)
    mesh.remove_unreferenced_vertices()
    trimesh.repair.fix_normals(mesh)  # type: ignore[no-untyped-call]
    trimesh.repair.fill_holes(mesh)
    pitch = float(mesh.extents.max()) / resolution
    solid = mesh.voxelized(pitch).fill().marching_cubes
    parts = solid.split(only_watertight=False)
    largest = max(parts, key=lambda m: len(m.faces)) if len(parts) else solid
    largest.export(out_path)
    return {
        "vertices": int(len(largest.vertices)),
        "faces": int(len(largest.faces)),
        "watertight": bool(largest.is_watertight),
        "pitch": pitch,
    }


def study_chamfer_loop(
    mesh_vertices: np.ndarray, mesh_faces: np.ndarray, reference: np.ndarray, samples: int = 5000, seed: int = 0
) -> dict[str, float]:
    """The study's fidelity metrics with its per-point Python loop over KD-tree queries.

    Parameters
    ----------
    mesh_vertices : (n, 3) float64, metres
    mesh_faces : (m, 3) int64
    reference : (R, 3) float64, metres
    samples : int
    seed : int

    Returns
    -------
    dict
        ``chamfer``, ``coverage``, ``novelty`` (the study's definitions, τ = 1 % diagonal).
    """
    import trimesh
    from scipy.spatial import cKDTree

    mesh = trimesh.Trimesh(mesh_vertices, mesh_faces, process=False)
    points, _ = trimesh.sample.sample_surface(mesh, samples, seed=seed)
    diagonal = float(np.linalg.norm(reference.max(axis=0) - reference.min(axis=0)))
    tau = DEFAULT_PARAMS.metrics.tau_fraction * diagonal
    ref_tree, mesh_tree = cKDTree(reference), cKDTree(points)
    # The study's loop, kept on purpose: this is the cost being measured.
    to_reference = [ref_tree.query(p)[0] for p in points]
    to_mesh = [mesh_tree.query(q)[0] for q in reference]
    return {
        "chamfer": (float(np.mean(to_reference)) + float(np.mean(to_mesh))) / diagonal,
        "coverage": float(np.mean(np.asarray(to_mesh) <= tau)),
        "novelty": float(np.mean(np.asarray(to_reference) > tau)),
    }


def study_job(
    left: np.ndarray, right: np.ndarray, out_dir: Path, calib: Calibration = STUDY_CALIBRATION
) -> dict[str, Any]:
    """Run one job the study's way and time every step.

    Parameters
    ----------
    left, right : (H, W) or (H, W, 3) uint8
        The pair as decoded (any size: resized to 640 × 480 as the study did).
    out_dir : Path
        Receives ``printable.obj``.
    calib : Calibration
        The study's fixed calibration by default (it used no other).

    Returns
    -------
    dict
        ``stages`` {name: {seconds, peak_rss_mb}}, ``total_seconds``, ``peak_rss_mb``,
        ``output`` (point count, Poisson and printable sizes, fidelity metrics) and ``arrays``
        (the raw ``points``, cleaned ``cloud``, Poisson ``vertices`` and ``faces``).
    """
    import cv2

    out_dir.mkdir(parents=True, exist_ok=True)
    clock = StageClock()
    size = (calib.width, calib.height)
    with clock.stage("inputs"):
        grey_l, grey_r = (np.asarray(cv2.resize(to_grey(img), size), dtype=np.float32) for img in (left, right))
    with clock.stage("stereo"):
        disparity = compute_disparity(grey_l, grey_r, StereoMethod.sgbm_wls, DEFAULT_PARAMS.stereo)
    with clock.stage("depth"):
        cloud_params = DEFAULT_PARAMS.cloud
        depth = depth_from_disparity(disparity, calib)
        points, _ = backproject(
            depth, calib, stride=cloud_params.stride, depth_range_m=(cloud_params.depth_min_m, cloud_params.depth_max_m)
        )
    with clock.stage("cleanup"):
        cloud = study_cleanup(points)
    with clock.stage("poisson"):
        vertices, faces = poisson_mesh(cloud, DEFAULT_PARAMS.completion)
    with clock.stage("printable"):
        printed = study_printable(vertices, faces, out_dir / "printable.obj")
    with clock.stage("metrics"):
        fidelity = study_chamfer_loop(vertices, faces, cloud)
    report = clock.report()
    report["output"] = {
        "points": int(cloud.shape[0]),
        "poisson_vertices": int(vertices.shape[0]),
        "poisson_faces": int(faces.shape[0]),
        "printable": printed,
        "fidelity": fidelity,
    }
    report["arrays"] = {"points": points, "cloud": cloud, "vertices": vertices, "faces": faces}
    return report
