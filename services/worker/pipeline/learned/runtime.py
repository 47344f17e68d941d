"""What the learned matchers are given (``LearnedConfig``) and what they report back (``LearnedRun``).

The worker layer builds a :class:`LearnedConfig` from its deployment settings (``MARSPRINT_*``)
or the CLI's flags and passes it down: the weights already resolved to local, hash-checked
files (a URL is fetched there, not here), the device, and the network cache it owns.  Nothing
in this package reads process settings, touches the network, or keeps module globals or
thread-locals.  Each matcher returns its run information with the disparity.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
from pydantic import BaseModel, ConfigDict, Field

from services.worker.pipeline.learned.weights import ModelCache


class LearnedConfig(BaseModel):
    """The learned matchers' weights files, device and network cache.

    No defaults are restated here: unset weights mean "not resolved" (a RAFT job then fails
    with ``raft_weights_missing``, PSMNet with ``extras_missing``); the worker layer resolves
    them from ``Settings`` for the job's stereo method only.
    """

    model_config = ConfigDict(frozen=True, extra="forbid", arbitrary_types_allowed=True)

    raft_weights: Path | None = Field(default=None, description="Local, checked RAFT-Stereo checkpoint.")
    psmnet_weights: Path | None = Field(default=None, description="Local, checked PSMNet KITTI-2015 checkpoint.")
    device: str | None = Field(default=None, description="Torch device (cpu, cuda, cuda:1); None = CUDA if present.")
    models: ModelCache | None = Field(
        default=None, description="Built networks, owned by the caller (one per worker); None = build each time."
    )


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
