"""What the learned matchers are given (``LearnedConfig``) and what they report back (``LearnedRun``).

The worker layer builds a :class:`LearnedConfig` from its deployment settings (``MARSPRINT_*``)
or the CLI's flags and passes it down; nothing in this package reads process settings,
module globals or thread-locals.  Each matcher returns its run information with the disparity.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
from pydantic import BaseModel, ConfigDict, Field


class LearnedConfig(BaseModel):
    """Where the learned matchers find their weights and which device they run on.

    No defaults are restated here: unset fields mean "not configured" (a RAFT job then fails
    with ``raft_weights_missing``, PSMNet with ``extras_missing``); the deployment's values
    come from ``Settings`` through the worker layer.
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    raft_weights: str | None = Field(default=None, description="RAFT-Stereo checkpoint: a path or URL.")
    raft_weights_sha256: str | None = Field(default=None, description="Expected SHA-256 of that checkpoint.")
    device: str | None = Field(default=None, description="Torch device (cpu, cuda, cuda:1); None = CUDA if present.")
    weights_dir: Path | None = Field(default=None, description="Downloaded and bundled weights (raft/, psmnet/).")


@dataclass(frozen=True)
class LearnedRun:
    """A learned matcher's disparity and what the run did.

    Attributes
    ----------
    disparity : (H, W) float32
        Pixels, NaN invalid.
    info : dict
        ``method``, ``device``, ``seconds`` and per-network figures (``iterations``, ``bands``,
        ``weights`` …), copied into the report's ``stereo.learned``.
    """

    disparity: npt.NDArray[np.float32]
    info: dict[str, Any]
