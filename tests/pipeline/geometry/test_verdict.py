"""The print verdict on closed and open boxes."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from services.worker.pipeline.geometry.verdict import check_printable
from tests.utils.meshes import assert_printable


def test_check_printable_accepts_a_box_and_rejects_an_open_box():
    box = trimesh.creation.box(extents=(10.0, 20.0, 5.0))
    report = check_printable(np.asarray(box.vertices), np.asarray(box.faces, dtype=np.int64))
    assert_printable(report)
    assert report["volume_mm3"] == pytest.approx(1000.0)
    assert report["bbox_mm"] == pytest.approx([10.0, 20.0, 5.0])
    assert report["euler_number"] == 2
    open_box = check_printable(np.asarray(box.vertices), np.asarray(box.faces[:-1], dtype=np.int64))
    assert not open_box["watertight"]
    assert open_box["manifold_status"] != "NoError"
