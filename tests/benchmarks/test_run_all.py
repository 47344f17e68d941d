from __future__ import annotations

from pathlib import Path

from benchmarks import run_all


def test_plan_without_data_uses_fallbacks(tmp_path: Path) -> None:
    steps = dict(run_all.plan(True, tmp_path, tmp_path / "absent"))
    assert list(steps) == [
        "middlebury",
        "mars",
        "completion_real",
        "ablation",
        "endtoend",
        "printable",
        "speed",
        "mosaic",
    ]
    assert "--skimage" in steps["middlebury"]  # no Middlebury folder: scikit-image's Motorcycle
    for name, args in steps.items():
        assert "--quick" in args or name == "ablation"
        out = args[args.index("--json" if name == "middlebury" else "--out") + 1]
        assert Path(out).parent == tmp_path


def test_plan_with_data_adds_rectification(tmp_path: Path) -> None:
    (tmp_path / "middlebury").mkdir()
    (tmp_path / "curiosity").mkdir()
    steps = dict(run_all.plan(False, tmp_path / "res", tmp_path))
    assert "rectification" in steps
    assert "--quick" not in steps["mars"] and "--skimage" not in steps["middlebury"]
