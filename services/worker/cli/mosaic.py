"""``marsprint mosaic``: several raw rover stereo pairs (+ camera models) fused into one print."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import TYPE_CHECKING

from pydantic import ValidationError

from services.worker.cli.common import output_dir, stderr_progress
from services.worker.cli.options import add_job_options, learned_from_args, options_from_args
from shared.config import Settings, get_settings
from shared.errors import InputError, validation_problems
from shared.schemas import Footprint, JobOptions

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
    fields = JobOptions.model_fields
    if "--footprint" not in p._option_string_actions:  # unless the shared job options gained it
        p.add_argument(
            "--footprint", choices=[f.value for f in Footprint], default=None, help=fields["footprint"].description
        )
    if "--region" not in p._option_string_actions:
        p.add_argument(
            "--region", nargs=4, type=float, default=None, metavar=("E_MIN", "E_MAX", "N_MIN", "N_MAX"),
            help=fields["region"].description,
        )  # fmt: skip
    p.set_defaults(func=_run)


def _with_print_region(options: JobOptions, args: argparse.Namespace) -> JobOptions:
    """Return the options with ``--footprint`` and ``--region`` applied (InputError naming a bad value)."""
    given = {name: getattr(options, name) for name in options.model_fields_set}
    if getattr(args, "footprint", None) is not None:
        given["footprint"] = args.footprint
    if getattr(args, "region", None) is not None:
        given["region"] = dict(zip(("e_min", "e_max", "n_min", "n_max"), args.region, strict=True))
        given.setdefault("footprint", Footprint.region)
    try:
        return JobOptions.model_validate(given)
    except ValidationError as exc:
        raise InputError(f"invalid job options: {'; '.join(validation_problems(exc.errors(), 'options'))}") from None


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
    settings = get_settings()
    options = _with_print_region(options_from_args(args), args)
    out = output_dir(args.out)
    jobs = []
    for index, (left, right, left_model, right_model) in enumerate(args.pair):
        job = prepare.load_raw_pair(left, right, left_model, right_model, settings)
        jobs.append(replace(job, source={"pair_id": f"pair{index + 1}", **(job.source or {})}))
    jobs += [_pair_from_dir(d, settings) for d in args.pair_dir]
    ctx = prepare.run_context(
        settings, options, out, progress=stderr_progress(), learned=learned_from_args(args, settings)
    )
    report = mosaic.reconstruct_mosaic(jobs, ctx)
    section = report.mosaic
    if section is not None:
        print(
            f"marsprint: fused {len(section.pairs)} pair(s) ({len(section.failures)} failed) into {section.frame}: "
            f"measured {section.measured_fraction_top}, overlap disagreement median "
            f"{section.overlap_disagreement_median_m} m → {out}/",
            file=sys.stderr,
        )
    return 0
