"""The byte encoders (encode.py): number tables as printf would write them, PNGs any decoder reads."""

from __future__ import annotations

import re
from pathlib import Path

import cv2
import numpy as np
import pytest
from PIL import Image

from services.worker.pipeline.encode import mesh_text, text_table, write_png
from services.worker.pipeline.types import Mesh
from shared.errors import InputShapeError


@pytest.mark.parametrize("seed", range(5))
def test_text_table_formats_as_printf_would(seed: int) -> None:
    rng = np.random.default_rng(seed)
    scale = 10.0 ** rng.integers(-3, 5)
    v = (rng.random((2000, 3)) - 0.3) * scale
    ints = rng.integers(0, 10 ** rng.integers(1, 9), (2000, 2))
    got = text_table(
        ["v ", " ", " ", " i=", ",", "\n"],
        [(v[:, 0], 5), (v[:, 1], 4), (v[:, 2], 1), (ints[:, 0], 0), (ints[:, 1], 0)],
    ).decode("ascii")
    rows = [(*v[k], *ints[k]) for k in range(len(v))]
    # printf writes "-0.0" for tiny negatives; the table writes an unsigned zero.
    printf = "".join("v %.5f %.4f %.1f i=%d,%d\n" % r for r in rows)  # noqa: UP031 (printf is the reference)
    want = re.sub(r"-(0\.0+)(?=[ \n])", r"\1", printf)
    assert got == want
    assert text_table(["x"], []) == b""


def test_mesh_text_index_digits_are_the_numbers_columns() -> None:
    rng = np.random.default_rng(7)
    mesh = Mesh(rng.random((1234, 3)) * 100, rng.integers(0, 1234, (2000, 3)), np.ones(1234, dtype=bool))
    text = mesh_text(mesh)
    faces = mesh.faces + 1  # as the OBJ writes them
    by_table = text_table(["f ", " ", " ", "\n"], [text.indices(faces[:, k]) for k in range(3)])
    by_digits = text_table(["f ", " ", " ", "\n"], [(faces[:, k], 0) for k in range(3)])
    assert by_table == by_digits
    assert text_table(["v ", "\n"], [text.coords[0]]) == text_table(["v ", "\n"], [(mesh.vertices[:, 0], 5)])


@pytest.mark.parametrize("shape", [(1, 1), (37, 53), (64, 3)])
def test_write_png_decodes_to_the_same_pixels(shape: tuple[int, int], tmp_path: Path) -> None:
    rgb = np.random.default_rng(shape[0]).integers(0, 256, size=(*shape, 3), dtype=np.uint8)
    write_png(tmp_path / "image.png", rgb)
    with Image.open(tmp_path / "image.png") as image:
        assert image.mode == "RGB" and image.size == (shape[1], shape[0])
        np.testing.assert_array_equal(np.asarray(image), rgb)
    # An independent decoder (OpenCV's libpng) reads the same pixels, checksums included.
    np.testing.assert_array_equal(cv2.imread(str(tmp_path / "image.png"))[:, :, ::-1], rgb)


def test_exception_write_png_needs_an_rgb_image(tmp_path: Path) -> None:
    with pytest.raises(InputShapeError):
        write_png(tmp_path / "grey.png", np.zeros((4, 4), dtype=np.uint8))
