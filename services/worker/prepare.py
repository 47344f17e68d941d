"""The worker layer's half of a job: load or fetch the pair, build the run context from ``Settings``.

The Celery task and the CLI call these, then ``pipeline.run.reconstruct(job, ctx)``: file
decoding (with the deployment's pixel limit), rover fetching (network, through ``sources``)
and the translation of ``MARSPRINT_*`` settings into the pipeline's typed arguments happen
here, so the pipeline itself reads no settings and does no I/O but writing its artifacts.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

from shared.config import Settings
from shared.errors import CancelledError
from shared.schemas import JobOptions, RoverSource

if TYPE_CHECKING:
    from services.worker.pipeline.learned.runtime import LearnedConfig
    from services.worker.pipeline.progress import CancelFn, ProgressFn
    from services.worker.pipeline.run import RunContext, RunInput


def learned_config(settings: Settings, *, raft_weights: str | None = None) -> LearnedConfig:
    """Return the learned matchers' weights and device from the settings (``raft_weights`` overrides)."""
    from services.worker.pipeline.learned.runtime import LearnedConfig

    return LearnedConfig(
        raft_weights=raft_weights or settings.raft_weights,
        raft_weights_sha256=settings.raft_weights_sha256,
        device=settings.device,
        weights_dir=settings.weights_dir,
    )


def run_context(
    settings: Settings,
    options: JobOptions,
    out_dir: Path,
    *,
    progress: ProgressFn | None = None,
    should_cancel: CancelFn | None = None,
    learned: LearnedConfig | None = None,
) -> RunContext:
    """Return a run context with the deployment's limits and learned-matcher configuration.

    The API checks uploads against the same ``Settings`` values, so the worker never accepts
    what the API would refuse, nor the reverse.
    """
    from services.worker.pipeline.progress import never_cancel, no_progress
    from services.worker.pipeline.run import RunContext

    return RunContext(
        options=options,
        out_dir=out_dir,
        max_work_pixels=settings.max_work_pixels,
        learned=learned or learned_config(settings),
        progress=progress or no_progress,
        should_cancel=should_cancel or never_cancel,
    )


def load_pair(left: Path, right: Path, calibration: Path | None, settings: Settings) -> RunInput:
    """Decode a rectified pair (and its calibration JSON) from files, refusing oversized images."""
    from services.worker.pipeline.inputs import load_calibration, load_image
    from services.worker.pipeline.run import RunInput

    limit = settings.max_image_pixels
    return RunInput(
        left=load_image(left, name="left", max_pixels=limit),
        right=load_image(right, name="right", max_pixels=limit),
        calibration=None if calibration is None else load_calibration(calibration),
    )


def load_raw_pair(left: Path, right: Path, left_model: Path, right_model: Path, settings: Settings) -> RunInput:
    """Decode raw frames and read their CAHV/CAHVOR/CAHVORE models (record JSON, PDS3 label, model JSON)."""
    from services.worker.pipeline.camera import load_camera_model
    from services.worker.pipeline.inputs import load_image
    from services.worker.pipeline.run import RunInput

    limit = settings.max_image_pixels
    pose = rover_pose_from_file(left_model)
    return RunInput(
        left=load_image(left, name="left", max_pixels=limit),
        right=load_image(right, name="right", max_pixels=limit),
        camera_models=(load_camera_model(left_model), load_camera_model(right_model)),
        source=pose or None,
    )


def rover_pose_from_file(path: Path) -> dict[str, Any]:
    """Site, drive, rover position and attitude of a raw-image API record file ({} for other files).

    The keys are those of :func:`~services.worker.pipeline.camera.parsers.record_rover_pose`;
    a PDS3 label or a bare model JSON names no rover pose, so it gives none.
    """
    import json

    from services.worker.pipeline.camera.parsers import record_rover_pose

    try:
        data = json.loads(Path(path).read_text(encoding="utf-8", errors="replace"))
    except (OSError, ValueError):
        return {}
    return record_rover_pose(data) if isinstance(data, dict) else {}


def fetch_rover_pair(
    source: RoverSource,
    settings: Settings,
    out_dir: Path,
    *,
    progress: ProgressFn | None = None,
    should_cancel: CancelFn | None = None,
) -> RunInput:
    """Fetch a rover pair by sol and spacecraft clock into ``out_dir`` and decode it with its models.

    Raises
    ------
    SourceError
        The archive could not deliver the pair (its subclass says why).
    CancelledError
        The job was cancelled while fetching.
    """
    from services.worker import sources
    from services.worker.pipeline.inputs import load_image
    from services.worker.pipeline.run import RunInput

    if progress is not None:
        progress("fetch", 0.0)
    fetched = sources.fetch_stereo_pair(
        source.mission.value, source.sol, source.sclk, source.camera.value, settings=settings, out_dir=out_dir
    )
    if should_cancel is not None and should_cancel():
        raise CancelledError("job cancelled after fetching the images", stage="fetch")
    limit = settings.max_image_pixels
    from services.worker.pipeline.camera.parsers import record_rover_pose

    provenance = {
        "mission": source.mission.value,
        "sol": source.sol,
        "sclk": str(source.sclk),
        "camera": source.camera.value,
        **fetched.ids,
        # Where the rover stood: the frame the pair's points share with other pairs (mosaics).
        **record_rover_pose(fetched.left_record),
    }
    return RunInput(
        left=load_image(fetched.left_path, name="left", max_pixels=limit),
        right=load_image(fetched.right_path, name="right", max_pixels=limit),
        camera_models=(fetched.left_model, fetched.right_model),
        source=provenance,
    )
