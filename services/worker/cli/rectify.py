"""``marsprint rectify``: raw rover frames + their camera models → a rectified pair and calibration."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

import numpy as np

from services.worker.cli.common import output_dir, write_json
from shared.config import get_settings
from shared.errors import InputError


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add the ``rectify`` command."""
    p = sub.add_parser(
        "rectify",
        help="rectify a raw rover stereo pair with its CAHV/CAHVOR/CAHVORE models",
        description="Remove lens distortion and align epipolar lines with rows. Writes rectified_left.png, "
        "rectified_right.png, calib.json (fx, fy, cx, cy, baseline_m, width, height) and rectification.json "
        "(raw and rectified feature-match residuals, rover-frame rotation, rectified models).",
    )
    p.add_argument("--left", required=True, type=Path, help="raw left image")
    p.add_argument("--right", required=True, type=Path, help="raw right image")
    help_model = "camera model: raw-image API record JSON, PDS3 label, model JSON, or nominal:<INSTRUMENT>"
    p.add_argument("--left-model", required=True, help=help_model)
    p.add_argument("--right-model", required=True, help=help_model)
    p.add_argument("--width", type=int, help="rectified width (default: the left image's)")
    p.add_argument("--height", type=int, help="rectified height (default: the left image's)")
    p.add_argument(
        "--no-refine", action="store_true", help="use the models only (no feature-based pitch/roll refinement)"
    )
    p.add_argument("-o", "--out", required=True, type=Path, help="output directory")
    p.set_defaults(func=_run)


def _model_source(text: str) -> str | Path:
    return text if text.lower().startswith("nominal:") else Path(text)


def _save_png(path: Path, img: np.ndarray) -> None:
    import cv2

    # OpenCV writes BGR; the pipeline holds RGB.
    data = img[..., ::-1] if img.ndim == 3 else img
    if not cv2.imwrite(str(path), np.ascontiguousarray(data)):
        raise InputError(f"could not write {path}", file=str(path))


def _run(args: argparse.Namespace) -> int:
    from services.worker.pipeline.camera.parsers import load_camera_model
    from services.worker.pipeline.params import DEFAULT_PARAMS
    from services.worker.pipeline.rectify import rectify_pair
    from services.worker.pipeline.rectify.features import vertical_residuals
    from services.worker.prepare import load_image

    if (args.width is None) != (args.height is None):
        raise InputError("--width and --height go together")
    out = output_dir(args.out)
    limit = get_settings().max_image_pixels
    left = load_image(args.left, name="left", max_pixels=limit)
    right = load_image(args.right, name="right", max_pixels=limit)
    left_model = load_camera_model(_model_source(args.left_model))
    right_model = load_camera_model(_model_source(args.right_model))
    params = DEFAULT_PARAMS.rectify.model_copy(update={"refine_alignment": not args.no_refine})
    out_size = None if args.width is None else (args.width, args.height)
    pair = rectify_pair(left, right, left_model, right_model, out_size=out_size, params=params)
    raw = vertical_residuals(left, right, params)

    _save_png(out / "rectified_left.png", pair.left)
    _save_png(out / "rectified_right.png", pair.right)
    write_json(out / "calib.json", pair.calib.model_dump(mode="json", exclude_none=True))
    report: dict[str, Any] = {
        "raw_residuals": raw,
        "rectified_residuals": pair.residuals,
        "calibration": pair.calib.model_dump(mode="json"),
        "rotation_cam_to_rover": None if pair.rotation_cam_to_rover is None else pair.rotation_cam_to_rover.tolist(),
        "left_model": left_model.to_dict(),
        "right_model": right_model.to_dict(),
        **pair.info,
    }
    write_json(out / "rectification.json", report)
    before, after = raw.get("median_abs_dy_px"), pair.residuals.get("median_abs_dy_px")
    print(
        f"rectified {pair.calib.width}x{pair.calib.height}, f {pair.calib.fx:.1f} px, baseline "
        f"{pair.calib.baseline_m:.4f} m; median |dy| raw {_px(before)} → rectified {_px(after)}"
        + (" (approximate: nominal camera model)" if pair.info["approximate"] else "")
    )
    return 0


def _px(value: float | None) -> str:
    return "n/a" if value is None else f"{value:.3f} px"
