"""Job-option flags (services/worker/cli/options.py): one flag per JobOptions field, same name."""

from __future__ import annotations

import argparse

import pytest

from services.worker.cli.options import add_job_options, flag, options_from_args
from shared.errors import InputError
from shared.schemas import JobOptions, PrintMode


def _parse(argv: list[str]) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    add_job_options(parser)
    return parser.parse_args(argv)


def test_every_job_option_has_the_flag_of_its_name() -> None:
    parser = argparse.ArgumentParser()
    add_job_options(parser)
    flags = {s for action in parser._actions for s in action.option_strings}
    assert {flag(name) for name in JobOptions.model_fields} <= flags
    assert not {"--base-mm", "--exaggeration", "--depth-min", "--depth-max"} & flags


def test_unset_flags_keep_the_defaults_unset() -> None:
    options = options_from_args(_parse([]))
    assert options == JobOptions() and options.model_fields_set == set()


def test_flags_reach_their_fields() -> None:
    options = options_from_args(
        _parse(["--base-thickness-mm", "2", "--vertical-exaggeration", "1.5", "--depth-max-m", "20",
                "--print-mode", "voxel", "--formats", "stl,3mf"])
    )  # fmt: skip
    assert options.base_thickness_mm == 2.0 and options.vertical_exaggeration == 1.5
    assert options.depth_max_m == 20.0 and options.print_mode is PrintMode.voxel
    assert [f.value for f in options.formats] == ["stl", "3mf"]


@pytest.mark.parametrize(
    ("argv", "word"), [(["--print-size-mm", "5"], "print_size_mm"), (["--formats", "gcode"], "formats")]
)
def test_exception_bad_values_name_the_option(argv: list[str], word: str) -> None:
    with pytest.raises(InputError, match=word):
        options_from_args(_parse(argv))
