"""The ``marsprint`` command line (one module per command, each with ``register``).

Owns :func:`imports_without_gc`, which the entry point and the commands wrap their imports in.
"""

from __future__ import annotations

import gc
from collections.abc import Iterator
from contextlib import contextmanager


@contextmanager
def imports_without_gc() -> Iterator[None]:
    """Pause the cyclic garbage collector while a block loads modules, then resume it.

    A run loads ~900 modules whose objects (classes, functions, pydantic schemas) live as long
    as the process; the collector would run ~180 times over them on the way (~0.02-0.04 s CPU
    of every cold start).  The few cycles imports leave (~1000 objects) are collected once it
    resumes, before any job starts.
    """
    enabled = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if enabled:
            gc.enable()
