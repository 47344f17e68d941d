"""Mesh geometry: the inferred share of a terrain top."""

from __future__ import annotations

import pytest

from services.worker.pipeline.geometry.mesh import terrain_inferred_fraction
from tests.utils.meshes import terrain_block


def test_inferred_fraction_is_by_top_area():
    # Observed up to x = 5 of 20: five columns of cells observed, the next one half (its two
    # triangles have one and two observed corners of three).
    fraction = terrain_inferred_fraction(terrain_block(observed_left_of=5.0))
    assert fraction == pytest.approx(1 - 5.5 / 20)
    assert terrain_inferred_fraction(terrain_block(observed_left_of=-1.0)) == 1.0
