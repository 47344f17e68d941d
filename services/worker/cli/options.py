"""Job-option flags shared by ``reconstruct`` and ``demo``: one flag per ``JobOptions`` field, same name.

``--print-size-mm`` sets ``print_size_mm``, ``--base-thickness-mm`` sets ``base_thickness_mm``
and so on; defaults, their reasons and bounds are ``JobOptions``'s (its descriptions are the
``--help`` text), and it validates the values.  :func:`job_context` turns the flags of a job
command (``demo``, ``reconstruct``, ``mosaic``, ``print-dem``) into its run context.
"""

from __future__ import annotations

import argparse
from typing import TYPE_CHECKING

from pydantic import ValidationError

from services.worker.cli.common import output_dir, stderr_progress
from shared.config import Settings, get_settings
from shared.errors import InputError, validation_problems
from shared.schemas import CompletionMethod, Footprint, JobOptions, OutputFormat, PrintMode, StereoMethod

if TYPE_CHECKING:
    from services.worker.pipeline.learned.runtime import LearnedConfig
    from services.worker.pipeline.run import RunContext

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


#: ``JobOptions`` fields taken from a fixed set of choices, with their enum.
_ENUM_FIELDS = (
    ("stereo", StereoMethod),
    ("completion", CompletionMethod),
    ("print_mode", PrintMode),
    ("footprint", Footprint),
)


def parse_region(text: str) -> dict[str, float]:
    """``"E_MIN,E_MAX,N_MIN,N_MAX"`` (metres) → the ``Region`` mapping (InputError when malformed)."""
    parts = [p.strip() for p in text.split(",")]
    try:
        values = [float(p) for p in parts]
    except ValueError:
        values = []
    if len(values) != 4:
        raise InputError(f"--region: expected four numbers E_MIN,E_MAX,N_MIN,N_MAX in metres, got {text!r}")
    return dict(zip(("e_min", "e_max", "n_min", "n_max"), values, strict=True))


def _help(description: str | None) -> str:
    # argparse expands %-formats in help texts; a description's "90 %" is literal.
    return (description or "").replace("%", "%%")


def flag(field: str) -> str:
    """Return the command-line flag of a ``JobOptions`` field (``base_thickness_mm`` → ``--base-thickness-mm``)."""
    return "--" + field.replace("_", "-")


def add_job_options(parser: argparse.ArgumentParser) -> None:
    """Add one flag per :class:`shared.schemas.JobOptions` field, plus ``--raft-weights``."""
    fields = JobOptions.model_fields
    g = parser.add_argument_group("job options (the API's JobOptions, same names)")
    for name, enum in _ENUM_FIELDS:
        g.add_argument(
            flag(name), choices=[m.value for m in enum], default=None,
            help=_help(fields[name].description),
        )  # fmt: skip
    g.add_argument(
        "--formats", default=None,
        help="comma-separated printable formats from stl,obj,3mf (default: stl,obj,3mf)",
    )  # fmt: skip
    add_region_option(g)
    for name, kind in _NUMBER_FIELDS.items():
        g.add_argument(flag(name), type=kind, default=None, help=_help(fields[name].description))
    add_learned_options(parser)


#: The job options a DEM print uses (no matching, no completion).
_PRINT_FIELDS = ("print_size_mm", "base_thickness_mm", "vertical_exaggeration")


def add_print_options(parser: argparse.ArgumentParser) -> None:
    """Add the flags of the printable stage only (``print-dem``): footprint, region, size, base, formats."""
    fields = JobOptions.model_fields
    g = parser.add_argument_group("print options (the API's JobOptions, same names)")
    g.add_argument(flag("footprint"), choices=[m.value for m in Footprint], default=None,
                   help=_help(fields["footprint"].description))  # fmt: skip
    g.add_argument(
        "--formats", default=None,
        help="comma-separated printable formats from stl,obj,3mf (default: stl,obj,3mf)",
    )  # fmt: skip
    add_region_option(g)
    for name in _PRINT_FIELDS:
        g.add_argument(flag(name), type=float, default=None, help=_help(fields[name].description))


def add_region_option(group: argparse._ArgumentGroup) -> None:
    """Add ``--region E_MIN,E_MAX,N_MIN,N_MAX`` (metres; sets footprint=region unless --footprint says otherwise)."""
    group.add_argument(
        "--region", default=None, metavar="E_MIN,E_MAX,N_MIN,N_MAX",
        help=_help(JobOptions.model_fields["region"].description) + " Given here, --footprint defaults to region.",
    )  # fmt: skip


def add_learned_options(parser: argparse.ArgumentParser) -> None:
    """Add ``--raft-weights`` (the checkpoint to use; else MARSPRINT_RAFT_WEIGHTS)."""
    parser.add_argument(
        "--raft-weights",
        default=None,
        help="RAFT-Stereo checkpoint: a path or URL (default: MARSPRINT_RAFT_WEIGHTS)",
    )


def learned_from_args(args: argparse.Namespace, settings: Settings, method: StereoMethod) -> LearnedConfig:
    """Return the learned matchers' configuration for ``method``: the settings, with ``--raft-weights`` when given.

    Only ``method``'s weights are resolved (and a URL fetched); see :func:`services.worker.prepare.learned_config`.
    """
    from services.worker.prepare import learned_config

    return learned_config(settings, method, raft_weights=getattr(args, "raft_weights", None))


def options_from_args(args: argparse.Namespace) -> JobOptions:
    """Build validated :class:`JobOptions` from parsed flags (InputError naming the bad flag).

    Flags left out stay out of ``model_fields_set``, so ``JobOptions``'s defaults apply (and a
    rover job can pick its own depth range).
    """
    given: dict[str, object] = {}
    for name in (*(n for n, _ in _ENUM_FIELDS), *_NUMBER_FIELDS):
        value = getattr(args, name, None)
        if value is not None:
            given[name] = value
    if getattr(args, "formats", None) is not None:
        try:
            given["formats"] = [OutputFormat(f.strip()) for f in str(args.formats).split(",") if f.strip()]
        except ValueError as exc:
            raise InputError(f"--formats: {exc}; choose from stl, obj, 3mf") from None
    if getattr(args, "region", None) is not None:
        given["region"] = parse_region(str(args.region))
        given.setdefault("footprint", Footprint.region.value)
    try:
        return JobOptions.model_validate(given)
    except ValidationError as exc:
        problems = "; ".join(validation_problems(exc.errors(), "options"))
        raise InputError(f"invalid job options: {problems}") from None


def job_context(args: argparse.Namespace) -> tuple[Settings, RunContext]:
    """Return the settings and the run context of a job command's parsed flags.

    The job options are validated (InputError naming the bad flag) before ``args.out`` is
    created; progress goes to stderr, and the learned matchers take ``--raft-weights`` where
    the command has it.
    """
    from services.worker import prepare

    settings = get_settings()
    options = options_from_args(args)
    out = output_dir(args.out)
    learned = learned_from_args(args, settings, options.stereo)
    return settings, prepare.run_context(settings, options, out, progress=stderr_progress(), learned=learned)
