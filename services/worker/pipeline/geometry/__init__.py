"""Geometry leaf shared by the stages and the metrics, so that neither imports the other.

Modules: ``mesh`` (areas, signed volume, face components, largest component), ``transform``
(homogeneous affine maps), ``raster`` (the triangle z-buffer and chunked enumeration),
``image`` (grey levels, nearest valid pixel along rows) and ``verdict`` (is a mesh a valid
print).  Everything here imports only numpy, scipy, ``checks``, ``types`` and ``shared.errors``
(trimesh and manifold3d lazily, in ``verdict``); nothing imports a stage or the metrics.
"""

from services.worker.pipeline.geometry.image import nearest_along_row, row_neighbours, to_grey
from services.worker.pipeline.geometry.mesh import (
    component_summary,
    face_components,
    largest_component,
    signed_volume,
    triangle_areas,
    triangle_normals,
)
from services.worker.pipeline.geometry.raster import expand_counts, rasterize_top
from services.worker.pipeline.geometry.transform import affine, apply_transform
from services.worker.pipeline.geometry.verdict import check_printable

__all__ = [
    "affine",
    "apply_transform",
    "check_printable",
    "component_summary",
    "expand_counts",
    "face_components",
    "largest_component",
    "nearest_along_row",
    "rasterize_top",
    "row_neighbours",
    "signed_volume",
    "to_grey",
    "triangle_areas",
    "triangle_normals",
]
