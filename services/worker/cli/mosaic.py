"""``marsprint mosaic``: several raw rover stereo pairs (+ camera models) fused into one print."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import TYPE_CHECKING

from services.worker.cli.options import add_job_options, job_context
from shared.config import Settings
from shared.errors import InputError

if TYPE_CHECKING:
    from services.worker.pipeline.run import RunInput

#: Image and model file names looked for in a pair directory, in order of preference: the
#: layout of ``marsprint fetch`` and that of the shared sample data (``*_api_record.json``).
_IMAGES = ("png", "jpg", "jpeg", "tif", "tiff")
_MODELS = ("{eye}_model.json", "{eye}_record.json", "{eye}_api_record.json")
_RECORDS = ("{eye}_record.json", "{eye}_api_record.json")


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add the ``mosaic`` command."""
    p = sub.add_parser(
        "mosaic",
        help="fuse several rover stereo pairs into one printable terrain",
        description="Each pair is rectified with its camera models, matched with a per-pixel disparity "
        "uncertainty and carried into the rover frame of its site/drive (the site frame for several drives); "
        "the points are fused into one uncertainty-weighted DEM and printed. Give --pair LEFT RIGHT "
        "LEFT_MODEL RIGHT_MODEL per pair, or --pair-dir DIR per pair (left.*, right.* and *_model.json or "
        "*_record.json, as `marsprint fetch` writes them).",
    )
    p.add_argument(
        "--pair", nargs=4, action="append", default=[], type=Path,
        metavar=("LEFT", "RIGHT", "LEFT_MODEL", "RIGHT_MODEL"), help="one raw pair and its two camera models",
    )  # fmt: skip
    p.add_argument("--pair-dir", action="append", default=[], type=Path, help="a directory holding one pair")
    p.add_argument("-o", "--out", required=True, type=Path, help="output directory")
    add_job_options(p)
    p.set_defaults(func=_run)


def _find(directory: Path, patterns: tuple[str, ...], eye: str) -> Path | None:
    for pattern in patterns:
        path = directory / pattern.format(eye=eye)
        if path.is_file():
            return path
    return None


def _pair_from_dir(directory: Path, settings: Settings) -> RunInput:
    from dataclasses import replace

    from services.worker import prepare

    if not directory.is_dir():
        raise InputError(f"{directory} is not a directory", path=str(directory))
    files: dict[str, Path] = {}
    for eye in ("left", "right"):
        image = next((directory / f"{eye}.{ext}" for ext in _IMAGES if (directory / f"{eye}.{ext}").is_file()), None)
        model = _find(directory, _MODELS, eye)
        if image is None or model is None:
            raise InputError(
                f"{directory}: no {eye} image ({eye}.png/.jpg/.tif) or camera model "
                f"({eye}_model.json / {eye}_record.json / {eye}_api_record.json)",
                path=str(directory),
            )
        files[f"{eye}_image"], files[f"{eye}_model"] = image, model
    job = prepare.load_raw_pair(
        files["left_image"], files["right_image"], files["left_model"], files["right_model"], settings
    )
    record = _find(directory, _RECORDS, "left")
    pose = prepare.rover_pose_from_file(record) if record is not None else {}
    return replace(job, source={"pair_id": directory.name, **pose, **(job.source or {})})


def _run(args: argparse.Namespace) -> int:
    from dataclasses import replace

    from services.worker import prepare
    from services.worker.pipeline import mosaic

    if not args.pair and not args.pair_dir:
        raise InputError("give at least one --pair LEFT RIGHT LEFT_MODEL RIGHT_MODEL or --pair-dir DIR")
    settings, ctx = job_context(args)
    jobs = []
    for index, (left, right, left_model, right_model) in enumerate(args.pair):
        job = prepare.load_raw_pair(left, right, left_model, right_model, settings)
        jobs.append(replace(job, source={"pair_id": f"pair{index + 1}", **(job.source or {})}))
    jobs += [_pair_from_dir(d, settings) for d in args.pair_dir]
    report = mosaic.reconstruct_mosaic(jobs, ctx)
    section = report.mosaic
    if section is not None:
        print(
            f"marsprint: fused {len(section.pairs)} pair(s) ({len(section.failures)} failed) into {section.frame}: "
            f"measured {section.measured_fraction_top}, overlap disagreement median "
            f"{section.overlap_disagreement_median_m} m → {ctx.out_dir}/",
            file=sys.stderr,
        )
    return 0
