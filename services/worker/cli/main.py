"""Entry point of the ``marsprint`` command line.

Each command lives in its own module of this package and exposes
``register(subparsers) -> None``, which adds its parser and sets ``func`` to a callable
taking the parsed namespace and returning an exit status.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

from services.worker.cli import imports_without_gc
from shared.errors import PipelineError

#: Command modules, in the order ``--help`` lists them.
COMMANDS = ["demo", "reconstruct", "mosaic", "print-dem", "disparity", "complete", "synth", "fetch", "rectify"]


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    """Return the top-level parser with every command registered, or just ``only`` when given."""
    parser = argparse.ArgumentParser(
        prog="marsprint",
        description="Turn stereo image pairs into 3D-printable terrain models.",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name in COMMANDS if only is None else [only]:
        importlib.import_module(f"services.worker.cli.{name.replace('-', '_')}").register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; errors the pipeline raises on purpose print one line, no traceback."""
    argv = sys.argv[1:] if argv is None else list(argv)
    # A run names its command first (the top level has no options but --help): register only
    # that one, so a run does not import every other command's modules.  Anything else (no
    # command, --help, a typo) gets the full parser, whose usage and errors list every command.
    command = argv[0] if argv and argv[0] in COMMANDS else None
    with imports_without_gc():
        parser = build_parser(only=command)
    args = parser.parse_args(argv)
    try:
        return int(args.func(args))
    except PipelineError as exc:
        print(f"marsprint: error [{exc.code}]: {exc.detail}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("marsprint: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    raise SystemExit(main())
