from __future__ import annotations

from pathlib import Path

from benchmarks import mars, report
from tests.benchmarks.conftest import NO_DATA


def test_document_has_every_section_and_says_what_is_missing(tmp_path: Path) -> None:
    results = tmp_path / "results"
    assert (
        mars.main(
            ["--quick", "--data-dir", NO_DATA, "--methods", "sgbm,sgbm-refined", "--out", str(results / "mars.json")]
        )
        == 0
    )
    doc = tmp_path / "BENCHMARKS.md"
    assert report.main(["--results-dir", str(results), "--doc", str(doc)]) == 0
    text = doc.read_text(encoding="utf-8")
    for heading in (
        "## 1. Middlebury",
        "## 2. Mars",
        "## 3. Completion",
        "## 4. Synthetic ablation",
        "### 4b.",
        "## 5. Printable",
        "## 6. Speed",
        "### 6b.",
        "## 7. Terrain from many views",
    ):
        assert heading in text
    # The Mars table puts the study's figures beside ours; absent benchmarks are named, not invented.
    assert "study paper (100 Curiosity pairs)" in text and "**marsprint best**" in text
    assert text.count("_Not run:") == 8
    assert (tmp_path / "img" / "mars_disparity.png").stat().st_size > 1000


def test_job_speed_section_sets_both_trees_side_by_side_with_the_targets() -> None:
    from benchmarks.report.job_speed import TARGETS_S, job_speed_section

    def tree(commit: str, warm: float, whole: float, heavy: list[str]) -> dict:
        return {
            "commit": commit,
            "warm_job": {"repeats": 5, "median_seconds": warm, "worst_seconds": warm + 0.1,
                         "median_cpu_seconds": warm, "peak_rss_mb": 600.0,
                         "stages_median_seconds": {"stereo": 0.1, "printable": warm / 2}},
            "whole_process": {"repeats": 5, "median_seconds": whole, "worst_seconds": whole + 0.1,
                              "median_cpu_seconds": whole, "peak_rss_mb": 650.0, "heavy_imports": heavy},
        }  # fmt: skip

    lines = job_speed_section({"baseline": tree("aaa", 1.5, 3.0, ["open3d"]), "current": tree("bbb", 0.7, 2.0, [])})
    text = "\n".join(lines)
    warm_row = next(line for line in lines if line.startswith("| default job"))
    whole_row = next(line for line in lines if line.startswith("| `marsprint reconstruct`"))
    assert "1.50 / 1.50" in warm_row and "0.70 / 0.70" in warm_row and "2.1×" in warm_row
    assert f"≤ {TARGETS_S['warm_job']} s: **met**" in warm_row
    assert f"≤ {TARGETS_S['whole_process']} s: **missed**" in whole_row
    assert "baseline open3d; current none" in text
    assert "| aaa | 0.100 | 0.750 |" in text and "| bbb | 0.100 | 0.350 |" in text
