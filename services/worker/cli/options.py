"""Job-option flags shared by ``reconstruct`` and ``demo``: one flag per ``JobOptions`` field, same name.

``--print-size-mm`` sets ``print_size_mm``, ``--base-thickness-mm`` sets ``base_thickness_mm``
and so on; defaults, their reasons and bounds are ``JobOptions``'s (its descriptions are the
``--help`` text), and it validates the values.
"""

from __future__ import annotations

import argparse
from typing import TYPE_CHECKING

from pydantic import ValidationError

from shared.config import Settings
from shared.errors import InputError, validation_problems
from shared.schemas import CompletionMethod, JobOptions, OutputFormat, PrintMode, StereoMethod

if TYPE_CHECKING:
    from services.worker.pipeline.learned.runtime import LearnedConfig

#: ``JobOptions`` fields taken as plain numbers, with their flag's type.
_NUMBER_FIELDS = {
    "print_size_mm": float,
    "base_thickness_mm": float,
    "vertical_exaggeration": float,
    "max_disparity": int,
    "depth_min_m": float,
    "depth_max_m": float,
    "voxel_resolution": int,
    "raft_iters": int,
}


def flag(field: str) -> str:
    """Return the command-line flag of a ``JobOptions`` field (``base_thickness_mm`` → ``--base-thickness-mm``)."""
    return "--" + field.replace("_", "-")


def add_job_options(parser: argparse.ArgumentParser) -> None:
    """Add one flag per :class:`shared.schemas.JobOptions` field, plus ``--raft-weights``."""
    fields = JobOptions.model_fields
    g = parser.add_argument_group("job options (the API's JobOptions, same names)")
    for name, enum in (("stereo", StereoMethod), ("completion", CompletionMethod), ("print_mode", PrintMode)):
        g.add_argument(
            flag(name), choices=[m.value for m in enum], default=None,
            help=fields[name].description,
        )  # fmt: skip
    g.add_argument(
        "--formats", default=None,
        help="comma-separated printable formats from stl,obj,3mf (default: stl,obj,3mf)",
    )  # fmt: skip
    for name, kind in _NUMBER_FIELDS.items():
        g.add_argument(flag(name), type=kind, default=None, help=fields[name].description)
    add_learned_options(parser)


def add_learned_options(parser: argparse.ArgumentParser) -> None:
    """Add ``--raft-weights`` (the checkpoint to use; else MARSPRINT_RAFT_WEIGHTS)."""
    parser.add_argument(
        "--raft-weights",
        default=None,
        help="RAFT-Stereo checkpoint: a path or URL (default: MARSPRINT_RAFT_WEIGHTS)",
    )


def learned_from_args(args: argparse.Namespace, settings: Settings) -> LearnedConfig:
    """Return the learned matchers' configuration: the settings, with ``--raft-weights`` when given."""
    from services.worker.prepare import learned_config

    return learned_config(settings, raft_weights=getattr(args, "raft_weights", None))


def options_from_args(args: argparse.Namespace) -> JobOptions:
    """Build validated :class:`JobOptions` from parsed flags (InputError naming the bad flag).

    Flags left out stay out of ``model_fields_set``, so ``JobOptions``'s defaults apply (and a
    rover job can pick its own depth range).
    """
    given: dict[str, object] = {}
    for name in ("stereo", "completion", "print_mode", *_NUMBER_FIELDS):
        value = getattr(args, name, None)
        if value is not None:
            given[name] = value
    if getattr(args, "formats", None) is not None:
        try:
            given["formats"] = [OutputFormat(f.strip()) for f in str(args.formats).split(",") if f.strip()]
        except ValueError as exc:
            raise InputError(f"--formats: {exc}; choose from stl, obj, 3mf") from None
    try:
        return JobOptions.model_validate(given)
    except ValidationError as exc:
        problems = "; ".join(validation_problems(exc.errors(), "options"))
        raise InputError(f"invalid job options: {problems}") from None
