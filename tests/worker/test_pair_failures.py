"""Bad multi-pair input ends as the pair's or the job's code: a record without a camera model, pairs
that share no frame, a region the pairs do not reach.  In-process pair and fusion steps against a
private Redis and a local artifact store (the chord itself: tests/e2e/test_pairs.py).
"""

from __future__ import annotations

import copy
import uuid
from pathlib import Path

import numpy as np

from services.worker import pair_tasks
from services.worker.pipeline.geometry.dem import FramePoints
from shared.config import Settings
from shared.jobs import JobRecord, JobStore
from shared.pairs import pair_store
from shared.schemas import JobKind, JobOptions, JobStatus, PairTaskPayload, RoverPairsSource
from shared.storage import LocalArtifactStore, scratch_name
from tests.pipeline.mosaic.scenes import rocky_terrain, view_points
from tests.worker.sources import conftest as sources
from tests.worker.sources.conftest import NasaServer

# The local stand-in of NASA's raw-image APIs (fixtures of tests/worker/sources, found by name).
nasa_server, _server_data = sources.nasa_server, sources._server_data


def planned(jobs: JobStore, clocks: list[str], options: JobOptions | None = None) -> tuple[str, list[PairTaskPayload]]:
    job_id = str(uuid.uuid4())
    source = RoverPairsSource(mission="m2020", sol=340, sclks=clocks)
    options = options or JobOptions(formats=["stl"])
    jobs.create(JobRecord(id=job_id, kind=JobKind.rover, source=source, options=options, pair_count=len(clocks)))
    payloads = [
        PairTaskPayload(job_id=uuid.UUID(job_id), index=k, options=options, source=source.pair(c))
        for k, c in enumerate(clocks)
    ]
    pair_store(jobs).plan(job_id, payloads)
    jobs.start(job_id, "planner")
    return job_id, payloads


def test_a_record_without_a_camera_model_fails_its_pair(nasa_server: NasaServer, jobs, tmp_path: Path) -> None:
    # Mars 2020 Navcams have no nominal model to stand in (MSL's have): the pair cannot be placed.
    records = copy.deepcopy(nasa_server.m2020_images)
    for record in records:
        record["camera"].pop("camera_model_component_list", None)
        record["camera"]["camera_model_type"] = None
    nasa_server.m2020_images = records
    settings = nasa_server.settings(tmp_path)
    job_id, payloads = planned(jobs, ["697121915.250"])
    out = pair_tasks.run_pair(
        payloads[0].model_dump(mode="json"), worker="w", dispatch=1, settings=settings, jobs=jobs,
        store=LocalArtifactStore(tmp_path / "store"),
    )  # fmt: skip
    assert out == {"job_id": job_id, "index": 0, "status": "failed", "error": "camera_model_required"}
    (state,) = pair_store(jobs).states(job_id)
    assert state.progress.error is not None and "no camera model" in state.progress.error.detail
    final = pair_tasks.fuse_job(job_id, worker="w", settings=settings, jobs=jobs, store=LocalArtifactStore(tmp_path))
    assert final["error"] == "camera_model_required"  # the one pair's code is the job's


def _measured(jobs: JobStore, store: LocalArtifactStore, job_id: str, points: list[FramePoints]) -> None:
    pairs = pair_store(jobs)
    for index, fp in enumerate(points):
        store.root.mkdir(parents=True, exist_ok=True)
        path = store.root / f"p{index}.npz"
        fp.save(path)
        store.put_file(job_id, scratch_name(index), path)
        _, attempt = pairs.claim(job_id, index, worker="w", holder="h", dispatch=1, lease_s=30)
        pairs.finish(job_id, index, JobStatus.succeeded, attempt=attempt)


def test_pairs_from_different_sites_without_positions_fail_the_job(jobs, tmp_path: Path) -> None:
    terrain = rocky_terrain(3)
    points = [
        view_points(terrain, 0.0, pair_id="a", frame="rover(site=17,drive=1064)", rows=30, cols=50),
        view_points(terrain, 75.0, pair_id="b", frame="rover(site=18,drive=2)", rows=30, cols=50),
    ]
    points[0] = FramePoints(**{**points[0].__dict__, "info": {"site": 17, "drive": "1064"}})
    points[1] = FramePoints(**{**points[1].__dict__, "info": {"site": 18, "drive": "2"}})
    store = LocalArtifactStore(tmp_path / "store")
    job_id, _ = planned(jobs, ["1", "2"])
    _measured(jobs, store, job_id, points)
    out = pair_tasks.fuse_job(job_id, worker="w", settings=Settings(_env_file=None), jobs=jobs, store=store)
    assert out["status"] == "failed" and out["error"] == "mosaic_frames_incompatible"
    record = jobs.get(job_id)
    assert record is not None and "different sites" in (record.error_detail or "")
    assert not (store.root / job_id / "scratch").exists()


def test_pairs_that_do_not_reach_the_chosen_region_fail_the_job(jobs, tmp_path: Path) -> None:
    terrain = rocky_terrain(4)
    frame = "rover(site=1,drive=1)"
    points = [view_points(terrain, az, pair_id=str(k), frame=frame, rows=30, cols=50) for k, az in enumerate((0, 40))]
    far = {"e_min": 500, "e_max": 510, "n_min": 500, "n_max": 510}
    options = JobOptions.model_validate({"footprint": "region", "region": far, "formats": ["stl"]})
    store = LocalArtifactStore(tmp_path / "store")
    job_id, _ = planned(jobs, ["1", "2"], options)
    _measured(jobs, store, job_id, points)
    out = pair_tasks.fuse_job(job_id, worker="w", settings=Settings(_env_file=None), jobs=jobs, store=store)
    assert out["status"] == "failed" and out["error"] == "region_outside_data", out
    assert np.isfinite(points[0].points).all()
