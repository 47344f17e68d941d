"""Middlebury benchmark of the classical matchers.

    python -m benchmarks.middlebury [--data-dir ../shared/data/middlebury]
        [--methods sgbm,sgbm-wls,sgbm-refined] [--scenes A,B] [--skimage] [--calibrated-range-all]
        [--json OUT]

Prints a per-scene table and the mean per method (valid, MAE both-valid, MAE all-GT, RMSE,
Bad-1/2/4, seconds) and optionally writes them as JSON.  Every GT pixel counts (the study's
"full GT"), evaluated the study's way (both-valid) and over all GT.

Search range: the study's matchers (``sgbm``, ``sgbm-wls``) use its fixed 96 disparities,
so their rows reproduce its figures; ``sgbm-refined`` uses each scene's calibrated ``ndisp``.
``--calibrated-range-all`` gives every method the calibrated range.  Without the data folder
(or with ``--skimage``) scikit-image's copy of Middlebury's Motorcycle is used, with its
published calibration and no ``ndisp`` (every method searches 96).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks.common import downsample, write_results
from services.worker.pipeline.metrics.stereo import middlebury_metrics
from services.worker.pipeline.params import DEFAULT_PARAMS, StereoParams
from services.worker.pipeline.pfm import read_pfm
from services.worker.pipeline.stereo import CLASSICAL_METHODS, compute_disparity, prepare_pair
from services.worker.prepare import learned_config, load_image
from shared.config import get_settings
from shared.errors import MissingWeightsError
from shared.schemas import Calibration, StereoMethod

DEFAULT_DATA = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "middlebury"
STUDY_METHODS = frozenset({StereoMethod.sgbm, StereoMethod.sgbm_wls})
COLUMNS = [
    ("valid", "valid"),
    ("mae_both_valid", "MAE"),
    ("mae_all_gt", "MAE-all"),
    ("rmse_both_valid", "RMSE"),
    ("bad_1", "Bad-1"),
    ("bad_2", "Bad-2"),
    ("bad_4", "Bad-4"),
    ("seconds", "s"),
]

#: scikit-image's docstring calibration of its quarter-size Motorcycle (741×500).
SKIMAGE_MOTORCYCLE_CALIB = Calibration(
    fx=994.978, fy=994.978, cx=311.193, cy=254.877, baseline_m=0.193001, doffs=31.086, width=741, height=500
)


@dataclass(frozen=True)
class Scene:
    name: str
    left: np.ndarray
    right: np.ndarray
    gt: np.ndarray
    ndisp: int | None


def iter_scenes(data_dir: Path, names: list[str] | None) -> Iterator[Scene]:
    folders = sorted(p for p in data_dir.iterdir() if (p / "disp_gt.pfm").is_file())
    if names:
        wanted = {n.lower() for n in names}
        folders = [p for p in folders if p.name.lower() in wanted]
    limit = get_settings().max_image_pixels
    for folder in folders:
        # Several calib.json files hold nulls (no published calibration): only ndisp is needed here.
        ndisp = json.loads((folder / "calib.json").read_text(encoding="utf-8")).get("ndisp")
        yield Scene(
            folder.name,
            load_image(folder / "left.png", name=f"{folder.name}/left.png", max_pixels=limit),
            load_image(folder / "right.png", name=f"{folder.name}/right.png", max_pixels=limit),
            read_pfm(folder / "disp_gt.pfm", inf_to_nan=True),
            int(ndisp) if ndisp else None,
        )


def skimage_motorcycle() -> Scene:
    from skimage import data

    left, right, gt = data.stereo_motorcycle()  # type: ignore[no-untyped-call]
    return Scene("Motorcycle (skimage)", left, right, gt.astype(np.float32), None)


def evaluate(scene: Scene, method: StereoMethod, params: StereoParams, calibrated_all: bool) -> dict[str, Any]:
    return evaluate_with_map(scene, method, params, calibrated_all)[0]


def evaluate_with_map(
    scene: Scene, method: StereoMethod, params: StereoParams, calibrated_all: bool
) -> tuple[dict[str, Any], np.ndarray]:
    """Score one method on one scene; also return its (H, W) float32 disparity, NaN invalid."""
    grey_l, grey_r, _ = prepare_pair(
        scene.left, scene.right, None, DEFAULT_PARAMS.inputs, max_work_pixels=get_settings().max_work_pixels
    )
    if grey_l.shape != scene.gt.shape:
        raise SystemExit(f"{scene.name}: working size {grey_l.shape} differs from the GT {scene.gt.shape}")
    use_calibrated = calibrated_all or method not in STUDY_METHODS
    bound = scene.ndisp if use_calibrated else None
    start = time.perf_counter()
    disp = compute_disparity(
        grey_l, grey_r, method, params, max_disparity=bound,
        learned=learned_config(get_settings(), method), learned_params=DEFAULT_PARAMS.learned,
    )  # fmt: skip
    seconds = time.perf_counter() - start
    row: dict[str, Any] = {"scene": scene.name, "method": method.value, "ndisp": bound or params.num_disparities}
    row.update(middlebury_metrics(disp, scene.gt))
    row["seconds"] = seconds
    return row, disp


def mean_rows(rows: list[dict[str, Any]], methods: list[StereoMethod]) -> list[dict[str, Any]]:
    out = []
    for method in methods:
        mine = [r for r in rows if r["method"] == method.value]
        mean: dict[str, Any] = {"scene": f"MEAN ({len(mine)})", "method": method.value}
        mean.update({key: float(np.mean([r[key] for r in mine])) for key, _ in COLUMNS})
        out.append(mean)
    return out


def format_table(rows: list[dict[str, Any]]) -> str:
    head = f"{'scene':22s} {'method':13s} " + " ".join(f"{label:>7s}" for _, label in COLUMNS)
    lines = [head, "-" * len(head)]
    for r in rows:
        cells = " ".join(f"{r[key]:7.3f}" for key, _ in COLUMNS)
        lines.append(f"{r['scene']:22s} {r['method']:13s} {cells}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.middlebury", description=__doc__.split("\n")[0])
    parser.add_argument("--data-dir", type=Path, default=DEFAULT_DATA, help="Middlebury scenes folder.")
    parser.add_argument("--methods", default="sgbm,sgbm-wls,sgbm-refined", help="Comma-separated matchers.")
    parser.add_argument("--scenes", default="", help="Comma-separated scene names (default: all).")
    parser.add_argument("--skimage", action="store_true", help="Use scikit-image's Motorcycle pair instead.")
    parser.add_argument(
        "--calibrated-range-all", action="store_true", help="Give the study's matchers the calibrated ndisp too."
    )
    parser.add_argument("--json", type=Path, help="Write every row and the means here.")
    parser.add_argument("--learned-scenes", default="", help="Run learned methods only on these scenes.")
    parser.add_argument("--figure-scene", default="", help="Keep downsampled error maps of this scene.")
    parser.add_argument("--quick", action="store_true", help="Recorded in the JSON: a reduced run.")
    args = parser.parse_args(argv)
    started = time.perf_counter()

    methods = [StereoMethod(m.strip()) for m in args.methods.split(",") if m.strip()]
    params = DEFAULT_PARAMS.stereo
    if args.skimage or not args.data_dir.is_dir():
        if not args.skimage:
            print(f"{args.data_dir} not found: using scikit-image's Motorcycle", file=sys.stderr)
        scenes: list[Scene] | Iterator[Scene] = [skimage_motorcycle()]
    else:
        scenes = iter_scenes(args.data_dir, [s for s in args.scenes.split(",") if s] or None)
    rows = []
    skipped: dict[str, str] = {}
    figures: dict[str, Any] = {}
    learned_scenes = {s.lower() for s in args.learned_scenes.split(",") if s}
    for scene in scenes:
        for method in methods:
            if method not in CLASSICAL_METHODS and learned_scenes and scene.name.lower() not in learned_scenes:
                continue
            try:
                row, disp = evaluate_with_map(scene, method, params, args.calibrated_range_all)
            except MissingWeightsError as exc:  # RAFT without a checkpoint, extras not set up
                skipped[method.value] = f"{exc.code}: {exc.detail}"
                continue
            rows.append(row)
            if scene.name.lower() == args.figure_scene.lower():
                figures.setdefault("scene", scene.name)
                figures.setdefault("gt", downsample(scene.gt, 160, 1))
                figures[method.value] = downsample(np.abs(disp - scene.gt), 160, 1)
    if not rows:
        print("no scenes found", file=sys.stderr)
        return 1
    methods = [m for m in methods if m.value not in skipped]
    means = mean_rows(rows, methods)
    print(format_table(sorted(rows, key=lambda r: (r["scene"], r["method"])) + means))
    if args.json:
        payload = {"params": params.model_dump(), "rows": rows, "means": means, "skipped": skipped}
        if figures:
            payload["figures"] = {"error_maps": figures}
        write_results("middlebury", payload, quick=args.quick, started=started, out=args.json)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
