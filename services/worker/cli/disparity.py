"""``marsprint disparity`` — match one rectified pair and score the disparity.

Writes ``disparity.npy`` (float32, NaN = invalid), ``disparity.png`` (colour-mapped, invalid
black) and ``metrics.json`` (the study's proxy metrics, plus Middlebury's scores when a
ground truth is given) into the output directory.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from services.worker.cli.common import load_float_map, output_dir, stderr_progress, write_json
from services.worker.cli.options import add_learned_options, learned_from_args
from services.worker.pipeline.export import write_disparity_png
from services.worker.pipeline.metrics.stereo import middlebury_metrics, stereo_proxy_metrics
from services.worker.pipeline.params import DEFAULT_PARAMS
from services.worker.pipeline.pfm import read_pfm
from services.worker.pipeline.stereo import disparity_search_range, match_pair, prepare_pair
from services.worker.prepare import load_calibration, load_image
from shared.config import get_settings
from shared.errors import ImageFormatError, InputShapeError
from shared.schemas import StereoMethod


def register(subparsers: Any) -> None:
    """Add the ``disparity`` command to the ``marsprint`` parser."""
    parser = subparsers.add_parser(
        "disparity",
        help="Compute and score the disparity of a rectified stereo pair.",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--left", required=True, type=Path, help="Left (reference) image: PNG, JPEG or TIFF.")
    parser.add_argument("--right", required=True, type=Path, help="Right image, same size as the left.")
    parser.add_argument(
        "--calibration", type=Path, help="Calibration JSON (fx, fy, cx, cy, baseline_m, width, height; ndisp, doffs)."
    )
    parser.add_argument("--max-disparity", type=int, help="Upper bound of the disparity search, pixels.")
    parser.add_argument(
        "--stereo",
        default=StereoMethod.sgbm_refined.value,
        choices=[m.value for m in StereoMethod],
        help="Matcher (default: %(default)s).",
    )
    parser.add_argument(
        "--gt", type=Path, help="Ground-truth left disparity, pixels (.pfm with +inf = none, or .npy with NaN)."
    )
    parser.add_argument("--raft-iters", type=int, default=None, help="RAFT-Stereo GRU iterations.")
    add_learned_options(parser)
    parser.add_argument("-o", "--output", required=True, type=Path, help="Output directory.")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Run the command; return the exit status."""
    params, settings = DEFAULT_PARAMS, get_settings()
    progress = stderr_progress("marsprint disparity")
    out = output_dir(args.output)

    progress("load", 0.0)
    limit = settings.max_image_pixels
    left = load_image(args.left, name=str(args.left), max_pixels=limit)
    right = load_image(args.right, name=str(args.right), max_pixels=limit)
    calib = load_calibration(args.calibration) if args.calibration else None
    gt = _load_gt(args.gt) if args.gt else None
    grey_l, grey_r, work_calib = prepare_pair(
        left, right, calib, params.inputs, max_work_pixels=settings.max_work_pixels
    )
    height, width = grey_l.shape
    scale = width / left.shape[1]

    method = StereoMethod(args.stereo)
    max_disp = None if args.max_disparity is None else max(1, round(args.max_disparity * scale))
    progress(f"stereo ({method.value})", 0.1)
    start = time.perf_counter()
    match = match_pair(
        grey_l, grey_r, method, params.stereo, calib=work_calib, max_disparity=max_disp, iters=args.raft_iters,
        learned=learned_from_args(args, settings, method), learned_params=params.learned,
    )  # fmt: skip
    disparity = match.disparity
    seconds = time.perf_counter() - start

    progress("metrics", 0.8)
    report: dict[str, Any] = {
        "stereo": {
            "method": method.value,
            "num_disparities": disparity_search_range(width, params.stereo, calib=work_calib, max_disparity=max_disp),
            "seconds": seconds,
            "width": width,
            "height": height,
            "scale": scale,
            **({"learned": match.learned_info} if match.learned_info else {}),
        },
        "proxy": stereo_proxy_metrics(grey_l, grey_r, disparity, work_calib),
    }
    if gt is not None:
        if gt.shape != left.shape[:2]:
            raise InputShapeError(
                f"ground truth {args.gt} is {gt.shape[1]}x{gt.shape[0]} but the images are "
                f"{left.shape[1]}x{left.shape[0]}",
                name="gt",
                actual_shape=tuple(int(s) for s in gt.shape),
                expected_shape=tuple(int(s) for s in left.shape[:2]),
            )
        report["middlebury"] = middlebury_metrics(disparity, _gt_at_size(gt, width, height, scale))

    np.save(out / "disparity.npy", disparity.astype(np.float32))
    write_disparity_png(out / "disparity.png", disparity)
    write_json(out / "metrics.json", report)
    progress("done", 1.0)
    return 0


def _load_gt(path: Path) -> npt.NDArray[np.float32]:
    suffix = path.suffix.lower()
    if suffix == ".pfm":
        return read_pfm(path, inf_to_nan=True)
    if suffix == ".npy":
        return load_float_map(path, "ground-truth disparity in pixels")
    raise ImageFormatError(f"{path}: ground truth must be .pfm or .npy", file=str(path))


def _gt_at_size(gt: npt.NDArray[np.float32], width: int, height: int, scale: float) -> npt.NDArray[np.float32]:
    """Bring the ground truth to the working size (disparities scale with the width)."""
    if gt.shape == (height, width):
        return gt
    import cv2

    # Nearest keeps "no GT" pixels from bleeding into valid ones.
    resized = np.asarray(cv2.resize(gt, (width, height), interpolation=cv2.INTER_NEAREST), dtype=np.float32)
    scaled: npt.NDArray[np.float32] = resized * np.float32(scale)
    return scaled
