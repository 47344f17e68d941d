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
    ):
        assert heading in text
    # The Mars table puts the study's figures beside ours; absent benchmarks are named, not invented.
    assert "study paper (100 Curiosity pairs)" in text and "**marsprint best**" in text
    assert text.count("_Not run:") == 7
    assert (tmp_path / "img" / "mars_disparity.png").stat().st_size > 1000
