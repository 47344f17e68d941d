"""Section 5 of docs/BENCHMARKS.md: printable solids, the study's mesh sizes beside ours."""

from __future__ import annotations

from typing import Any

from benchmarks.common.study import STUDY
from benchmarks.report.helpers import cells, cloud_source, md_table, opening

__all__ = ["printable_section"]

PRINT_COLS = [
    ("vertices", "verts", ",.0f"),
    ("faces", "faces", ",.0f"),
    ("components", "CC", ".2f"),
    ("lcc", "LCC", ".3f"),
    ("watertight", "watertight", ".2f"),
    ("volume_mm3", "volume mm³", ",.0f"),
    ("inferred_fraction", "inferred", ".3f"),
    ("seconds", "build s", ".2f"),
]


def printable_section(data: dict[str, Any] | None) -> list[str]:
    out = opening("## 5. Printable solids per completion method × print mode", data, "printable")
    if data is None:
        return out
    study = STUDY["printable"]
    out += [
        f"Pairs: {', '.join(data['pairs'])}. `voxel` is the study's route (longest side / 220, "
        "fill, marching cubes, largest component); `solid` is ours (height grid, walls, flat base, oriented by the "
        "rover frame's up where the camera model gives it). *inferred* = inferred area fraction of the terrain top "
        "(voxel route: flags carried from the nearest source vertex).",
        "",
    ]
    rows = [
        [f"study paper ({study['note']})", method, "voxel", "", *cells(values, PRINT_COLS)]
        for method, values in study["paper"].items()
    ]
    for r in data["tables"]["summary"]:
        ours, cloud = cloud_source(r)
        best = ours and r["method"] == "terrain" and r["mode"] == "solid"
        who = ("**marsprint best**" if best else "marsprint") if ours else "reproduction"
        rows.append([f"{who}: {cloud}", r["method"], r["mode"], str(r["n"]), *cells(r, PRINT_COLS)])
    out += md_table(["source: cloud", "completion", "mode", "n", *(c[1] for c in PRINT_COLS)], rows)
    failures = data["tables"].get("failures") or []
    if failures:
        out += [
            f"{len(failures)} builds failed with typed errors: "
            + "; ".join(sorted({f"{f['cloud']} {f['method']}/{f['mode']}: `{f['status']}`" for f in failures})),
            "",
        ]
    return out
