"""preview.png: a shaded render of the requested size that shows the mesh and its tints."""

from __future__ import annotations

import numpy as np
import pytest
from matplotlib import image as mpimg

from services.worker.pipeline.preview import render_preview
from services.worker.pipeline.printable.solid import heightfield_solid
from services.worker.pipeline.types import Mesh
from shared.errors import DegenerateGeometryError, InputError


def block(observed_top: bool) -> Mesh:
    x, y = np.meshgrid(np.linspace(0, 1, 61), np.linspace(0, 1, 41))
    heights = 4.0 + 3.0 * np.exp(-((x - 0.5) ** 2 + (y - 0.5) ** 2) / 0.05)
    vertices, faces = heightfield_solid(heights, 2.0)
    observed = np.zeros(len(vertices), dtype=bool)
    observed[: heights.size] = observed_top
    return Mesh(vertices, faces, observed)


def test_preview_is_a_non_blank_png_of_the_requested_size(tmp_path):
    path = tmp_path / "preview.png"
    render_preview(block(True), path, size=(640, 480), title="Test block")
    img = mpimg.imread(path)[:, :, :3]
    assert img.shape == (480, 640, 3)
    assert img.std() > 0.05
    centre = img[180:300, 240:400].reshape(-1, 3)
    # Observed terrain is ochre: red clearly above blue in the middle of the frame.
    assert np.median(centre[:, 0] - centre[:, 2]) > 0.1


def test_inferred_terrain_is_tinted_blue_grey(tmp_path):
    path = tmp_path / "preview.png"
    render_preview(block(False), path, size=(400, 300))
    img = mpimg.imread(path)[:, :, :3]
    assert img.shape == (300, 400, 3)
    centre = img[110:190, 150:250].reshape(-1, 3)
    assert np.median(centre[:, 2] - centre[:, 0]) > 0.05


def test_preview_refuses_tiny_sizes_and_empty_meshes(tmp_path):
    with pytest.raises(InputError, match="too small"):
        render_preview(block(True), tmp_path / "p.png", size=(32, 32))
    empty = Mesh(np.zeros((3, 3)), np.zeros((0, 3), dtype=np.int64), np.ones(3, dtype=bool))
    with pytest.raises(DegenerateGeometryError, match="without faces"):
        render_preview(empty, tmp_path / "p.png")
