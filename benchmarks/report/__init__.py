"""Write docs/BENCHMARKS.md and its plots from benchmarks/results/*.json.

    python -m benchmarks.report [--results-dir benchmarks/results] [--doc docs/BENCHMARKS.md] [--img-dir docs/img]

Every table puts the study's figure (its paper, and its code run here where measured), our
reproduction of the study's configuration and our best configuration side by side.  Nothing
is measured here: a table whose results file is missing says so.  The figures are drawn from
the downsampled maps the benchmarks store in their JSON.

Modules: one per section (``middlebury``, ``mars``, ``completion``, ``ablation``,
``printable``, ``speed``, ``job_speed``, ``mosaic``), ``helpers`` (tables, colours, figures) and ``document`` (header,
order, notes, command line).
"""

from benchmarks.report.document import build, main

__all__ = ["build", "main"]
