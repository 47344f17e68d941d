"""The study-terrain selection ranks combinations by their worst relative error over all five metrics."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from benchmarks import ablation, ablation_select
from benchmarks import ablation_cases as ac


def _row(kind: str, mask: str, method: str, values: tuple[float, ...], i: int) -> dict[str, object]:
    return {"i": i, "mask": mask, "method": method, "terrain": {"kind": kind},
            **dict(zip(ablation.KEYS, values, strict=True))}


def _write(tmp_path: Path, lcc_off: float) -> tuple[list[Path], Path]:
    """Variant 0 of every kind scores the study's table exactly but for alpha's LCC × ``lcc_off``;
    variant 1 is the table exactly; ``cur`` is 20 % off on every metric."""
    files = []
    for kind in ac.TERRAINS:
        lines = []
        for mask in ac.MASKS:
            for method in ablation.STUDY_METHODS:
                exact = ablation.STUDY[method]
                near = tuple(v * lcc_off if (method, k) == ("alpha", "lcc") else v
                             for k, v in zip(ablation.KEYS, exact, strict=True))
                lines += [json.dumps(_row(kind, mask, method, near, 0)), json.dumps(_row(kind, mask, method, exact, 1))]
        path = tmp_path / f"{kind}.jsonl"
        path.write_text("\n".join(lines) + "\n")
        files.append(path)
    current = tmp_path / "ablation.json"
    cases = [{"case": f"{k}/{m}", "method": me, **dict(zip(ablation.KEYS, np.array(ablation.STUDY[me]) * 1.2,
                                                            strict=True))}
             for k in ac.TERRAINS for m in ac.MASKS for me in ablation.STUDY_METHODS]
    current.write_text(json.dumps({"cases": cases}))
    return files, current


def test_pick_counts_lcc(tmp_path: Path) -> None:
    files, current = _write(tmp_path, lcc_off=4.0)
    ranked = ablation_select.pick(files, current, top=3 ** len(ac.TERRAINS))
    assert ranked[0]["variants"] == dict.fromkeys(ac.TERRAINS, 1)
    assert ranked[0]["worst_error"] == pytest.approx(0.0, abs=1e-12)
    # One terrain whose alpha LCC is 4x the study's puts the 12-case mean 75 % off; the current
    # choice (20 % off everywhere) costs at most 20 %: every combination with a variant 0 ranks last.
    for rank in ranked:
        has_lcc_off = 0 in rank["variants"].values()
        assert (rank["worst_error"] >= 0.75 - 1e-9) == has_lcc_off
        assert rank["worst_error"] <= (np.inf if has_lcc_off else 0.2 + 1e-9)
    assert [0 in r["variants"].values() for r in ranked] == sorted(0 in r["variants"].values() for r in ranked)


def test_variants_are_deterministic() -> None:
    assert ablation_select.variant("step", 3) == ablation_select.variant("step", 3)
    assert ablation_select.variant("step", 3) != ablation_select.variant("step", 4)
