"""Printability metrics on analytic solids."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from services.worker.pipeline.geometry.verdict import check_printable
from services.worker.pipeline.metrics.printability import printability_metrics
from services.worker.pipeline.types import Mesh
from tests.utils.meshes import terrain_block


def test_metrics_of_a_terrain_block():
    mesh = terrain_block(observed_left_of=20.0)
    metrics = printability_metrics(mesh, check_printable(mesh.vertices, mesh.faces))
    assert metrics["watertight"] is True
    assert metrics["volume_mm3"] == pytest.approx(20 * 10 * 5)
    assert metrics["bbox_mm"] == pytest.approx([20, 10, 5])
    assert (metrics["components"], metrics["lcc"]) == (1, 1.0)
    assert (metrics["vertices"], metrics["faces"]) == (mesh.n_vertices, mesh.n_faces)
    # Walls and base are never observed but do not count: the whole top is observed.
    assert metrics["inferred_fraction"] == 0.0


def test_missing_report_keys_are_recomputed_and_components_counted():
    a = trimesh.creation.box(extents=(10, 10, 10))
    b = trimesh.creation.box(extents=(10, 10, 10))
    b.apply_translation((30, 0, 0))
    both = trimesh.util.concatenate([a, b])
    assert isinstance(both, trimesh.Trimesh)
    vertices, faces = np.asarray(both.vertices), np.asarray(both.faces, dtype=np.int64)
    mesh = Mesh(vertices, faces, np.ones(len(vertices), dtype=np.bool_))
    metrics = printability_metrics(mesh, {})
    assert metrics["components"] == 2
    assert metrics["lcc"] == pytest.approx(0.5)
    assert metrics["volume_mm3"] == pytest.approx(2000.0)
    assert metrics == printability_metrics(mesh, check_printable(mesh.vertices, mesh.faces))


def test_repair_deviation_measures_how_far_the_print_moved_measured_points() -> None:
    from services.worker.pipeline.metrics.printability import repair_deviation
    from services.worker.pipeline.types import Mesh

    box = trimesh.creation.box(extents=(100.0, 80.0, 10.0))
    printable = Mesh(
        np.asarray(box.vertices, float), np.asarray(box.faces, np.int64), np.ones(len(box.vertices), bool)
    )
    rng = np.random.default_rng(0)
    on_top = np.column_stack([rng.uniform(-40, 40, 500), rng.uniform(-30, 30, 500), np.full(500, 5.0)])
    exact = repair_deviation(on_top, printable)
    assert exact["max_mm"] < 1e-4 and exact["within_0_5mm"] == 1.0
    lifted = repair_deviation(on_top + [0.0, 0.0, 2.0], printable)
    assert lifted["mean_mm"] == pytest.approx(2.0, abs=1e-4)
    assert lifted["within_0_5mm"] == 0.0
    assert repair_deviation(np.zeros((0, 3)), printable)["n_measured"] == 0
