"""``marsprint mosaic``: pair directories in the layout of ``marsprint fetch``, fused into one print."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from PIL import Image

from services.worker.cli.main import main
from services.worker.pipeline.synth import make_scene
from shared.schemas import STUDY_CALIBRATION
from tests.pipeline.mosaic.test_points import rover_rig


def _pair_dir(root: Path, name: str, site: int, drive: str) -> Path:
    scene = make_scene(1, calib=STUDY_CALIBRATION.rescaled(320, 240))
    (left, right), _ = rover_rig(scene)
    d = root / name
    d.mkdir()
    Image.fromarray(scene.left).save(d / "left.png")
    Image.fromarray(scene.right).save(d / "right.png")
    (d / "left_model.json").write_text(json.dumps(left.to_dict()))
    (d / "right_model.json").write_text(json.dumps(right.to_dict()))
    # The record names where the rover stood (its camera model is in left_model.json).
    record = {"site": site, "drive": drive, "attitude": "(1,0,0,0)", "extended": {"xyz": "(0,0,0)"}}
    (d / "left_record.json").write_text(json.dumps(record))
    return d


def test_mosaic_fuses_pair_directories_into_one_print(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    a, b = _pair_dir(tmp_path, "p1", 17, "1064"), _pair_dir(tmp_path, "p2", 17, "1064")
    out = tmp_path / "out"
    assert main(["mosaic", "--pair-dir", str(a), "--pair-dir", str(b), "--formats", "stl", "-o", str(out)]) == 0
    report = json.loads((out / "metrics.json").read_text())
    assert [p["pair_id"] for p in report["mosaic"]["pairs"]] == ["p1", "p2"]
    assert report["mosaic"]["frame"] == "rover(site=17,drive=1064)"
    assert report["printable"]["watertight"] is True
    assert (out / "printable.stl").is_file() and (out / "preview.png").is_file()
    assert "fused 2 pair(s)" in capsys.readouterr().err


def test_mosaic_refuses_pairs_of_two_sites(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    a, b = _pair_dir(tmp_path, "p1", 17, "1064"), _pair_dir(tmp_path, "p2", 18, "12")
    assert main(["mosaic", "--pair-dir", str(a), "--pair-dir", str(b), "-o", str(tmp_path / "out")]) == 2
    assert "[mosaic_frames_incompatible]" in capsys.readouterr().err


def test_mosaic_needs_a_pair(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["mosaic", "-o", str(tmp_path / "out")]) == 2
    assert "at least one --pair" in capsys.readouterr().err
    empty = tmp_path / "empty"
    empty.mkdir()
    assert main(["mosaic", "--pair-dir", str(empty), "-o", str(tmp_path / "out")]) == 2
    assert "no left image" in capsys.readouterr().err
