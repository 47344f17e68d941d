"""Rectification of the real rover pairs: vertical misalignment before and after, and depth sanity.

    python -m benchmarks.rectification --data-dir ../shared/data/curiosity [--pairs ID,ID]
        [--sgbm-scale 2] [--json OUT]

For every ``<pair>/`` with ``left.*``, ``right.*`` and per-eye API records
(``left_api_record.json``/``right_api_record.json``) — or, for an MSL pair without records,
the nominal models of ``metadata.json``'s instruments — it prints:

* raw and rectified median |Δy| of SIFT matches (ratio test + epipolar RANSAC, the same
  matcher on both), pixels;
* SGBM (``stereo.compute_disparity``, the study's settings, enough disparities for ground
  1.5 m away) on the rectified pair downscaled by ``--sgbm-scale``: valid fraction and median
  depth in the lower half of the frame, and how far below the camera those points lie in the
  rover frame (flat ground under a ~2 m mast gives ≈ 2 m).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from services.worker.pipeline.camera.model import CameraModel
from services.worker.pipeline.camera.parsers import load_camera_model
from services.worker.pipeline.geometry.image import to_grey
from services.worker.pipeline.params import DEFAULT_PARAMS, StereoParams
from services.worker.pipeline.rectify import RectifiedPair, rectify_pair
from services.worker.pipeline.rectify.features import vertical_residuals
from services.worker.pipeline.stereo import compute_disparity
from services.worker.prepare import load_image
from shared.schemas import StereoMethod

DEFAULT_DATA = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "curiosity"
#: Nearest ground the depth check must reach: a mast camera 2 m up, 45° down, sees ~1.5 m.
NEAREST_M = 1.5


def _find(pair_dir: Path, stem: str) -> Path:
    hits = sorted(p for p in pair_dir.glob(f"{stem}.*") if p.suffix.lower() in (".png", ".jpg", ".jpeg"))
    if not hits:
        raise FileNotFoundError(f"{pair_dir}: no {stem} image")
    return hits[0]


def _models(pair_dir: Path) -> tuple[CameraModel, CameraModel]:
    left_rec, right_rec = pair_dir / "left_api_record.json", pair_dir / "right_api_record.json"
    if left_rec.exists() and right_rec.exists():
        return load_camera_model(left_rec), load_camera_model(right_rec)
    meta = json.loads((pair_dir / "metadata.json").read_text())
    inst = meta["instrument"]
    return load_camera_model(f"nominal:{inst['left']}"), load_camera_model(f"nominal:{inst['right']}")


def _sgbm_depth(pair: RectifiedPair, scale: int, params: StereoParams) -> dict[str, Any]:
    import cv2

    calib = pair.calib.rescaled(pair.calib.width // scale, pair.calib.height // scale)
    size = (calib.width, calib.height)
    left, right = (cv2.resize(to_grey(img), size, interpolation=cv2.INTER_AREA) for img in (pair.left, pair.right))
    ndisp = 16 * math.ceil(calib.fx * calib.baseline_m / NEAREST_M / 16)
    disp = compute_disparity(left, right, StereoMethod.sgbm, params, calib=calib, max_disparity=ndisp)
    h = disp.shape[0]
    # Both rectified eyes see data here, so a missing match is the matcher's, not the border's.
    seen = (left > 0) & (right > 0)
    lower = np.zeros_like(seen)
    lower[h // 2 :] = True
    ok = np.isfinite(disp) & (disp > 0) & seen & lower
    if not ok.any():
        return {"lower_valid": 0.0, "median_depth_m": None, "below_camera_m": None, "ndisp": ndisp}
    v, u = np.nonzero(ok)
    z = calib.fx * calib.baseline_m / disp[ok]
    x = (u - calib.cx) * z / calib.fx
    y = (v - calib.cy) * z / calib.fy
    out: dict[str, Any] = {
        "lower_valid": float(ok.sum() / (seen & lower).sum()),
        "median_depth_m": float(np.median(z)),
        "ndisp": ndisp,
        "below_camera_m": None,
    }
    if pair.rotation_cam_to_rover is not None:
        # Rover nav frame z points down: a point's z minus the camera's z is its depth below it.
        below = (np.stack([x, y, z], axis=1) @ pair.rotation_cam_to_rover.T)[:, 2]
        out["below_camera_m"] = float(np.median(below))
    return out


def run_pair(pair_dir: Path, sgbm_scale: int) -> dict[str, Any]:
    """Measure one pair (see the module docstring)."""
    t0 = time.perf_counter()
    left = load_image(_find(pair_dir, "left"), name="left", max_pixels=40_000_000)
    right = load_image(_find(pair_dir, "right"), name="right", max_pixels=40_000_000)
    left_model, right_model = _models(pair_dir)
    params = DEFAULT_PARAMS.rectify
    raw = vertical_residuals(left, right, params)
    pair = rectify_pair(left, right, left_model, right_model, params=params)
    depth = _sgbm_depth(pair, sgbm_scale, DEFAULT_PARAMS.stereo)
    return {
        "pair": pair_dir.name,
        "size": f"{left.shape[1]}x{left.shape[0]}",
        "model": left_model.kind + (" (nominal)" if pair.info["approximate"] else ""),
        "raw": raw,
        "rectified": pair.residuals,
        "model_only": pair.info["alignment_refinement"].get("model_only", pair.residuals),
        "refinement": {k: v for k, v in pair.info["alignment_refinement"].items() if k != "model_only"},
        "calib": pair.calib.model_dump(mode="json"),
        "valid_fraction": min(pair.info["valid_fraction_left"], pair.info["valid_fraction_right"]),
        "depth": depth,
        "seconds": time.perf_counter() - t0,
    }


def _fmt(value: float | None, spec: str = ".2f") -> str:
    return "  n/a" if value is None else format(value, spec)


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark and print the table."""
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data-dir", type=Path, default=DEFAULT_DATA)
    ap.add_argument("--pairs", help="comma-separated pair ids (default: every pair folder)")
    ap.add_argument("--sgbm-scale", type=int, default=2, help="downscale factor before SGBM (default 2)")
    ap.add_argument("--json", type=Path, help="also write the results as JSON")
    args = ap.parse_args(argv)
    if not args.data_dir.is_dir():
        print(f"no data folder {args.data_dir}", file=sys.stderr)
        return 2
    dirs = sorted(p for p in args.data_dir.iterdir() if p.is_dir() and not p.name.startswith("_"))
    if args.pairs:
        wanted = set(args.pairs.split(","))
        dirs = [d for d in dirs if d.name in wanted]
    rows = []
    print(
        f"{'pair':40s} {'model':17s} {'raw|dy|':>7s} {'model':>6s} {'rect|dy|':>8s} {'p90':>5s} {'n':>5s} "
        f"{'valid':>5s} {'lowSGBM':>7s} {'depth m':>7s} {'below m':>7s} {'s':>5s}"
    )
    for d in dirs:
        r = run_pair(d, args.sgbm_scale)
        rows.append(r)
        raw, rect, dep = r["raw"], r["rectified"], r["depth"]
        print(
            f"{r['pair']:40s} {r['model']:17s} {_fmt(raw.get('median_abs_dy_px')):>7s} "
            f"{_fmt(r['model_only'].get('median_abs_dy_px'), '.3f'):>6s} "
            f"{_fmt(rect.get('median_abs_dy_px'), '.3f'):>8s} {_fmt(rect.get('p90_abs_dy_px')):>5s} "
            f"{rect.get('n_matches', 0):5d} {r['valid_fraction']:5.2f} {dep['lower_valid']:7.2f} "
            f"{_fmt(dep['median_depth_m']):>7s} {_fmt(dep['below_camera_m']):>7s} {r['seconds']:5.1f}",
            flush=True,
        )
    measured = [r for r in rows if r["model"] == "CAHVORE" and r["rectified"].get("measured")]
    if measured:
        raw_dy = [r["raw"]["median_abs_dy_px"] for r in measured]
        rect_dy = [r["rectified"]["median_abs_dy_px"] for r in measured]
        model_dy = [r["model_only"]["median_abs_dy_px"] for r in measured]
        print(
            f"\n{len(measured)} pairs with per-image models: raw median |dy| mean {np.mean(raw_dy):.2f} px, "
            f"worst {np.max(raw_dy):.2f}; models only mean {np.mean(model_dy):.3f}, worst {np.max(model_dy):.3f} "
            f"({sum(v <= 0.5 for v in model_dy)}/{len(model_dy)} ≤ 0.5 px); refined mean {np.mean(rect_dy):.3f} px, "
            f"worst {np.max(rect_dy):.3f} ({sum(v <= 0.5 for v in rect_dy)}/{len(rect_dy)} ≤ 0.5 px)"
        )
    if args.json:
        args.json.write_text(json.dumps(rows, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
