"""Geometry leaf shared by the stages and the metrics, so that neither imports the other.

Modules: ``mesh`` (areas, signed volume, face components, largest component, edge topology),
``transform`` (homogeneous affine maps), ``raster`` (the triangle z-buffer, coverage and chunked
enumeration), ``image`` (grey levels, nearest valid pixel along rows), ``heightfield`` (the
height-grid solid's layout), ``distance`` (exact point-to-mesh distance), ``linsolve`` (the
fills' sparse positive-definite solves) and ``verdict`` (is a mesh a valid print).  Everything
here imports only numpy, scipy, ``checks``, ``types`` and ``shared.errors`` (manifold3d lazily,
in ``verdict``); nothing imports a stage or the metrics.
Import from the submodule that owns a name: this package re-exports nothing, so that
``geometry.image`` stays as light as numpy.
"""
