from __future__ import annotations

from pathlib import Path

import pytest

from benchmarks import mosaic, report
from tests.benchmarks.conftest import NO_DATA, read_results


@pytest.mark.slow
def test_smoke_quick_on_a_binned_panorama(results_dir: Path, tmp_path: Path) -> None:
    out = results_dir / "mosaic.json"
    args = ["--quick", "--binning", "2", "--seeds", "4", "--data-dir", NO_DATA, "--out", str(out)]
    assert mosaic.main(args) == 0
    data = read_results(out)
    fused = [r for r in data["rows"] if r["what"] == "fused"]
    assert [r["n_pairs"] for r in fused] == [1, 2]
    for row in fused:
        # A print exists and is watertight; its top is compared with the truth over a real area.
        assert row["watertight"] and row["cells"] > 100
        assert 0.0 <= row["measured_fraction"] <= 1.0 and row["error_median_m"] < 0.5
    baseline = [r for r in data["rows"] if r["what"] != "fused"]
    # The single-pair print cuts its depth by the print tolerance: of a 2x-binned pair (half the
    # focal length, twice the range sigma) little ground within 10 m passes, but some must.
    assert len(baseline) == 1 and baseline[0]["cells"] > 0 and baseline[0]["watertight"]
    assert data["timing"][0]["n_pairs"] == 1 and data["timing"][0]["seconds"] > 0
    assert data["real"]["status"] == "no data folder"
    doc = tmp_path / "BENCHMARKS.md"
    assert report.main(["--results-dir", str(results_dir), "--doc", str(doc)]) == 0
    text = doc.read_text(encoding="utf-8")
    assert "## 7. Terrain from many views" in text
    assert "**met**" in text or "**missed**" in text
