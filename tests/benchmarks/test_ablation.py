"""The ablation's verdicts (reproduction within 10 %, the family bounds) on hand-made rows."""

from __future__ import annotations

import pytest

from benchmarks import ablation


def _summary(scale: float) -> dict[str, dict[str, float]]:
    return {m: dict(zip(ablation.KEYS, [v * scale for v in ablation.STUDY[m]], strict=True))
            for m in ablation.STUDY_METHODS}


def test_reproduction_within_ten_percent():
    check = ablation.reproduction_check(_summary(1.09))
    # Every metric is 9 % off except alpha's novelty, which the study prints as 0.000 (and stays 0).
    assert all(v["within"] for m in check.values() for v in m.values())
    check = ablation.reproduction_check(_summary(1.11))
    off = {(m, k) for m, r in check.items() for k, v in r.items() if not v["within"]}
    assert ("alpha", "chamfer") in off and ("diffusion", "coverage") in off
    assert ("alpha", "novelty") not in off


def test_zero_must_round_to_zero():
    summary = _summary(1.0)
    summary["alpha"]["novelty"] = 0.001
    assert not ablation.reproduction_check(summary)["alpha"]["novelty"]["within"]


def _rows(terrain_chamfers, diffusion_chamfers, coverage=0.95, novelty=0.01, components=1):
    rows = []
    for i, (t, d) in enumerate(zip(terrain_chamfers, diffusion_chamfers, strict=True)):
        common = {"case": f"c{i}", "coverage": coverage, "novelty": novelty}
        rows.append({**common, "method": "terrain", "chamfer": t, "components": components})
        rows.append({**common, "method": "diffusion", "chamfer": d, "components": 1})
    return rows


def test_family_bounds_met_and_missed():
    ok = ablation.family_check(_rows([0.008, 0.0085], [0.009, 0.0082]))
    assert all(c["met"] for c in ok.values())
    assert ok["vs_diffusion"]["worst_case"] == "c1"
    bad = ablation.family_check(_rows([0.008, 0.0095], [0.009, 0.0082], coverage=0.9, components=2))
    assert not bad["vs_diffusion"]["met"] and bad["vs_diffusion"]["cases_over"] == ["c1"]
    assert not bad["mean_coverage"]["met"] and not bad["components"]["met"]
    assert bad["mean_chamfer"]["met"] and bad["mean_chamfer"]["value"] == pytest.approx(0.00875)


def test_distribution_reports_the_worst_case():
    rows = _rows([0.008, 0.012, 0.009], [0.01, 0.01, 0.01])
    rows[2]["coverage"] = 0.7
    dist = ablation.distribution(rows, ["terrain"])["terrain"]
    assert dist["chamfer"]["worst"] == 0.012 and dist["chamfer"]["median"] == 0.009
    assert dist["coverage"]["worst"] == 0.7
