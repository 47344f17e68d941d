"""The print verdict on closed and open boxes."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from services.worker.pipeline.geometry.verdict import check_printable, manifold_status
from services.worker.pipeline.printable.solid import heightfield_solid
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


def _status_cases() -> list[tuple[str, np.ndarray, np.ndarray]]:
    box = trimesh.creation.box(extents=(1.0, 1.0, 1.0))
    v, f = np.asarray(box.vertices), np.asarray(box.faces, dtype=np.int64)
    flipped = f.copy()
    flipped[0] = flipped[0, ::-1]
    nan_v = v.copy()
    nan_v[0, 0] = np.nan
    out_of_range = f.copy()
    out_of_range[0, 0] = 99
    # A second box sharing one vertical edge of the first: four faces on that edge, two each way.
    other = v + [1.0, 1.0, 0.0]
    shared = np.concatenate([v, other])
    f2 = f + 8
    for i in range(8, 16):
        for j in range(8):
            if np.allclose(shared[i], shared[j]):
                f2[f2 == i] = j
    return [
        ("box", v, f),
        ("open box", v, f[:-1]),
        ("flipped face", v, flipped),
        ("duplicated face", v, np.concatenate([f, f[:1]])),
        ("back-to-back pair added", v, np.concatenate([f, f[:1], f[:1, ::-1]])),
        ("edge shared by four faces", shared, np.concatenate([f, f2])),
        ("degenerate face added", v, np.concatenate([f, [[0, 0, 1]]])),
        ("non-finite vertex", nan_v, f),
        ("non-finite unreferenced vertex", np.concatenate([v, [[np.inf, 0.0, 0.0]]]), f),
        ("index out of range", v, out_of_range),
        ("open and non-finite", nan_v, f[:-1]),
        ("two boxes", np.concatenate([v, v + 3.0]), np.concatenate([f, f + 8])),
    ]


@pytest.mark.parametrize("case", range(12))
def test_manifold_status_agrees_with_manifold3d(case: int) -> None:
    import manifold3d

    name, vertices, faces = _status_cases()[case]
    mesh = manifold3d.Mesh64(
        vert_properties=np.ascontiguousarray(vertices, dtype=np.float64),
        tri_verts=np.ascontiguousarray(faces, dtype=np.uint64),
    )
    expected = manifold3d.Manifold(mesh).status().name
    assert manifold_status(vertices, faces) == expected, name
    assert check_printable(vertices, faces)["manifold_status"] == expected, name
    assert check_printable(vertices, faces, confirm=True)["manifold_status"] == expected, name


def test_verdict_on_a_height_grid_solid_matches_manifold3d() -> None:
    heights = 2.0 + np.add.outer(np.sin(np.linspace(0, 3, 17)), np.cos(np.linspace(0, 2, 23)))
    vertices, faces = heightfield_solid(heights, 0.5)
    fast, confirmed = check_printable(vertices, faces), check_printable(vertices, faces, confirm=True)
    assert_printable(fast)
    assert fast == confirmed
