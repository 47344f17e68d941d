"""Multi-pair and DEM requests on the API side: stored input names, the pair cap, per-pair progress.

The routes stay thin: :func:`upload_inputs` names what an upload stores (fixed names, see
``shared.schemas.tasks.is_input_name``), :func:`rover_source` applies the deployment's pair cap
to a rover request, and :func:`public_job` adds a multi-pair job's per-pair progress
(:mod:`shared.pairs`) to the record clients read.
"""

from __future__ import annotations

from services.api.app.uploads import UploadRequest
from shared.config import Settings
from shared.errors import TooManyPairsError
from shared.jobs import JobRecord, JobStore
from shared.pairs import pair_store
from shared.schemas import JobPublic, PairInputs, RoverPairsSource, RoverSource, TaskInputs, pair_input_name


def upload_inputs(upload: UploadRequest) -> tuple[TaskInputs, dict[str, bytes]]:
    """Return the stored names of an upload's inputs and the bytes to store under each."""
    blobs: dict[str, bytes] = {}
    if upload.dem is not None:
        blobs["dem.tif"] = upload.dem
        return TaskInputs(dem="dem.tif"), blobs
    if upload.pairs:
        pairs = []
        for index, pair in enumerate(upload.pairs):
            names = {
                "left": pair_input_name(index, f"left.{pair.left_info.ext}"),
                "right": pair_input_name(index, f"right.{pair.right_info.ext}"),
                "left_model": pair_input_name(index, f"left_model.{pair.left_model.ext}"),
                "right_model": pair_input_name(index, f"right_model.{pair.right_model.ext}"),
            }
            blobs |= {
                names["left"]: pair.left,
                names["right"]: pair.right,
                names["left_model"]: pair.left_model.data,
                names["right_model"]: pair.right_model.data,
            }
            pairs.append(PairInputs(**names))
        return TaskInputs(pairs=pairs), blobs
    if upload.left_info is None or upload.right_info is None:
        raise ValueError("a one-pair upload has both images")
    single: dict[str, str | None] = {
        "left": f"left.{upload.left_info.ext}",
        "right": f"right.{upload.right_info.ext}",
        "calibration": "calibration.json" if upload.calibration is not None else None,
        "left_model": None if upload.left_model is None else f"left_model.{upload.left_model.ext}",
        "right_model": None if upload.right_model is None else f"right_model.{upload.right_model.ext}",
    }
    data = {
        "left": upload.left,
        "right": upload.right,
        "calibration": upload.calibration,
        "left_model": None if upload.left_model is None else upload.left_model.data,
        "right_model": None if upload.right_model is None else upload.right_model.data,
    }
    for key, name in single.items():
        value = data[key]
        if name is not None and value is not None:
            blobs[name] = value
    return TaskInputs(**single), blobs


def rover_source(source: RoverSource | RoverPairsSource, settings: Settings) -> RoverSource | RoverPairsSource:
    """Apply the pair cap to a rover request; one named clock is a one-pair job (today's path).

    Raises
    ------
    TooManyPairsError
        More clocks than ``settings.max_pairs_per_job`` (``all_at_position`` is capped by the
        worker, which resolves it: the job then fails with the same code).
    """
    if not isinstance(source, RoverPairsSource) or source.sclks is None:
        return source
    cap = settings.max_pairs_per_job
    if len(source.sclks) > cap:
        raise TooManyPairsError(
            f"sclks names {len(source.sclks)} pairs; this deployment fuses at most {cap} per job",
            pairs=len(source.sclks),
            limit=cap,
        )
    return source.pair(source.sclks[0]) if len(source.sclks) == 1 else source


def public_job(record: JobRecord, jobs: JobStore) -> JobPublic:
    """Return the client view of a job, with each pair's progress for a multi-pair job."""
    public = record.to_public()
    if record.pair_count == 0:
        return public
    states = pair_store(jobs).states(record.id, record.pair_count)
    return public.model_copy(update={"pairs": [s.progress for s in states]})
