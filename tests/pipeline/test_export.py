"""Mesh and point-cloud files: binary formats, colours, metadata, round trips."""

from __future__ import annotations

import zipfile
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
import trimesh
from lxml import etree
from PIL import Image

from services.worker.pipeline.export import (
    INFERRED_RGB,
    OBSERVED_RGB,
    colorize_disparity,
    load_mesh,
    write_3mf,
    write_disparity_png,
    write_obj,
    write_ply_mesh,
    write_ply_points,
    write_stl,
)
from services.worker.pipeline.printable.solid import heightfield_solid
from services.worker.pipeline.types import Mesh
from shared.errors import DegenerateGeometryError, InputError


@pytest.fixture
def solid() -> Mesh:
    """A 30 × 20 mm terrain block; the left half of the top observed, the rest inferred."""
    x, y = np.meshgrid(np.linspace(0, 1, 31), np.linspace(0, 1, 21))
    heights = 3.0 + 2.0 * np.sin(3 * x) * np.cos(2 * y)
    vertices, faces = heightfield_solid(heights, 1.0)
    observed = np.zeros(len(vertices), dtype=bool)
    observed[: heights.size] = vertices[: heights.size, 0] < 15.0
    return Mesh(vertices, faces, observed)


def volume(mesh: Mesh) -> float:
    return float(trimesh.Trimesh(mesh.vertices, mesh.faces, process=False).volume)


def load_trimesh(path: Path, **kwargs: Any) -> trimesh.Trimesh:
    loaded = trimesh.load(path, **kwargs)
    assert isinstance(loaded, trimesh.Trimesh)
    return loaded


def test_stl_is_binary_and_round_trips(tmp_path, solid):
    path = tmp_path / "m.stl"
    write_stl(path, solid)
    assert path.stat().st_size == 84 + 50 * solid.n_faces
    back = load_mesh(path)
    assert (back.n_vertices, back.n_faces) == (solid.n_vertices, solid.n_faces)
    assert volume(back) == pytest.approx(volume(solid), rel=1e-5)
    assert load_trimesh(path).is_watertight


def test_obj_colours_separate_observed_from_inferred(tmp_path, solid):
    path = tmp_path / "m.obj"
    write_obj(path, solid, header_lines=["Credit: NASA/JPL-Caltech", "job 42\nsecond line"])
    text = path.read_text()
    assert text.startswith("# Credit: NASA/JPL-Caltech\n# job 42\n# second line\n")
    first_v = next(line for line in text.splitlines() if line.startswith("v "))
    assert len(first_v.split()) == 7
    back = load_mesh(path)
    assert back.meta["observed_from"] == "colors"
    assert (back.n_vertices, back.n_faces) == (solid.n_vertices, solid.n_faces)
    assert np.array_equal(back.observed, solid.observed)
    assert volume(back) == pytest.approx(volume(solid), rel=1e-5)
    visual = load_trimesh(path, process=False).visual
    assert isinstance(visual, trimesh.visual.ColorVisuals)
    colours = visual.vertex_colors[:, :3].astype(int)
    assert np.abs(colours[solid.observed] - OBSERVED_RGB).max() <= 1
    assert np.abs(colours[~solid.observed] - INFERRED_RGB).max() <= 1


def test_3mf_is_a_valid_package_with_metadata_and_materials(tmp_path, solid):
    path = tmp_path / "m.3mf"
    meta = {"Title": "Gale crater <sol 100> & co", "Designer": "marsprint", "job_id": "abc"}
    write_3mf(path, solid, metadata=meta)
    with zipfile.ZipFile(path) as zf:
        assert {"[Content_Types].xml", "_rels/.rels", "3D/3dmodel.model"} <= set(zf.namelist())
        root = etree.fromstring(zf.read("3D/3dmodel.model"))
    ns = {"m": "http://schemas.microsoft.com/3dmanufacturing/core/2015/02"}
    assert root.get("unit") == "millimeter"
    found = {el.get("name"): el.text for el in root.findall("m:metadata", ns)}
    assert found == {"Title": meta["Title"], "Designer": "marsprint", "marsprint:job_id": "abc"}
    triangles = root.findall(".//m:triangle", ns)
    assert len(triangles) == solid.n_faces
    inferred = ~solid.observed[solid.faces].all(axis=1)
    assert [t.get("p1") for t in triangles] == ["1" if i else "0" for i in inferred]
    back = load_trimesh(path, force="mesh")
    assert len(back.faces) == solid.n_faces
    assert back.volume == pytest.approx(volume(solid), rel=1e-5)


def test_ply_mesh_and_points_round_trip(tmp_path, solid):
    path = tmp_path / "m.ply"
    write_ply_mesh(path, solid)
    back = load_mesh(path)
    assert np.array_equal(back.observed, solid.observed)
    assert np.allclose(back.vertices, solid.vertices, atol=1e-5)
    assert volume(back) == pytest.approx(volume(solid), rel=1e-5)
    points = np.random.default_rng(0).normal(size=(500, 3))
    write_ply_points(tmp_path / "p.ply", points)
    cloud = trimesh.load(tmp_path / "p.ply")
    assert isinstance(cloud, trimesh.PointCloud)
    assert np.allclose(np.asarray(cloud.vertices), points, atol=1e-6)


def test_point_cloud_is_not_a_mesh(tmp_path):
    write_ply_points(tmp_path / "p.ply", np.random.default_rng(1).normal(size=(50, 3)))
    with pytest.raises(InputError, match="no triangle mesh"):
        load_mesh(tmp_path / "p.ply")


def test_writers_refuse_meshes_without_faces(tmp_path):
    empty = Mesh(np.zeros((3, 3)), np.zeros((0, 3), dtype=np.int64), np.ones(3, dtype=bool))
    for writer, name in ((write_stl, "e.stl"), (write_3mf, "e.3mf")):
        with pytest.raises(DegenerateGeometryError, match="without faces"):
            writer(tmp_path / name, empty)


def test_3mf_is_deterministic(tmp_path, solid):
    write_3mf(tmp_path / "a.3mf", solid, metadata={"Title": "t"})
    write_3mf(tmp_path / "b.3mf", solid, metadata={"Title": "t"})
    assert (tmp_path / "a.3mf").read_bytes() == (tmp_path / "b.3mf").read_bytes()


def test_colorize_and_png(tmp_path: Path) -> None:
    d = np.tile(np.linspace(1, 50, 32, dtype=np.float32), (8, 1))
    d[:, :4] = np.nan
    d[0, 10] = -3.0
    rgb = colorize_disparity(d)
    assert rgb.shape == (8, 32, 3) and rgb.dtype == np.uint8
    assert (rgb[:, :4] == 0).all() and (rgb[0, 10] == 0).all()
    assert (rgb[1:, 4:].reshape(-1, 3).max(axis=1) > 0).all()
    # near (large disparity) and far ends get clearly different colours
    assert np.abs(rgb[3, 5].astype(int) - rgb[3, -1]).sum() > 100
    path = tmp_path / "d.png"
    write_disparity_png(path, d)
    assert np.array_equal(np.asarray(Image.open(path)), rgb)
    assert (colorize_disparity(np.full((3, 3), np.nan)) == 0).all()


def test_cv2_colormap_is_available() -> None:
    # write_disparity_png relies on OpenCV's turbo map (OpenCV ≥ 4.1).
    assert hasattr(cv2, "COLORMAP_TURBO")
