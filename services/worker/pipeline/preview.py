"""preview.png: an oblique, shaded view of the printable mesh, rendered without OpenGL.

A vectorised numpy z-buffer (the solid route's height rasteriser, pointed at the viewer)
renders the mesh orthographically at the output size; pixels get smooth Lambert shading
from a key and a fill light, terrain tinted observed (Mars ochre) or inferred (blue-grey) and the
walls and base in neutral stone.  Pillow then draws the title, legend, dimensions and a scale
bar (no matplotlib: its import and figure machinery cost more than the render).
Orthographic, so the bar is exact along the screen's horizontal.
"""

from __future__ import annotations

import importlib.util
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
from PIL import Image, ImageDraw

from services.worker.pipeline.encode import write_png
from services.worker.pipeline.export import INFERRED_RGB, OBSERVED_RGB, PLINTH_RGB
from services.worker.pipeline.geometry.mesh import row_lengths, terrain_inferred_fraction
from services.worker.pipeline.geometry.raster import top_faces
from services.worker.pipeline.types import BoolArray, FloatArray, IntArray, Mesh
from shared.errors import DegenerateGeometryError, InputError

__all__ = ["render_preview"]

#: Text, legend labels and scale bar: a warm off-white.
_TEXT_RGB = (232, 228, 222)
#: Pixels per typographic point at the 100 dpi the sizes were designed for.
_PX_PER_PT = 100 / 72
#: Walls and base (structure, neither observed nor inferred terrain).
_STRUCTURE_RGB = (150, 146, 140)
#: Azimuth (degrees, from the rover's line of sight toward the right) and elevation of the view.
_AZIMUTH_DEG = -32.0
_ELEVATION_DEG = 38.0
#: Key light from the front-left, high (a low sun raking across relief reads best), and a fill.
_KEY_LIGHT = np.array([-0.55, -0.45, 0.70])
_FILL_LIGHT = np.array([0.6, 0.3, 0.35])
#: Supersampling factor.  1: the terrain is Gouraud-shaded and a 0.4 mm grid cell spans ~2 px
#: at 1024 × 768, so 2×2 supersampling changed only silhouette steps, imperceptibly, for 3–4×
#: the render time (0.57 s vs 0.17 s on a 174k-face solid; the job's slowest stage).
_SUPERSAMPLE = 1


def render_preview(
    mesh: Mesh,
    path: str | Path,
    *,
    size: tuple[int, int] = (1024, 768),
    title: str | None = None,
    inferred_fraction: float | None = None,
) -> None:
    """Render a shaded oblique view of a printable mesh to a PNG.

    Parameters
    ----------
    mesh : Mesh
        Printable mesh, millimetres, z up (print frame).
    path : str or Path
        PNG to write.
    size : (width, height)
        Output size in pixels.
    title : str, optional
        Drawn at the top left.
    inferred_fraction : float, optional
        The terrain's inferred area fraction for the legend, when already measured (the
        report's ``printable.inferred_fraction``); computed from the mesh otherwise.

    Raises
    ------
    DegenerateGeometryError
        The mesh has no faces or no extent.
    InputError
        ``size`` is smaller than 64 × 64.
    """
    width, height = int(size[0]), int(size[1])
    if width < 64 or height < 64:
        raise InputError(f"preview size {width}x{height} is too small (at least 64x64)", size=[width, height])
    if mesh.n_faces == 0:
        raise DegenerateGeometryError("cannot render a mesh without faces", vertices=mesh.n_vertices)
    image, px_per_mm = _render(mesh, width, height)
    canvas = Image.fromarray(image, mode="RGB")
    draw = ImageDraw.Draw(canvas)
    # Type sizes as the earlier matplotlib layout: points at 100 dpi.
    font_px = max(8.0, height / 64) * _PX_PER_PT
    regular, bold = _font(font_px, bold=False), _font(font_px, bold=True)
    small = _font(0.85 * font_px, bold=False)
    line_y = 0.05 * height
    if title:
        draw.text((0.02 * width, line_y), title, fill=_TEXT_RGB, font=bold, anchor="lm")
        line_y += 1.6 * font_px
    dims = [np.ptp(mesh.vertices[:, k]) for k in range(3)]  # per column: ~8× faster than one ptp over axis 0
    draw.text(
        (0.02 * width, line_y), f"{dims[0]:.0f} × {dims[1]:.0f} × {dims[2]:.1f} mm",
        fill=_dimmed(canvas, (0.02 * width, line_y)), font=regular, anchor="lm",
    )  # fmt: skip
    inferred = terrain_inferred_fraction(mesh) if inferred_fraction is None else inferred_fraction
    observed_pct = 100.0 * (1.0 - inferred)
    _legend(
        draw,
        [
            (OBSERVED_RGB, f"observed terrain ({observed_pct:.0f} %)"),
            (INFERRED_RGB, f"inferred terrain ({100 - observed_pct:.0f} %)"),
            (_STRUCTURE_RGB, "sides and base" if mesh.plinth is None else "sides, base, plinth joining the pieces"),
        ],
        small,
        0.85 * font_px,
        (0.01 * width + 0.4 * font_px, 0.99 * height - 0.4 * font_px),
    )
    _scale_bar(draw, px_per_mm, width, height, small, 0.85 * font_px)
    write_png(path, np.asarray(canvas))


def _view_basis() -> tuple[FloatArray, FloatArray, FloatArray]:
    az, el = np.radians(_AZIMUTH_DEG), np.radians(_ELEVATION_DEG)
    heading = np.array([np.sin(az), np.cos(az), 0.0])
    forward = np.cos(el) * heading - np.sin(el) * np.array([0.0, 0.0, 1.0])
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, forward)
    return right, up, forward


def _render(mesh: Mesh, width: int, height: int) -> tuple[npt.NDArray[np.uint8], float]:
    """Return the (height, width, 3) uint8 image and the pixels per millimetre."""
    right, up, forward = _view_basis()
    verts = mesh.vertices
    sx, sy, depth = verts @ right, verts @ up, verts @ forward
    if np.ptp(sx) <= 0 or np.ptp(sy) <= 0:
        raise DegenerateGeometryError("mesh has no extent on screen", extent=np.ptp(verts, axis=0).tolist())
    ss = _SUPERSAMPLE
    w, h = width * ss, height * ss
    # Leave room for the title above and the legend / scale bar below.
    box_w, box_h = 0.92 * w, 0.70 * h
    px = min(box_w / np.ptp(sx), box_h / np.ptp(sy))
    cx, cy = w / 2, h * 0.53
    # Pixel coordinates (column, row) and height = toward the viewer, so "topmost" = nearest.
    screen = np.column_stack(
        [(sx - (sx.min() + sx.max()) / 2) * px + cx, -(sy - (sy.min() + sy.max()) / 2) * px + cy, -depth]
    )
    face_n = mesh.face_normals
    face_n = face_n / np.maximum(row_lengths(face_n), 1e-300)[:, None]
    # Back faces of a closed solid are never visible; culling them also skips the base's long
    # fan triangles, whose screen bounding boxes would dominate the rasteriser's work.
    front = np.flatnonzero(face_n @ forward < 0)
    # Row gathers by take along axis 0: the same rows, ~2.5× faster than fancy indexing.
    top = top_faces(screen, mesh.faces.take(front, axis=0), np.zeros(2), 1.0, (h, w))  # covered pixels only
    terrain = face_n[:, 2] > 1e-9
    vert_n = _vertex_normals(mesh.faces, face_n, mesh.n_vertices, terrain)

    # Gouraud shading: light and tint per vertex on the terrain (its 0.4 mm grid is a few
    # pixels per cell, indistinguishable from per-pixel normals), flat per face elsewhere.
    vert_rgb = _tint(mesh.observed, mesh.plinth) * _lambert(vert_n)[:, None]  # (n, 3)
    pix_face = front.take(top.face)
    # Interpolated from the first corner along the two edges (the rasteriser's own l1, l2, which
    # stray past [0, 1] by its 1e-9 inside tolerance only): half the time of normalised
    # barycentric weights through einsum, and the same 8-bit pixels but for a rare 1-level step.
    # Every pixel so (walls' and base's too: finite, then overwritten), not gathered to the
    # terrain's and scattered back: the same values per terrain pixel.
    l1 = np.clip(top.l1, 0.0, 1.0).astype(np.float32)[:, None]
    l2 = np.clip(top.l2, 0.0, 1.0).astype(np.float32)[:, None]
    corners = mesh.faces.take(pix_face, axis=0).T  # (3, p)
    # rgb0 + l1 · (rgb1 − rgb0) + l2 · (rgb2 − rgb0), in place in the gathered corner colours
    # (no fresh pixel-sized temporaries), the same float32 operations in the same order.
    shaded, edge1, edge2 = (vert_rgb.take(c, axis=0) for c in corners)
    edge1 -= shaded
    edge1 *= l1
    edge2 -= shaded
    edge2 *= l2
    shaded += edge1
    shaded += edge2
    # Flat shading where a pixel shows a wall or the base (a few % of the faces).
    structure = np.flatnonzero(~terrain.take(pix_face))
    flat = _lambert(face_n.take(pix_face.take(structure), axis=0))[:, None]
    shaded[structure] = (np.array(_STRUCTURE_RGB, dtype=np.float32) / 255.0) * flat

    # Background: a dark slate gradient that keeps the ochre the brightest thing in frame.
    rows = np.linspace(0.0, 1.0, h, dtype=np.float32)[:, None, None]
    top_rgb = np.array([0.11, 0.13, 0.16], dtype=np.float32)
    bottom_rgb = np.array([0.23, 0.25, 0.29], dtype=np.float32)
    background = top_rgb + (bottom_rgb - top_rgb) * rows  # (h, 1, 3)
    if ss == 1:
        # Straight to 8 bits: the background converted once per row, each covered pixel once,
        # instead of four passes over a float image (the same float32 operations per pixel).
        image = np.repeat(_to_8bit(background), w, axis=1)  # (h, w, 3): ~3× faster than a broadcast copy
        # Pixels as 3-byte items: one scatter of items, ~2.5× faster than of (k, 3) rows.
        image.reshape(-1).view("V3")[top.node] = _to_8bit(shaded, in_place=True).reshape(-1).view("V3")
        return image, float(px)
    fine = np.broadcast_to(background, (h, w, 3)).copy()
    fine.reshape(-1, 3)[top.node] = np.clip(shaded, 0.0, 1.0)
    return _to_8bit(fine.reshape(height, ss, width, ss, 3).mean(axis=(1, 3))), float(px / ss)


def _to_8bit(rgb: npt.NDArray[np.float32], *, in_place: bool = False) -> npt.NDArray[np.uint8]:
    """rint(clip(rgb, 0, 1) · 255) as uint8, in float32 (``in_place``: in ``rgb``'s own buffer)."""
    scaled = np.clip(rgb, 0.0, 1.0, out=rgb if in_place else None)
    scaled *= np.float32(255.0)
    out: npt.NDArray[np.uint8] = np.rint(scaled, out=scaled).astype(np.uint8)
    return out


def _vertex_normals(faces: IntArray, normals: FloatArray, n_vertices: int, counted: BoolArray) -> FloatArray:
    """Return the unit sums of the ``counted`` faces' normals at each vertex, (n, 3) float64 (0 where none)."""
    # bincount is ~10× faster than np.add.at.  The faces left out add exact zeros in place of
    # their normals (the same sums as over the counted faces alone: bincount's running sums
    # start at +0 and never turn −0) instead of two gathers of the counted faces and normals.
    corners = faces.ravel()
    out = np.column_stack(
        [
            np.bincount(corners, weights=np.repeat(np.where(counted, normals[:, c], 0.0), 3), minlength=n_vertices)
            for c in range(3)
        ]
    )
    unit: FloatArray = out / np.maximum(row_lengths(out), 1e-12)[:, None]
    return unit


def _lambert(normals: FloatArray) -> npt.NDArray[np.float32]:
    """Key + fill Lambert terms plus ambient for unit normals (m, 3)."""
    key = _KEY_LIGHT / np.linalg.norm(_KEY_LIGHT)
    fill = _FILL_LIGHT / np.linalg.norm(_FILL_LIGHT)
    light = 0.22 + 0.78 * np.clip(normals @ key, 0, 1) + 0.22 * np.clip(normals @ fill, 0, 1)
    out: npt.NDArray[np.float32] = light.astype(np.float32)
    return out


def _tint(observed: BoolArray, plinth: BoolArray | None = None) -> npt.NDArray[np.float32]:
    """Observed ochre or inferred blue-grey per vertex (plinth: the neutral grey), (n, 3) in [0, 1]."""
    rgb = np.where(observed[:, None], np.array(OBSERVED_RGB), np.array(INFERRED_RGB))
    if plinth is not None:
        rgb[plinth] = PLINTH_RGB
    return (rgb / 255.0).astype(np.float32)


def _font(px: float, *, bold: bool) -> Any:
    """DejaVu Sans (matplotlib's bundled face, so glyphs such as × and → exist) at ``px`` pixels."""
    from PIL import ImageFont

    path = _dejavu(bold)
    if path is None:
        return ImageFont.load_default(size=px)
    return ImageFont.truetype(str(path), size=max(1, round(px)))


@lru_cache(maxsize=2)
def _dejavu(bold: bool) -> Path | None:
    # Located without importing matplotlib (its import alone costs a cold job ~0.2 s).
    spec = importlib.util.find_spec("matplotlib")
    if spec is None or not spec.submodule_search_locations:
        return None
    name = "DejaVuSans-Bold.ttf" if bold else "DejaVuSans.ttf"
    path = Path(next(iter(spec.submodule_search_locations))) / "mpl-data" / "fonts" / "ttf" / name
    return path if path.is_file() else None


def _dimmed(canvas: Any, at: tuple[float, float]) -> tuple[int, int, int]:
    """Return the text colour at 85 % opacity over the background at ``at``."""
    bg = canvas.getpixel((int(at[0]), int(at[1])))
    return tuple(round(0.85 * t + 0.15 * b) for t, b in zip(_TEXT_RGB, bg, strict=True))


def _legend(
    draw: Any, entries: list[tuple[tuple[int, int, int], str]], font: Any, font_px: float, corner: tuple[float, float]
) -> None:
    """Colour swatches with labels, stacked upward from the lower-left ``corner``."""
    x, y = corner
    step = 1.4 * font_px
    swatch_w, swatch_h = 2.0 * font_px, 0.7 * font_px
    for rgb, label in reversed(entries):
        y_mid = y - step / 2
        draw.rectangle((x, y_mid - swatch_h / 2, x + swatch_w, y_mid + swatch_h / 2), fill=rgb)
        draw.text((x + swatch_w + 0.8 * font_px, y_mid), label, fill=_TEXT_RGB, font=font, anchor="lm")
        y -= step


def _scale_bar(draw: Any, px_per_mm: float, width: int, height: int, font: Any, font_px: float) -> None:
    """Draw a bar of a round length (1-2-5 × 10ⁿ mm) about a sixth of the image wide."""
    target_mm = width / 6 / px_per_mm
    exponent = np.floor(np.log10(target_mm))
    length_mm = min((m * 10**exponent for m in (1, 2, 5, 10)), key=lambda v: abs(v - target_mm))
    bar_px = length_mm * px_per_mm
    x1, y = 0.97 * width, 0.94 * height
    x0 = x1 - bar_px
    thick = max(2, round(max(2.0, height / 250) * _PX_PER_PT))
    draw.rectangle((x0, y - thick / 2, x1, y + thick / 2), fill=_TEXT_RGB)
    tick = max(1, round(1.5 * _PX_PER_PT))
    for x in (x0, x1):
        draw.rectangle((x - tick / 2, y - height / 120, x + tick / 2, y + height / 120), fill=_TEXT_RGB)
    draw.text(((x0 + x1) / 2, y - height / 50), f"{length_mm:g} mm", fill=_TEXT_RGB, font=font, anchor="ms")
