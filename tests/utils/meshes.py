"""Mesh fixtures shared by the geometry, printable and printability-metric tests."""

from __future__ import annotations

from typing import Any

import numpy as np

from services.worker.pipeline.printable.solid import heightfield_solid
from services.worker.pipeline.types import Mesh


def assert_printable(report: dict[str, Any]) -> None:
    assert report["watertight"] and report["edges_closed"]
    assert report["manifold_status"] == "NoError"
    assert report["winding_consistent"]
    assert report["components"] == 1
    assert report["volume_mm3"] > 0


def terrain_block(observed_left_of: float) -> Mesh:
    heights = np.full((11, 21), 5.0)
    vertices, faces = heightfield_solid(heights, 1.0)  # 20 × 10 mm top
    observed = np.zeros(len(vertices), dtype=bool)
    observed[: heights.size] = vertices[: heights.size, 0] <= observed_left_of
    return Mesh(vertices, faces, observed)
