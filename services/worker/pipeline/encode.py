"""Byte encoders of the job's files: ASCII number tables (OBJ, 3MF) and PNG images.

Owns :func:`text_table` (rows of literal text and numbers, every digit computed on whole
columns: no per-number Python formatting, which made text formatting most of the export stage),
:class:`MeshText` (the digits OBJ and 3MF share, computed once per mesh) and :func:`write_png`
(through OpenCV's libpng).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from services.worker.pipeline.checks import check_shape
from services.worker.pipeline.types import Mesh
from shared.errors import InputError

__all__ = ["Digits", "MeshText", "mesh_text", "palette_digits", "text_table", "write_png"]


def write_png(path: str | Path, rgb: npt.NDArray[np.uint8]) -> None:
    """Write an 8-bit RGB image as a PNG: rows unfiltered, deflated at level 1 (OpenCV's libpng).

    Pillow's encoder tries five row filters per row before deflating, which was half its time
    on the preview and the disparity map; unfiltered rows at level 1 decode to the same pixels
    in about half the time, in a file of about the same size (a few % either way).

    Parameters
    ----------
    path : str or Path
    rgb : (H, W, 3) uint8
    """
    import cv2

    check_shape(rgb, ("H", "W", 3), "rgb")
    flags = [cv2.IMWRITE_PNG_COMPRESSION, 1, cv2.IMWRITE_PNG_FILTER, cv2.IMWRITE_PNG_FILTER_NONE]
    # OpenCV stores BGR: cvtColor swaps the channels ~15× faster than copying a reversed view.
    ok, data = cv2.imencode(".png", cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2BGR), flags)
    if not ok:
        raise InputError(f"could not encode a {rgb.shape[1]}x{rgb.shape[0]} PNG")
    Path(path).write_bytes(data.tobytes())


#: A column's ASCII digits from :func:`_number_ascii`: (w, n) uint8, right-aligned, 0-padded above.
Digits = npt.NDArray[np.uint8]


@dataclass(frozen=True)
class MeshText:
    """The digits OBJ and 3MF share: vertex coordinates and vertex indices.

    Coordinates to 5 decimals (0.01 µm in millimetres); indices for faces 0-based in 3MF,
    1-based in OBJ (and the 3MF material numbers).
    """

    coords: list[Digits]  # x, y, z
    numbers: Digits  # (w, n + 1): the digits of 0 .. n for a mesh of n vertices

    def indices(self, values: np.ndarray, *, plus: int = 0) -> Digits:
        """Return the digits of integers ``values + plus`` in 0 .. n: table columns, not a pass per digit place."""
        digits: Digits = self.numbers[:, plus:].take(values, axis=1)
        return digits


def mesh_text(mesh: Mesh) -> MeshText:
    """Return the digits of a mesh's coordinates (to 5 decimals) and of 0 .. n_vertices."""
    v = mesh.vertices
    return MeshText([_number_ascii(v[:, k], 5) for k in range(3)], _number_ascii(np.arange(mesh.n_vertices + 1), 0))


def palette_digits(palette: np.ndarray, index: np.ndarray, decimals: int) -> Digits:
    """Return the digits of ``palette[index]`` (as :func:`text_table` writes them), computed on the palette only.

    For a column of a few distinct values (colours).  Padded to the widest palette entry, which
    :func:`text_table` drops with the rest of the padding: the same text as the column's own.
    """
    digits: Digits = _number_ascii(np.asarray(palette), decimals).take(index, axis=1)
    return digits


def text_table(parts: Sequence[str], columns: Sequence[tuple[np.ndarray, int] | Digits]) -> bytes:
    """Format rows ``parts[0] c0 parts[1] c1 … parts[k]`` as ASCII, all rows at once.

    Each column ``(values (n,), decimals)`` is written as ``%.{decimals}f`` would (``decimals``
    0: an integer), shortest form; a value that rounds to zero is written unsigned.  A column may
    also be given as its :data:`Digits` already (a column two files share).  Digits are
    computed on whole columns (one vectorised pass per digit place) instead of by Python's
    ``%`` per number, which made text formatting most of the export stage (3–4× faster).

    Returns
    -------
    bytes
        The rows, concatenated.
    """
    if len(parts) != len(columns) + 1:
        raise ValueError("need one more literal part than columns")
    digits = [c if isinstance(c, np.ndarray) else _number_ascii(np.asarray(c[0]), c[1]) for c in columns]
    n = int(digits[0].shape[1]) if digits else 0
    if n == 0:
        return b""
    blocks = [_literal(parts[0], n)]
    for column, part in zip(digits, parts[1:], strict=True):
        blocks += [column, _literal(part, n)]
    table = np.concatenate(blocks, axis=0)  # (width, n), 0 = padding
    # Row-major bytes, padding dropped by bytes.translate (C, no boolean mask): ~⅓ faster.
    return table.T.tobytes().translate(None, b"\x00")


def _literal(text: str, n: int) -> np.ndarray:
    raw = np.frombuffer(text.encode("ascii"), dtype=np.uint8)
    return np.broadcast_to(raw[:, None], (raw.size, n))


def _number_ascii(values: np.ndarray, decimals: int) -> Digits:
    """(n,) numbers → (w, n) uint8: column j holds number j's ASCII, right-aligned, 0-padded above."""
    scaled = np.abs(np.asarray(values, dtype=np.float64)) * 10.0**decimals
    if scaled.size and not (np.isfinite(scaled).all() and scaled.max() < 2.0**63):
        raise InputError("cannot write non-finite or huge coordinates as text")
    rounded = np.rint(scaled)
    largest = int(rounded.max()) if rounded.size else 0
    q: npt.NDArray[np.unsignedinteger[Any]] = rounded.astype(np.uint32 if largest < 2**32 else np.uint64)
    n_digits = max(decimals + 1, len(str(largest)))
    width = 1 + n_digits + (1 if decimals else 0)  # sign, digits, point
    out = np.zeros((width, q.shape[0]), dtype=np.uint8)
    length = np.zeros(q.shape[0], dtype=np.int64)  # characters written per number
    rest, row, ten = q, width - 1, np.asarray(10, dtype=q.dtype)
    for place in range(n_digits):
        if decimals and place == decimals:
            out[row] = ord(".")
            length += 1
            row -= 1
        quotient = rest // ten
        digit = (rest - quotient * ten).astype(np.uint8) + ord("0")
        if place <= decimals:  # decimals and the units digit are always written
            out[row] = digit
            length += 1
        else:
            present = rest > 0
            out[row] = np.where(present, digit, 0)
            length += present
        rest, row = quotient, row - 1
    negative = np.flatnonzero((values < 0) & (q > 0))
    out[width - 1 - length[negative], negative] = ord("-")
    return out
