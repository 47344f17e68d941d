"""Multi-pair jobs on Celery: plan the pairs, a ``marsprint.pair`` task each, ``marsprint.fuse`` as chord callback.

A thin adapter like :mod:`services.worker.tasks` (the numerical work is ``pipeline.mosaic``):

1. ``marsprint.reconstruct`` receives the job (the API sends every job so); for several pairs
   :func:`plan_job` claims it under the job's lease, resolves the pairs (the named clocks, or
   every pair at the rover's position from the raw-image listing, capped by
   ``Settings.max_pairs_per_job``), records them (:mod:`shared.pairs`), sends the chord and
   hands the job over: its lease is dropped, each pair carries its own.
2. :func:`run_pair` (task ``marsprint.pair``, on any worker): fetch or load, rectify, match and
   back-project one pair (``mosaic.pair_points``) and keep its ``FramePoints`` as npz in the
   job's scratch area; a pair that fails is recorded and the task still returns, so the chord
   completes and the fusion skips it.
3. :func:`fuse_job` (task ``marsprint.fuse``, task id = job id): claims the job under its lease
   again, fuses the pairs that succeeded and prints (``mosaic.fuse_and_print``), publishes,
   finishes the job and removes the scratch area.

Lost work (docs/RELIABILITY.md): a lost pair is requeued by the reapers when its lease lapses
and re-sent into the same chord (services/worker/reaper.py); a lost planner or fusion is
requeued like any job and resumes here (the plan is recorded once, a sent chord is never sent
again, and a fusion runs only when every pair is final); attempts are fenced throughout, so a
job taken over never publishes twice.
"""

from __future__ import annotations

import logging
import tempfile
from pathlib import Path
from typing import TYPE_CHECKING, Any

import redis
from celery import Task
from celery.exceptions import Ignore

from services.worker import tasks
from services.worker.failures import job_failure
from shared.config import Settings, get_settings
from shared.errors import AllPairsFailedError, CancelledError, InputError, InternalError, TooManyPairsError
from shared.jobs import AttemptSuperseded, JobStore
from shared.pairs import FUSE_TASK_NAME, PAIR_TASK_NAME, PAIRS_SHARE, PairState, PairStore, pair_store
from shared.schemas import (
    ErrorResponse,
    JobStatus,
    PairTaskPayload,
    RoverPairsSource,
    TaskPayload,
)
from shared.storage import ArtifactStore, scratch_name, store_from_settings

if TYPE_CHECKING:
    from celery import Celery

    from services.worker.pipeline.run import RunInput

logger = logging.getLogger("marsprint.worker")


def resolve_pairs(task: TaskPayload, settings: Settings) -> list[PairTaskPayload]:
    """Return the pair tasks of a multi-pair job, in request order.

    Raises
    ------
    TooManyPairsError
        More pairs than ``settings.max_pairs_per_job`` (named, at the position, or uploaded).
    SourceError, RoverPositionAmbiguousError
        ``all_at_position`` could not be resolved from the listing.
    """
    cap = settings.max_pairs_per_job
    out: list[PairTaskPayload] = []
    if isinstance(task.source, RoverPairsSource):
        source = task.source
        if source.sclks is not None:
            clocks = list(source.sclks)
        else:
            from services.worker.sources.listing import list_stereo_pairs, pairs_at_position

            listed = list_stereo_pairs(source.mission.value, source.sol, source.camera.value, settings=settings)
            clocks = [p.sclk for p in pairs_at_position(listed, source.sclk, settings.sclk_tolerance_s)]
        if len(clocks) > cap:
            raise TooManyPairsError(
                f"{len(clocks)} stereo pairs at that position; this deployment fuses at most {cap} per job "
                "(name the clocks you want with `sclks`)",
                pairs=len(clocks),
                limit=cap,
            )
        for index, clock in enumerate(clocks):
            one = source.pair(clock)
            out.append(PairTaskPayload(job_id=task.job_id, index=index, options=task.options, source=one))
    elif task.inputs is not None and task.inputs.pairs is not None:
        if len(task.inputs.pairs) > cap:
            raise TooManyPairsError(f"{len(task.inputs.pairs)} pairs; the limit is {cap}", limit=cap)
        for index, pair in enumerate(task.inputs.pairs):
            out.append(PairTaskPayload(job_id=task.job_id, index=index, options=task.options, inputs=pair))
    return out


def plan_job(
    task: TaskPayload,
    *,
    worker: str,
    dispatch: int | None,
    settings: Settings,
    jobs: JobStore,
    store: ArtifactStore,
    celery: Celery,
) -> dict[str, Any]:
    """Start a multi-pair job: claim it, record its pairs, send the chord, hand the job over."""
    job_id = str(task.job_id)
    record, attempt = tasks.claim_or_start(jobs, job_id, worker=worker, dispatch=dispatch, lease_s=settings.job_lease_s)
    if record is None:
        return {"job_id": job_id, "status": "skipped"}
    pairs = pair_store(jobs)
    if pairs.sent(job_id):
        # A requeue: the planner (or a fusion) was lost after the chord went out.
        states = pairs.states(job_id)
        if states and all(s.final for s in states):
            return fuse_job(job_id, worker=worker, settings=settings, jobs=jobs, store=store, claimed=attempt)
        _hand_over(jobs, pairs, job_id)
        return {"job_id": job_id, "status": "pairs running"}
    try:
        if jobs.cancel_requested(job_id):
            raise CancelledError("job cancelled before it started", stage="queued")
        jobs.progress(job_id, "fetch", 0.0, attempt=attempt)
        payloads = resolve_pairs(task, settings)
    except Exception as exc:  # noqa: BLE001 - every outcome is mapped in failures.py
        failure = job_failure(exc, settings=settings, stage="fetch", job_id=job_id)
        jobs.finish(job_id, failure.status, error=failure.error, attempt=attempt)
        logger.info("job %s: %s (%s) while planning its pairs", job_id, failure.status.value, failure.error.code)
        return {"job_id": job_id, "status": failure.status.value, "error": failure.error.code}
    pairs.plan(job_id, payloads)
    count = pairs.count(job_id)
    jobs.annotate(job_id, attempt=record.attempts, pair_count=count)
    if attempt is not None:
        tasks.check(jobs, job_id, attempt)  # a superseded planner sends nothing
    send_chord(celery, job_id, [s.payload for s in pairs.states(job_id, count)], queue=record.queue)
    pairs.mark_sent(job_id)
    jobs.progress(job_id, "pairs", 0.0)
    _hand_over(jobs, pairs, job_id)
    logger.info("job %s: %d pair tasks sent", job_id, count)
    return {"job_id": job_id, "status": "planned", "pairs": count}


def send_chord(celery: Celery, job_id: str, payloads: list[PairTaskPayload], *, queue: str) -> None:
    """Send the pair tasks as a group whose chord callback is the fusion (task id = job id)."""
    from celery import chord, group

    header = group(
        celery.signature(
            PAIR_TASK_NAME,
            args=[p.model_dump(mode="json")],
            kwargs={"dispatch": 1},
            task_id=PairStore.member(job_id, p.index),
            queue=queue,
            immutable=True,
        )
        for p in payloads
    )
    # A fixed group id: a chord sent again by a requeued planner (lost between sending and
    # recording it) counts into the same chord, where each pair's one live attempt counts once.
    header.options["task_id"] = f"{job_id}:pairs"
    # The fusion runs on the cpu queue: it matches nothing, it fuses points and prints.
    callback = celery.signature(FUSE_TASK_NAME, args=[job_id], task_id=job_id, immutable=True, ignore_result=True)
    chord(header)(callback)


def _hand_over(jobs: JobStore, pairs: PairStore, job_id: str) -> None:
    # From here the pairs' own leases guard the work; a job lease would lapse while they run.
    leases = f"{jobs.prefix}:leases"
    pairs.release_job(job_id, tasks.INSTANCE, f"{jobs.prefix}:job:{job_id}", leases)


class _PairHooks:
    """Progress and cancel callbacks of one pair: its own record, and the job's aggregate percent."""

    def __init__(self, jobs: JobStore, pairs: PairStore, job_id: str, index: int, attempt: int, count: int) -> None:
        self.jobs, self.pairs, self.job_id, self.index, self.attempt = jobs, pairs, job_id, index, attempt
        self.count, self.stage = count, "inputs"

    def progress(self, stage: str, fraction: float) -> None:
        self.stage = stage
        try:
            self.pairs.progress(self.job_id, self.index, stage, 100.0 * fraction, attempt=self.attempt)
            self.jobs.progress(self.job_id, "pairs", self.pairs.job_percent(self.job_id, self.count))
        except redis.RedisError as exc:
            logger.warning("job %s pair %d: progress not recorded: %s", self.job_id, self.index, exc)

    def check(self) -> None:
        if tasks.orphaned():
            raise AttemptSuperseded(self.job_id, self.attempt)
        try:
            lost = self.pairs.superseded(self.job_id, self.index, self.attempt)
        except redis.RedisError:
            return
        if lost:
            raise AttemptSuperseded(self.job_id, self.attempt)

    def should_cancel(self) -> bool:
        self.check()
        try:
            record = self.jobs.get(self.job_id)
        except redis.RedisError:
            return False
        return record is None or record.cancel_requested or record.status.final


def run_pair(
    payload: dict[str, Any],
    *,
    worker: str,
    dispatch: int,
    settings: Settings,
    jobs: JobStore,
    store: ArtifactStore,
    chord: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """Compute one pair's points into the job's scratch area; record the pair's outcome.

    Raises
    ------
    celery.exceptions.Ignore
        The message is not this pair's live attempt (stale, duplicate, superseded): it must not
        count in the chord, the live attempt does.
    """
    task = PairTaskPayload.model_validate(payload)
    job_id, index = str(task.job_id), task.index
    pairs = pair_store(jobs)
    outcome, attempt = pairs.claim(
        job_id, index, worker=worker, holder=tasks.INSTANCE, dispatch=dispatch, lease_s=settings.job_lease_s
    )
    if outcome != "claimed":
        logger.info("job %s pair %d: message of dispatch %d dropped (%s)", job_id, index, dispatch, outcome)
        raise Ignore()
    if chord is not None:
        pairs.remember_chord(job_id, index, chord)
    hooks = _PairHooks(jobs, pairs, job_id, index, attempt, pairs.count(job_id))
    status, error = JobStatus.succeeded, None
    with tempfile.TemporaryDirectory(prefix=f"marsprint-{job_id}-{index}-", dir=settings.work_dir) as tmp:
        try:
            if hooks.should_cancel():
                raise CancelledError("job cancelled before this pair started", stage="queued")
            points_path = _pair_points(task, Path(tmp), settings, store, hooks)
            hooks.check()  # a superseded attempt writes nothing
            store.put_file(job_id, scratch_name(index), points_path)
        except AttemptSuperseded:
            logger.warning("job %s pair %d: attempt %d superseded; stopped", job_id, index, attempt)
            raise Ignore() from None
        except Exception as exc:  # noqa: BLE001 - a failed pair is reported and skipped
            failure = job_failure(exc, settings=settings, stage=hooks.stage, job_id=job_id)
            status, error = failure.status, failure.error
    if not pairs.finish(job_id, index, status, error=error, attempt=attempt):
        raise Ignore()  # taken over meanwhile: the other attempt counts
    try:
        jobs.progress(job_id, "pairs", pairs.job_percent(job_id, hooks.count))
    except redis.RedisError as exc:
        logger.warning("job %s: progress not recorded: %s", job_id, exc)
    logger.info("job %s pair %d: %s%s", job_id, index, status.value, f" ({error.code})" if error else "")
    return {"job_id": job_id, "index": index, "status": status.value, **({"error": error.code} if error else {})}


def _pair_points(task: PairTaskPayload, tmp: Path, settings: Settings, store: ArtifactStore, hooks: _PairHooks) -> Path:
    from services.worker import prepare
    from services.worker.pipeline import mosaic

    out_dir = tmp / "out"
    cancel = hooks.should_cancel
    ctx = prepare.run_context(settings, task.options, out_dir, progress=hooks.progress, should_cancel=cancel)
    job: RunInput
    if task.source is not None:
        job = prepare.fetch_rover_pair(
            task.source, settings, tmp / "source", progress=hooks.progress, should_cancel=hooks.should_cancel
        )
    elif task.inputs is not None:
        hooks.progress("inputs", 0.0)
        names = task.inputs
        job_id = str(task.job_id)
        files = {n: store.fetch(job_id, n, tmp / n) for n in (names.left, names.right)}
        if names.left_model is None or names.right_model is None:
            raise InputError(f"upload pair {task.index} has no camera models")
        lm = store.fetch(job_id, names.left_model, tmp / names.left_model)
        rm = store.fetch(job_id, names.right_model, tmp / names.right_model)
        job = prepare.load_raw_pair(files[names.left], files[names.right], lm, rm, settings)
    else:
        raise InputError("pair task without a source")
    points = mosaic.pair_points(job, ctx, pair_id=task.label)
    path = tmp / "points.npz"
    points.save(path)
    return path


def fuse_job(
    job_id: str,
    *,
    worker: str,
    settings: Settings,
    jobs: JobStore,
    store: ArtifactStore,
    claimed: int | None = None,
) -> dict[str, Any]:
    """Fuse the pairs that succeeded, print, publish and finish the job (the chord's callback).

    ``claimed`` is the attempt when the caller already holds the job (a requeued planner).
    """
    record = jobs.get(job_id)
    pairs = pair_store(jobs)
    if record is None or record.status.final:
        _drop_scratch(store, job_id)
        return {"job_id": job_id, "status": "skipped"}
    states = pairs.states(job_id, record.pair_count or None)
    if not states or not all(s.final for s in states):
        logger.info("job %s: fusion deferred, pairs still running", job_id)
        return {"job_id": job_id, "status": "waiting"}
    attempt = claimed
    if attempt is None:
        claim = tasks.claim(jobs, job_id, worker=worker, dispatch=record.dispatch, lease_s=settings.job_lease_s)
        if claim.record is None:
            return {"job_id": job_id, "status": "skipped"}
        attempt = claim.attempt
    hooks = tasks._JobHooks(jobs, job_id, attempt)
    status, error, artifacts = JobStatus.succeeded, None, None
    with tempfile.TemporaryDirectory(prefix=f"marsprint-{job_id}-fuse-", dir=settings.work_dir) as tmp:
        try:
            artifacts = _fuse(record.options, states, Path(tmp), job_id, settings, store, hooks)
        except AttemptSuperseded:
            logger.warning("job %s: fusion attempt %d superseded; nothing published", job_id, attempt)
            return {"job_id": job_id, "status": "superseded"}
        except Exception as exc:  # noqa: BLE001 - mapped in failures.py
            failure = job_failure(exc, settings=settings, stage=hooks.stage, job_id=job_id)
            status, error = failure.status, failure.error
            if failure.discard_outputs:
                tasks._discard(store, job_id)
    tasks._finish_durably(jobs, job_id, status, error, artifacts, attempt)
    _drop_scratch(store, job_id)
    logger.info("job %s: %s%s", job_id, status.value, f" ({error.code})" if error else "")
    return {"job_id": job_id, "status": status.value, **({"error": error.code} if error else {})}


def _fuse(
    options: Any, states: list[PairState], tmp: Path, job_id: str, settings: Settings, store: ArtifactStore, hooks: Any
) -> Any:
    from services.worker import prepare
    from services.worker.pipeline import mosaic
    from services.worker.pipeline.geometry.dem import FramePoints

    def progress(stage: str, fraction: float) -> None:
        hooks.progress(stage, (PAIRS_SHARE + (100.0 - PAIRS_SHARE) * fraction) / 100.0)

    if hooks.should_cancel() or any(s.progress.status is JobStatus.cancelled for s in states):
        raise CancelledError("job cancelled", stage="pairs")
    done = [s for s in states if s.progress.status is JobStatus.succeeded]
    failures = [
        mosaic.PairFailure(s.payload.label, s.progress.error.code, s.progress.error.detail)
        for s in states
        if s.progress.status is JobStatus.failed and s.progress.error is not None
    ]
    if not done:
        raise _all_failed(states)
    points = []
    for s in done:
        path = store.fetch(job_id, scratch_name(s.progress.index), tmp / f"pair-{s.progress.index}.npz")
        points.append(FramePoints.load(path))
    out_dir = tmp / "out"
    # The pairs were matched by their own tasks: fusing and printing needs no matcher weights.
    ctx = prepare.run_context(
        settings, options, out_dir, progress=progress, should_cancel=hooks.should_cancel,
        learned=prepare.learned_config(settings),
    )  # fmt: skip
    mosaic.fuse_and_print(points, ctx, failures=tuple(failures))
    return tasks._publish(store, job_id, out_dir, hooks)


def _all_failed(states: list[PairState]) -> Exception:
    errors = [s.progress.error or ErrorResponse(code=InternalError.code, detail="") for s in states]
    detail = "; ".join(f"{s.payload.label}: {e.code} ({e.detail})" for s, e in zip(states, errors, strict=True))
    codes = {e.code for e in errors}
    if len(codes) == 1:
        # One cause for every pair: the job fails with that code (a client branches on it).
        from shared.errors import ERROR_CODES, MarsprintError

        klass = ERROR_CODES.get(codes.pop(), AllPairsFailedError)
        error = klass.__new__(klass)  # its own constructor may want the fields of one failure
        MarsprintError.__init__(error, f"every pair failed: {detail}")
        return error
    return AllPairsFailedError(f"every pair failed: {detail}")


def _drop_scratch(store: ArtifactStore, job_id: str) -> None:
    try:
        store.delete_scratch(job_id)
    except Exception as exc:  # noqa: BLE001 - the job's retention prunes it anyway
        logger.warning("job %s: scratch not removed: %s", job_id, exc)


def resend_pair(celery: Celery, state: PairState, queue: str) -> None:
    """Send a requeued pair's message again, into the chord it belonged to (reaper's ``send_pair``)."""
    chord = state.chord or {}
    celery.send_task(
        PAIR_TASK_NAME,
        args=[state.payload.model_dump(mode="json")],
        kwargs={"dispatch": state.dispatch},
        task_id=PairStore.member(str(state.payload.job_id), state.payload.index),
        queue=queue,
        chord=chord.get("chord"),
        group_id=chord.get("group_id"),
        group_index=chord.get("group_index"),
    )


# --- the Celery tasks ---------------------------------------------------------------------------
from services.worker.celery_app import app  # noqa: E402 - the tasks need the configured app
from services.worker.tasks import JobTask  # noqa: E402


class PairTask(Task):  # type: ignore[misc]
    """Base of the pair task: a pair Celery gave up on (hard time limit) is recorded as failed."""

    def on_failure(self, exc: BaseException, task_id: str, args: Any, kwargs: Any, einfo: Any) -> None:
        """Mark the pair failed; when it was the last one running, start the fusion on the rest.

        A header task that fails breaks Celery's chord (its callback is never called), so the
        fusion is sent here instead; it runs only once every pair is final, and only once.
        """
        parsed = PairStore.parse_member(task_id)
        if parsed is None:
            return
        settings = get_settings()
        jobs = JobStore.from_settings(settings)
        error = job_failure(exc, settings=settings, job_id=parsed[0]).error
        try:
            pairs = pair_store(jobs)
            pairs.finish(*parsed, JobStatus.failed, error=error, attempt=None)
            if all(s.final for s in pairs.states(parsed[0])):
                app.send_task(FUSE_TASK_NAME, args=[parsed[0]], task_id=parsed[0], ignore_result=True)
        except redis.RedisError as store_exc:
            logger.error("job %s pair %d: could not record its failure: %s", *parsed, store_exc)


@app.task(name=PAIR_TASK_NAME, bind=True, base=PairTask, ignore_result=False)  # type: ignore[untyped-decorator]
def pair(self: Any, payload: dict[str, Any], dispatch: int = 1) -> dict[str, Any]:
    """One pair of a multi-pair job (its result counts in the chord that fuses the pairs)."""
    settings = get_settings()
    request = self.request
    chord = {"chord": request.chord, "group_id": request.group, "group_index": request.group_index}
    return run_pair(
        payload,
        worker=request.hostname or "worker",
        dispatch=dispatch,
        settings=settings,
        jobs=JobStore.from_settings(settings),
        store=store_from_settings(settings),
        chord=chord if request.chord else None,
    )


@app.task(name=FUSE_TASK_NAME, bind=True, base=JobTask)  # type: ignore[untyped-decorator]
def fuse(self: Any, job_id: str) -> dict[str, Any]:
    """Run the chord's callback: fuse the pairs and print (task id = job id, so its lease is renewed)."""
    settings = get_settings()
    return fuse_job(
        job_id,
        worker=self.request.hostname or "worker",
        settings=settings,
        jobs=JobStore.from_settings(settings),
        store=store_from_settings(settings),
    )
