"""The ``marsprint`` command line (one module per command, each with ``register``).

Owns :func:`imports_without_gc`, which the entry point and the commands wrap their imports in.
"""

from __future__ import annotations

import gc
from collections.abc import Iterator
from contextlib import contextmanager


@contextmanager
def imports_without_gc(*, freeze: bool = False) -> Iterator[None]:
    """Pause the cyclic garbage collector while a block loads modules, then resume it.

    A run loads ~900 modules whose objects (classes, functions, pydantic schemas) live as long
    as the process; the collector would run ~180 times over them on the way, and once more
    over all of them when resumed.  ``freeze`` (a command's last imports before its job) moves
    every object then alive to the permanent generation, so it never walks them again: ~0.04 s
    CPU of every cold start.  Garbage frozen with them stays (imports leave ~1000 objects), so
    the entry point, which tests call in-process, only pauses.
    """
    enabled = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if enabled:
            if freeze:
                gc.freeze()
            gc.enable()
