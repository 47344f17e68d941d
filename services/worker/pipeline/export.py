"""Job files: printable meshes (binary STL, coloured OBJ, 3MF), PLY clouds and meshes, disparity PNG.

Observed vertices are written in a warm Mars tone and inferred ones in a blue-grey, so a viewer
(or :func:`load_mesh`) can tell measured terrain from reconstruction.  Large text blocks (OBJ
lines, 3MF vertices) are formatted as ASCII digits computed on whole arrays (no per-number
Python formatting) by :mod:`~services.worker.pipeline.encode`, which also writes the PNGs.
"""

from __future__ import annotations

import zipfile
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from functools import lru_cache
from html import escape
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from services.worker.pipeline.checks import check_shape
from services.worker.pipeline.encode import Digits, MeshText, mesh_text, palette_digits, text_table, write_png
from services.worker.pipeline.types import FloatArray, Mesh
from shared.errors import DegenerateGeometryError, InputError
from shared.schemas import OutputFormat

__all__ = [
    "JOB_ARRAYS",
    "INFERRED_RGB",
    "OBSERVED_RGB",
    "PLINTH_RGB",
    "PrintableFiles",
    "load_mesh",
    "vertex_colors",
    "write_3mf",
    "write_obj",
    "write_ply_mesh",
    "write_ply_points",
    "colorize_disparity",
    "write_dem_geotiff",
    "write_disparity_png",
    "write_job_artifacts",
    "write_printable_files",
    "write_stl",
]

#: Observed terrain: a dusty Martian ochre (sRGB, 0..255).
OBSERVED_RGB = (193, 104, 62)
#: Inferred (reconstructed) surface: a cool blue-grey, unmistakable next to the ochre.
INFERRED_RGB = (112, 128, 150)
#: Plinth joining several measured pieces (structure, neither terrain class): the walls' warm grey.
PLINTH_RGB = (150, 146, 140)
#: The vertex colours by kind (:func:`_colour_kind`).
_PALETTE = (INFERRED_RGB, OBSERVED_RGB, PLINTH_RGB)

#: 3MF metadata names the core specification defines; others go in the marsprint namespace.
_3MF_METADATA = {
    "Title",
    "Designer",
    "Description",
    "Copyright",
    "LicenseTerms",
    "Rating",
    "CreationDate",
    "ModificationDate",
    "Application",
}
_3MF_CORE = "http://schemas.microsoft.com/3dmanufacturing/core/2015/02"
_MARSPRINT_NS = "https://marsprint.invalid/3mf/2026"
_CONTENT_TYPES = (
    '<?xml version="1.0" encoding="UTF-8"?>\n'
    '<Types xmlns="http://schemas.openxmlformats.org/package/2006/content-types">'
    '<Default Extension="rels" ContentType="application/vnd.openxmlformats-package.relationships+xml"/>'
    '<Default Extension="model" ContentType="application/vnd.ms-package.3dmanufacturing-3dmodel+xml"/>'
    "</Types>\n"
)
_RELS = (
    '<?xml version="1.0" encoding="UTF-8"?>\n'
    '<Relationships xmlns="http://schemas.openxmlformats.org/package/2006/relationships">'
    '<Relationship Target="/3D/3dmodel.model" Id="rel0" '
    'Type="http://schemas.microsoft.com/3dmanufacturing/2013/01/3dmodel"/>'
    "</Relationships>\n"
)
#: Fixed zip timestamps: the same mesh gives the same bytes.
_ZIP_DATE = (2026, 1, 1, 0, 0, 0)


#: Files every job writes besides the printable formats and the preview.
JOB_ARRAYS = ("disparity.npy", "disparity.png", "depth.npy", "visible_points.ply", "completed.ply")


@dataclass(frozen=True)
class PrintableFiles:
    """What a job writes as ``printable.<ext>``: the solid, the formats, and the files' provenance.

    Both job kinds hand one to their writer (:func:`write_job_artifacts`,
    :func:`~services.worker.pipeline.demfiles.write_dem_artifacts`), which writes it with
    :func:`write_printable_files`.
    """

    mesh: Mesh  # printable solid, millimetres
    formats: Sequence[OutputFormat]
    header: Sequence[str]  # OBJ comment lines
    metadata: Mapping[str, str]  # 3MF metadata


def write_job_artifacts(
    out_dir: Path,
    disparity: np.ndarray,
    depth: np.ndarray,
    visible_points: FloatArray,
    completed: Mesh,
    printable: PrintableFiles,
) -> list[str]:
    """Write a job's maps, clouds and printable files into ``out_dir``; return the names written.

    Parameters
    ----------
    disparity, depth : (H, W) float32
        Pixels and metres, NaN invalid.
    visible_points : (n, 3) float64, metres
    completed : Mesh
        Completed surface, camera metres.
    printable : PrintableFiles
        Written as ``printable.<ext>``.
    """
    np.save(out_dir / "disparity.npy", np.asarray(disparity, dtype=np.float32))
    write_disparity_png(out_dir / "disparity.png", disparity)
    np.save(out_dir / "depth.npy", np.asarray(depth, dtype=np.float32))
    write_ply_points(out_dir / "visible_points.ply", visible_points)
    write_ply_mesh(out_dir / "completed.ply", completed)
    return [*JOB_ARRAYS, *write_printable_files(out_dir, printable)]


def write_printable_files(out_dir: Path, printable: PrintableFiles) -> list[str]:
    """Write ``printable.<ext>`` for each of ``printable.formats`` into ``out_dir``; return the names written."""
    printed, formats = printable.mesh, printable.formats
    written = []
    # OBJ and 3MF write the same coordinates and vertex indices: their digits are computed once.
    text = mesh_text(printed) if {OutputFormat.obj, OutputFormat.threemf} <= set(formats) else None
    for fmt in formats:
        path = out_dir / f"printable.{fmt.value}"
        if fmt is OutputFormat.stl:
            write_stl(path, printed)
        elif fmt is OutputFormat.obj:
            write_obj(path, printed, header_lines=printable.header, text=text)
        else:
            write_3mf(path, printed, metadata=printable.metadata, text=text)
        written.append(path.name)
    return written


def write_dem_geotiff(path: str | Path, dem: Any) -> None:
    """Write a DEM as a GeoTIFF (``dem.tif``); see :func:`~services.worker.pipeline.demfiles.write_dem_geotiff`."""
    from services.worker.pipeline import demfiles

    demfiles.write_dem_geotiff(Path(path), dem)


def colorize_disparity(disparity: npt.NDArray[np.floating]) -> npt.NDArray[np.uint8]:
    """Colour-map a disparity for viewing.

    Parameters
    ----------
    disparity : (H, W) float, pixels
        NaN or ≤ 0 = invalid.

    Returns
    -------
    (H, W, 3) uint8
        RGB, turbo colour map stretched over the 1st–99th percentile of valid disparities
        (near = red); invalid pixels black.
    """
    check_shape(disparity, ("H", "W"), "disparity")
    with np.errstate(invalid="ignore"):
        valid = np.isfinite(disparity) & (disparity > 0)
    if not valid.any():
        return np.zeros((*disparity.shape, 3), dtype=np.uint8)
    lo, hi = np.percentile(disparity[valid], [1.0, 99.0])
    # (where(valid, d, lo) − lo) / span, clipped to [0, 1], · 255, rounded: in place, one buffer
    # instead of five (each a fresh image-sized allocation), the same float64 operations.
    scaled = np.where(valid, disparity, lo).astype(np.float64, copy=False)
    scaled -= lo
    scaled /= max(hi - lo, 1e-6)
    np.clip(scaled, 0.0, 1.0, out=scaled)
    scaled *= 255.0
    level = np.rint(scaled, out=scaled).astype(np.uint16)
    level[~valid] = 256  # the table's black entry
    # One gather of 3-byte pixels from the colour table (OpenCV's turbo LUT, in RGB, black
    # appended): ~2× faster than applyColorMap, a BGR→RGB swap and zeroing the invalid pixels.
    rgb: npt.NDArray[np.uint8] = _turbo_rgb().take(level).view(np.uint8).reshape(*disparity.shape, 3)
    return rgb


@lru_cache(maxsize=1)
def _turbo_rgb() -> np.ndarray:
    """OpenCV's turbo colour map as 257 three-byte RGB items, levels 0..255 then black: (257,) void24."""
    import cv2

    table = np.zeros((257, 3), dtype=np.uint8)
    turbo = cv2.applyColorMap(np.arange(256, dtype=np.uint8).reshape(1, 256), cv2.COLORMAP_TURBO)
    table[:256] = cv2.cvtColor(turbo, cv2.COLOR_BGR2RGB).reshape(256, 3)
    return table.reshape(-1).view("V3")


def write_disparity_png(path: str | Path, disparity: npt.NDArray[np.floating]) -> None:
    """Write :func:`colorize_disparity` of ``disparity`` as an 8-bit RGB PNG at ``path``."""
    write_png(path, colorize_disparity(disparity))


def vertex_colors(mesh: Mesh) -> np.ndarray:
    """Per-vertex sRGB colours from the observed flags.

    Returns
    -------
    colors : (n, 3) uint8
        :data:`OBSERVED_RGB` where observed, :data:`INFERRED_RGB` elsewhere, :data:`PLINTH_RGB`
        on a plinth (``mesh.plinth``).
    """
    rgb: np.ndarray = np.array(_PALETTE, dtype=np.uint8).take(_colour_kind(mesh), axis=0)
    return rgb


def _colour_kind(mesh: Mesh) -> npt.NDArray[np.intp]:
    """Each vertex's row of :data:`_PALETTE`: 0 inferred, 1 observed, 2 plinth; (n,) intp."""
    kind = mesh.observed.astype(np.intp)
    if mesh.plinth is not None:
        kind[mesh.plinth] = 2
    return kind


def write_stl(path: str | Path, mesh: Mesh) -> None:
    """Write a binary STL (units as the mesh's: millimetres for printable meshes).

    Parameters
    ----------
    path : str or Path
    mesh : Mesh
        ``faces`` (m, 3) int64 with m ≥ 1.
    """
    from services.worker.pipeline.geometry.mesh import row_lengths

    _require_faces(mesh)
    normals = mesh.face_normals
    length = row_lengths(normals)[:, None]
    normals = np.divide(normals, length, out=np.zeros_like(normals), where=length > 0)
    record = np.dtype([("normal", "<f4", 3), ("tri", "<f4", (3, 3)), ("attr", "<u2")])
    data = np.empty(mesh.n_faces, dtype=record)
    data["normal"] = normals
    # Cast once per vertex, then gather rows (take along axis 0, ~2× faster than fancy indexing):
    # the same float32 corners as casting (m, 3, 3) float64.
    data["tri"] = mesh.vertices.astype(np.float32).take(mesh.faces, axis=0)
    data["attr"] = 0
    header = b"marsprint binary STL".ljust(80, b" ")
    with open(path, "wb") as fh:
        fh.write(header)
        fh.write(np.uint32(mesh.n_faces).tobytes())
        fh.write(data.data)  # the record array's own buffer, no bytes copy


def write_obj(
    path: str | Path,
    mesh: Mesh,
    *,
    header_lines: Sequence[str] = (),
    colors: np.ndarray | None = None,
    text: MeshText | None = None,
) -> None:
    """Write a Wavefront OBJ with per-vertex colours (``v x y z r g b``, colours in 0..1).

    Parameters
    ----------
    path : str or Path
    mesh : Mesh
    header_lines : sequence of str
        Written first as ``#`` comments (credit line, job id, …); newlines inside are split.
    colors : (n, 3) uint8, optional
        Vertex colours; default :func:`vertex_colors` (observed / inferred).
    text : MeshText, optional
        The mesh's digits, when already computed (:func:`write_printable_files` shares them
        with the 3MF).
    """
    text = mesh_text(mesh) if text is None else text
    x, y, z = text.coords
    rgb: list[tuple[np.ndarray, int] | Digits]
    if colors is None:
        # Three colours: their digits computed once each and gathered per vertex (the same text).
        palette, kind = np.array(_PALETTE) / 255.0, _colour_kind(mesh)
        rgb = [palette_digits(palette[:, c], kind, 4) for c in range(3)]
    else:
        levels = np.asarray(colors) / 255.0
        rgb = [(levels[:, c], 4) for c in range(3)]
    lines = [f"# {part}".rstrip() for line in header_lines for part in str(line).splitlines() or [""]]
    lines.append(
        f"# vertices {mesh.n_vertices}, faces {mesh.n_faces}; colour: observed "
        f"{OBSERVED_RGB}, inferred {INFERRED_RGB}" + ("" if mesh.plinth is None else f", plinth {PLINTH_RGB}")
    )
    with open(path, "wb") as fh:
        fh.write(("\n".join(lines) + "\n").encode("utf-8"))
        fh.write(text_table(["v ", " ", " ", " ", " ", " ", "\n"], [x, y, z, *rgb]))
        if mesh.n_faces:
            f = mesh.faces  # written 1-based
            fh.write(
                text_table(
                    ["f ", " ", " ", "\n"],
                    [text.indices(f[:, 0], plus=1), text.indices(f[:, 1], plus=1), text.indices(f[:, 2], plus=1)],
                )
            )


def write_3mf(
    path: str | Path, mesh: Mesh, *, metadata: Mapping[str, str] | None = None, text: MeshText | None = None
) -> None:
    """Write a 3MF package (core spec, millimetres) with observed/inferred base materials.

    Parameters
    ----------
    path : str or Path
    mesh : Mesh
        Vertices in millimetres.
    metadata : mapping of str to str, optional
        Model metadata.  The core names (Title, Designer, Description, Copyright, LicenseTerms,
        …) are written as-is; any other key is written in the ``marsprint:`` namespace.
    text : MeshText, optional
        The mesh's digits, when already computed (shared with the OBJ).

    Notes
    -----
    Each triangle takes the "inferred" material when any of its vertices is inferred, so
    reconstructed regions are never shown as measured.
    """
    _require_faces(mesh)
    meta_xml = []
    for key, value in (metadata or {}).items():
        name = key if key in _3MF_METADATA else f"marsprint:{key}"
        # html.escape, not xml.sax.saxutils (whose import pulls in urllib.request, ~10 ms of every
        # cold start): the same entities for text, and names are XML names, free of quotes.
        meta_xml.append(f'<metadata name="{escape(name)}">{escape(str(value), quote=False)}</metadata>')
    corner_observed = mesh.observed.take(mesh.faces)
    # Column by column: ~3× faster than a reduction over rows of three.
    material = (~(corner_observed[:, 0] & corner_observed[:, 1] & corner_observed[:, 2])).astype(np.int64)
    observed_hex = "#{:02X}{:02X}{:02X}FF".format(*OBSERVED_RGB)
    inferred_hex = "#{:02X}{:02X}{:02X}FF".format(*INFERRED_RGB)
    plinth_base = ""
    if mesh.plinth is not None:  # a third material, only when there is a plinth (one piece: as before)
        material[mesh.plinth[mesh.faces].any(axis=1)] = 2
        plinth_base = '<base name="plinth" displaycolor="#{:02X}{:02X}{:02X}FF"/>'.format(*PLINTH_RGB)
    f = mesh.faces
    text = mesh_text(mesh) if text is None else text
    x, y, z = text.coords
    head = (
        '<?xml version="1.0" encoding="UTF-8"?>\n'
        f'<model unit="millimeter" xml:lang="en-US" xmlns="{_3MF_CORE}" xmlns:marsprint="{_MARSPRINT_NS}">\n'
        + "".join(meta_xml)
        + "\n<resources>\n"
        f'<basematerials id="1"><base name="observed" displaycolor="{observed_hex}"/>'
        f'<base name="inferred" displaycolor="{inferred_hex}"/>{plinth_base}</basematerials>\n'
        '<object id="2" type="model" pid="1" pindex="0"><mesh>\n<vertices>\n'
    )
    model = b"".join(
        [
            head.encode("utf-8"),
            text_table(['<vertex x="', '" y="', '" z="', '"/>\n'], [x, y, z]),
            b"</vertices>\n<triangles>\n",
            text_table(
                ['<triangle v1="', '" v2="', '" v3="', '" pid="1" p1="', '"/>\n'],
                [text.indices(f[:, 0]), text.indices(f[:, 1]), text.indices(f[:, 2]), text.indices(material)],
            ),
            b'</triangles>\n</mesh></object>\n</resources>\n<build><item objectid="2"/></build>\n</model>\n',
        ]
    )
    # Level 1: a fifth of the default level's time for a file about a fifth larger.
    with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_DEFLATED, compresslevel=1) as zf:
        for name, data in (
            ("[Content_Types].xml", _CONTENT_TYPES.encode("utf-8")),
            ("_rels/.rels", _RELS.encode("utf-8")),
            ("3D/3dmodel.model", model),
        ):
            info = zipfile.ZipInfo(name, date_time=_ZIP_DATE)
            info.compress_type = zipfile.ZIP_DEFLATED
            zf.writestr(info, data, compresslevel=1)


def write_ply_mesh(path: str | Path, mesh: Mesh, *, colors: np.ndarray | None = None) -> None:
    """Write a binary little-endian PLY mesh with vertex colours (and σ, when the mesh has one).

    Parameters
    ----------
    path : str or Path
    mesh : Mesh
        Positions are stored as float32 (ample for metres or millimetres at print scale).  A mesh
        with ``sigma`` gains a float ``sigma`` vertex property (its unit, NaN where none) and a
        uchar ``observed`` flag.
    colors : (n, 3) uint8, optional
        Vertex colours; default :func:`vertex_colors` (observed / inferred).
    """
    fields: list[tuple[str, str] | tuple[str, str, int]] = [("xyz", "<f4", 3), ("rgb", "u1", 3)]
    if mesh.sigma is not None:
        fields += [("sigma", "<f4"), ("observed", "u1")]
    vdata = np.empty(mesh.n_vertices, dtype=np.dtype(fields))
    vdata["xyz"] = mesh.vertices
    vdata["rgb"] = vertex_colors(mesh) if colors is None else colors
    extra = ""
    if mesh.sigma is not None:
        vdata["sigma"] = mesh.sigma
        vdata["observed"] = mesh.observed
        extra = "property float sigma\nproperty uchar observed\n"
    face = np.dtype([("n", "u1"), ("idx", "<i4", 3)])
    fdata = np.empty(mesh.n_faces, dtype=face)
    fdata["n"] = 3
    if mesh.n_faces:
        fdata["idx"] = mesh.faces
    header = (
        "ply\nformat binary_little_endian 1.0\ncomment marsprint mesh; "
        + ("red = observed, blue-grey = inferred" if colors is None else "colours: height sigma ramp")
        + f"\nelement vertex {mesh.n_vertices}\nproperty float x\nproperty float y\nproperty float z\n"
        "property uchar red\nproperty uchar green\nproperty uchar blue\n"
        + extra
        + f"element face {mesh.n_faces}\nproperty list uchar int vertex_indices\nend_header\n"
    )
    with open(path, "wb") as fh:
        fh.write(header.encode("ascii"))
        fh.write(vdata.data)  # the arrays' own buffers, no bytes copies
        fh.write(fdata.data)


def write_ply_points(path: str | Path, points: FloatArray) -> None:
    """Write a binary little-endian PLY point cloud.

    Parameters
    ----------
    path : str or Path
    points : (n, 3) float64
        Stored as float32.
    """
    check_shape(points, ("n", 3), "points")
    header = (
        "ply\nformat binary_little_endian 1.0\n"
        f"element vertex {points.shape[0]}\nproperty float x\nproperty float y\nproperty float z\nend_header\n"
    )
    with open(path, "wb") as fh:
        fh.write(header.encode("ascii"))
        fh.write(np.ascontiguousarray(points, dtype="<f4").data)


def load_mesh(path: str | Path) -> Mesh:
    """Read a mesh file (STL, OBJ, 3MF, PLY) back into a :class:`Mesh`.

    Coincident vertices are merged (STL stores none shared).  ``observed`` comes from vertex
    colours when the file has them (nearer the observed tone than the inferred one); without
    colours every vertex is reported observed and ``meta["observed_from"]`` says ``"none"``.

    Parameters
    ----------
    path : str or Path

    Returns
    -------
    Mesh
        ``meta`` holds ``path`` and ``observed_from`` (``"colors"`` or ``"none"``).
    """
    import trimesh

    loaded = trimesh.load(str(path), force="mesh", process=True)
    if not isinstance(loaded, trimesh.Trimesh) or len(loaded.faces) == 0:
        raise InputError(f"{path} holds no triangle mesh", path=str(path))
    vertices = np.asarray(loaded.vertices, dtype=np.float64)
    faces = np.asarray(loaded.faces, dtype=np.int64)
    visual = loaded.visual
    if isinstance(visual, trimesh.visual.ColorVisuals) and visual.kind == "vertex":
        rgb = np.asarray(visual.vertex_colors)[:, :3].astype(np.float64)
        to_obs = np.linalg.norm(rgb - np.array(OBSERVED_RGB), axis=1)
        to_inf = np.linalg.norm(rgb - np.array(INFERRED_RGB), axis=1)
        observed, source = to_obs <= to_inf, "colors"
    else:
        observed, source = np.ones(vertices.shape[0], dtype=bool), "none"
    return Mesh(vertices, faces, observed, meta={"path": str(path), "observed_from": source})


def _require_faces(mesh: Mesh) -> None:
    if mesh.n_faces == 0:
        raise DegenerateGeometryError("cannot write a mesh file without faces", vertices=mesh.n_vertices)
