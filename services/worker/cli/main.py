"""Entry point of the ``marsprint`` command line.

Each command lives in its own module of this package and exposes
``register(subparsers) -> None``, which adds its parser and sets ``func`` to a callable
taking the parsed namespace and returning an exit status.
"""

from __future__ import annotations

import argparse
import atexit
import importlib
import os
import sys
import threading
from collections.abc import Sequence
from typing import NoReturn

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


def run() -> NoReturn:
    """Run :func:`main` as the console script, then exit without tearing the interpreter down.

    By the time a command returns, its files are written and closed.  What a normal exit would
    still do, beyond the exit handlers run here, is free the objects of every loaded module one
    by one (~900 modules with numpy, scipy, OpenCV and pydantic: ~0.04 s of a 1.5 s run), work the
    OS does at once when the process ends.  Tests call :func:`main`, which returns.  A command
    that left a non-daemon thread running exits normally, so that thread is waited for.
    """
    status = main()
    if any(t is not threading.main_thread() and not t.daemon for t in threading.enumerate()):
        raise SystemExit(status)
    atexit._run_exitfuncs()  # logging's flush, weakref finalizers (temporary directories)
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):  # a closed stream or a reader gone: a normal exit ignores it too
            pass
    os._exit(status)


if __name__ == "__main__":
    run()
