from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import pytest
from PIL import Image
from scipy import ndimage

from services.worker.cli import disparity
from services.worker.pipeline.pfm import write_pfm
from shared.errors import ImageSizeMismatchError, InputShapeError


def _parse(argv: list[str]) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    disparity.register(parser.add_subparsers(dest="command", required=True))
    return parser.parse_args(["disparity", *argv])


@pytest.fixture()
def pair(tmp_path: Path) -> tuple[Path, Path, Path, np.ndarray]:
    rng = np.random.default_rng(0)
    shift = 9
    wide = ndimage.gaussian_filter(rng.random((90, 160 + shift)), 1.0)
    wide = np.rint(255 * (wide - wide.min()) / np.ptp(wide)).astype(np.uint8)
    left, right = wide[:, :160], wide[:, shift:]
    Image.fromarray(left).save(tmp_path / "l.png")
    Image.fromarray(right).save(tmp_path / "r.png")
    calib = {"fx": 200.0, "fy": 200.0, "cx": 80.0, "cy": 45.0, "baseline_m": 0.1, "width": 320, "height": 180}
    (tmp_path / "c.json").write_text(json.dumps(calib))
    gt = np.full((90, 160), float(shift), np.float32)
    gt[:, :shift] = np.nan
    return tmp_path / "l.png", tmp_path / "r.png", tmp_path / "c.json", gt


@pytest.mark.parametrize("gt_ext", [".npy", ".pfm"])
def test_disparity_command_writes_its_files(
    pair: tuple[Path, Path, Path, np.ndarray], tmp_path: Path, gt_ext: str
) -> None:
    left, right, calib, gt = pair
    gt_path = tmp_path / f"gt{gt_ext}"
    np.save(gt_path, gt) if gt_ext == ".npy" else write_pfm(gt_path, gt)
    out = tmp_path / "out"
    args = _parse(
        [
            "--left",
            str(left),
            "--right",
            str(right),
            "--calibration",
            str(calib),
            "--gt",
            str(gt_path),
            "--max-disparity",
            "32",
            "-o",
            str(out),
        ]
    )
    assert args.func(args) == 0
    disp = np.load(out / "disparity.npy")
    assert disp.dtype == np.float32 and disp.shape == (90, 160)
    assert np.asarray(Image.open(out / "disparity.png")).shape == (90, 160, 3)
    report = json.loads((out / "metrics.json").read_text())
    assert report["stereo"]["method"] == "sgbm-refined" and report["stereo"]["num_disparities"] == 32
    # The 320x180 calibration was rescaled to the 160x90 images: fx 100, depth = 100·0.1/9.
    assert report["proxy"]["median_depth_m"] == pytest.approx(10.0 / 9.0, rel=0.02)
    assert report["middlebury"]["valid"] > 0.9 and report["middlebury"]["mae_both_valid"] < 0.3


def test_disparity_command_refuses_bad_inputs(pair: tuple[Path, Path, Path, np.ndarray], tmp_path: Path) -> None:
    left, right, _, gt = pair
    small = tmp_path / "small.png"
    Image.fromarray(np.zeros((90, 100), np.uint8)).save(small)
    args = _parse(["--left", str(left), "--right", str(small), "-o", str(tmp_path / "o1")])
    with pytest.raises(ImageSizeMismatchError):
        args.func(args)
    gt_path = tmp_path / "gt.npy"
    np.save(gt_path, gt[:50])
    args = _parse(["--left", str(left), "--right", str(right), "--gt", str(gt_path), "-o", str(tmp_path / "o2")])
    with pytest.raises(InputShapeError, match="ground truth"):
        args.func(args)
