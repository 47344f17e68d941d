"""Job records in Redis, worker heartbeats, and which queue a job goes to.

A job is one Redis hash ``<prefix>:job:<id>`` that expires ``job_retention_s`` after creation,
indexed newest-first in the sorted set ``<prefix>:jobs`` (score = creation time).  Status changes
are compare-and-set Lua scripts, so the API's cancel and the worker's progress never overwrite
each other: a record leaves a final state never, and ``running`` is entered only from
``queued`` or from ``running`` whose lease lapsed.

Leases (docs/RELIABILITY.md, "A lost worker"): a worker that claims a job holds a lease on it, an
entry of the sorted set ``<prefix>:leases`` (score = expiry), which its main process renews at
every heartbeat while the job runs.  A lease that lapses means the worker is dead or cut off; any
worker's reaper then moves the job back to ``queued`` with its ``dispatch`` number raised by one
and sends a new message.  Every attempt is fenced by its number: progress, cancel checks and the
final status of a superseded attempt are refused, and a message whose dispatch number is below
the record's (the broker's late redelivery of the first message) is dropped.

Pure redis-py: the API imports this module, so nothing here may pull in the pipeline.  The Lua
scripts behind the status changes are :mod:`shared.job_scripts`; the Celery settings are
:func:`shared.config.celery_config`.
"""

from __future__ import annotations

import json
import time
from datetime import UTC, datetime
from typing import Any

import redis
from pydantic import BaseModel, ConfigDict, Field

from shared import job_scripts
from shared.config import CPU_QUEUE, GPU_QUEUE, Settings
from shared.errors import CancelledError
from shared.schemas import (
    ARTIFACT_MEDIA_TYPES,
    GPU_STEREO_METHODS,
    ArtifactLink,
    ErrorResponse,
    JobKind,
    JobLinks,
    JobOptions,
    JobPublic,
    JobStatus,
    RoverPairsSource,
    RoverSource,
    StatedOptions,
    TaskInputs,
)

#: Celery task name the API sends and the worker registers (the API never imports the task).
TASK_NAME = "marsprint.reconstruct"
#: URL path of a job; artifact and event links hang off it.
JOB_PATH = "/v1/jobs/{job_id}"

_FINAL = ",".join(s.value for s in JobStatus if s.final)

#: An admitted job id counts against its owner this long before its record must exist.
_ADMISSION_GRACE_S = 60


def _now() -> float:
    return time.time()


class AttemptSuperseded(Exception):
    """Raised in an attempt that lost its lease: another attempt owns the job now; stop, publish nothing."""

    def __init__(self, job_id: str, attempt: int) -> None:
        super().__init__(f"job {job_id}: attempt {attempt} was superseded")
        self.job_id, self.attempt = job_id, attempt


class StoredArtifact(BaseModel):
    """A published artifact as the record keeps it."""

    model_config = ConfigDict(frozen=True)

    name: str
    size_bytes: int


class JobRecord(BaseModel):
    """Everything the store keeps about a job (the internal form of :class:`JobPublic`)."""

    model_config = ConfigDict(frozen=True)

    id: str
    kind: JobKind
    status: JobStatus = JobStatus.queued
    stage: str | None = None
    percent: float = 0.0
    queue: str = CPU_QUEUE
    attempts: int = 0
    created_at: float = Field(default_factory=_now)
    started_at: float | None = None
    finished_at: float | None = None
    updated_at: float = Field(default_factory=_now)
    cancel_requested: bool = False
    options: StatedOptions = Field(default_factory=JobOptions)
    inputs: TaskInputs | None = None
    source: RoverSource | RoverPairsSource | None = None
    #: Pairs of a multi-pair job (0 for one pair or a DEM); their states are in shared.pairs.
    pair_count: int = 0
    error_code: str | None = None
    error_detail: str | None = None
    artifacts: list[StoredArtifact] = Field(default_factory=list)
    owner: str | None = None
    worker: str | None = None
    #: How many messages were sent for the job (1 + requeues after a lost worker).
    dispatch: int = 1
    #: Worker instance holding the lease while ``running``.
    lease: str | None = None

    def to_hash(self) -> dict[str, str]:
        """Flatten to Redis hash fields (JSON for nested values, '' for None)."""
        out: dict[str, str] = {}
        for key, value in self.model_dump(mode="json").items():
            if value is None:
                continue
            out[key] = json.dumps(value) if isinstance(value, (dict, list, bool)) else str(value)
        return out

    @classmethod
    def from_hash(cls, data: dict[str, str]) -> JobRecord:
        """Inverse of :meth:`to_hash`."""
        nested = {"options", "inputs", "source", "artifacts", "cancel_requested"}
        fields: dict[str, Any] = {k: (json.loads(v) if k in nested else v) for k, v in data.items()}
        return cls.model_validate(fields)

    def to_public(self) -> JobPublic:
        """Return the client view: ISO timestamps, error object, artifact links."""
        base = JOB_PATH.format(job_id=self.id)
        error = None
        if self.error_code is not None:
            error = ErrorResponse(code=self.error_code, detail=self.error_detail or "")
        return JobPublic(
            id=self.id,
            kind=self.kind,
            status=self.status,
            stage=self.stage,
            percent=round(min(100.0, max(0.0, self.percent)), 1),
            queue=self.queue,
            attempts=self.attempts,
            created_at=_stamp(self.created_at),
            started_at=_stamp(self.started_at),
            finished_at=_stamp(self.finished_at),
            updated_at=_stamp(self.updated_at),
            cancel_requested=self.cancel_requested,
            options=self.options,
            source=self.source,
            error=error,
            artifacts=[
                ArtifactLink(
                    name=a.name,
                    media_type=ARTIFACT_MEDIA_TYPES[a.name],
                    size_bytes=a.size_bytes,
                    href=f"{base}/artifacts/{a.name}",
                )
                for a in self.artifacts
                if a.name in ARTIFACT_MEDIA_TYPES
            ],
            links=JobLinks.model_validate({"self": base, "events": f"{base}/events", "metrics": f"{base}/metrics"}),
        )


class Claim(BaseModel):
    """What :meth:`JobStore.claim` decided about one delivered message."""

    model_config = ConfigDict(frozen=True)

    #: ``claimed``; else why the message is dropped: ``unknown``, ``final``, ``stale`` (an older
    #: dispatch than the record's) or ``leased`` (a live worker runs the job).
    outcome: str
    record: JobRecord | None = None

    @property
    def attempt(self) -> int:
        """The attempt number this claim runs as (0 when not claimed)."""
        return 0 if self.record is None else self.record.attempts


def _stamp(ts: float | None) -> datetime | None:
    return None if ts is None else datetime.fromtimestamp(ts, tz=UTC)


class JobStore:
    """Job records, the job index and worker heartbeats in one Redis database.

    Parameters
    ----------
    client : redis.Redis
        A client built with ``decode_responses=True``.
    retention_s : int
        Lifetime of a record from its creation, seconds.
    prefix : str
        Key prefix (lets several deployments share one Redis).
    """

    def __init__(self, client: redis.Redis, *, retention_s: int, prefix: str = "marsprint") -> None:
        self.redis = client
        self.retention_s = retention_s
        self.prefix = prefix
        self._transition = client.register_script(job_scripts.TRANSITION)
        self._admit = client.register_script(job_scripts.ADMIT)
        self._claim = client.register_script(job_scripts.CLAIM)
        self._renew = client.register_script(job_scripts.RENEW)
        self._reap = client.register_script(job_scripts.REAP)

    @classmethod
    def from_settings(cls, settings: Settings) -> JobStore:
        """Connect (lazily) to ``settings.redis_url``."""
        client = redis.Redis.from_url(
            settings.redis_url, decode_responses=True, socket_connect_timeout=5, socket_timeout=10
        )
        return cls(client, retention_s=settings.job_retention_s, prefix=settings.redis_prefix)

    # --- keys -------------------------------------------------------------------------------
    def _job_key(self, job_id: str) -> str:
        return f"{self.prefix}:job:{job_id}"

    def _index_key(self, owner: str | None) -> str:
        return f"{self.prefix}:jobs" if owner is None else f"{self.prefix}:jobs:owner:{owner}"

    # --- records ----------------------------------------------------------------------------
    def ping(self) -> bool:
        """Return True when Redis answers."""
        try:
            return bool(self.redis.ping())
        except redis.RedisError:
            return False

    def create(self, record: JobRecord) -> None:
        """Store a new record (queued) and index it."""
        key = self._job_key(record.id)
        pipe = self.redis.pipeline(transaction=True)
        fields: dict[Any, Any] = record.to_hash()
        pipe.hset(key, mapping=fields)
        pipe.expire(key, self.retention_s)
        for index in {self._index_key(None), self._index_key(record.owner)}:
            pipe.zadd(index, {record.id: record.created_at})
            pipe.zremrangebyscore(index, "-inf", record.created_at - self.retention_s)
        pipe.execute()

    def admit(self, owner: str, job_id: str, *, quota: int) -> tuple[bool, int]:
        """Count ``job_id`` against ``owner``'s quota of unfinished jobs, atomically.

        Call it before storing anything of the job; an admitted id that never gets a record
        stops counting after a minute.

        Returns
        -------
        (bool, int)
            Whether the job was admitted and, when it was refused, how many unfinished jobs the
            owner has (0 when admitted).
        """
        result = int(
            self._admit(
                keys=[f"{self.prefix}:active:owner:{owner}"],
                args=[quota, job_id, self._job_key(""), _now(), _ADMISSION_GRACE_S, self.retention_s],
            )
        )
        return (True, 0) if result < 0 else (False, result)

    def get(self, job_id: str) -> JobRecord | None:
        """Return the record, or None when unknown or expired."""
        data = self.redis.hgetall(self._job_key(job_id))
        return JobRecord.from_hash(data) if data else None  # type: ignore[arg-type]

    def page(self, *, offset: int = 0, limit: int = 20, owner: str | None = None) -> tuple[list[JobRecord], int]:
        """Return one page of records, newest first, and how many are retained in all."""
        index = self._index_key(owner)
        self.redis.zremrangebyscore(index, "-inf", _now() - self.retention_s)
        total = int(self.redis.zcard(index))
        ids: list[str] = self.redis.zrevrange(index, offset, offset + limit - 1)  # type: ignore[assignment]
        pipe = self.redis.pipeline(transaction=False)
        for job_id in ids:
            pipe.hgetall(self._job_key(job_id))
        records = [JobRecord.from_hash(d) for d in pipe.execute() if d]
        return records, total

    def _apply(
        self, job_id: str, allowed: str, fields: dict[str, Any], incr: str = "", fence: tuple[str, Any] | None = None
    ) -> bool:
        args: list[Any] = [allowed, incr, *(("", "") if fence is None else (fence[0], str(fence[1])))]
        fields = {**fields, "updated_at": _now()}
        for key, value in fields.items():
            args += [key, json.dumps(value) if isinstance(value, (bool, list, dict)) else str(value)]
        return bool(self._transition(keys=[self._job_key(job_id)], args=args))

    def start(self, job_id: str, worker: str) -> JobRecord | None:
        """Mark the job running on ``worker`` (attempts + 1); None when it is final or unknown."""
        if not self._apply(
            job_id, "queued,running", {"status": "running", "started_at": _now(), "worker": worker}, "attempts"
        ):
            return None
        return self.get(job_id)

    def progress(self, job_id: str, stage: str, percent: float, *, attempt: int | None = None) -> bool:
        """Record the current stage and percent of a running job (of ``attempt`` only, when given)."""
        fence = None if attempt is None else ("attempts", attempt)
        return self._apply(job_id, "running", {"stage": stage, "percent": round(percent, 2)}, fence=fence)

    def finish(
        self,
        job_id: str,
        status: JobStatus,
        *,
        error: ErrorResponse | None = None,
        artifacts: list[StoredArtifact] | None = None,
        attempt: int | None = None,
        lease: str | None = None,
    ) -> bool:
        """Move a running job to a final state; False when it already was final.

        ``attempt`` (the number :meth:`claim` gave) or ``lease`` (the worker instance) fences the
        change: a superseded attempt, or a worker that no longer holds the job, changes nothing.
        """
        if not status.final:
            raise ValueError(f"{status} is not a final status")
        fields: dict[str, Any] = {"status": status.value, "finished_at": _now()}
        if status is JobStatus.succeeded:
            fields["percent"] = 100.0
        if error is not None:
            fields |= {"error_code": error.code, "error_detail": error.detail}
        if artifacts is not None:
            fields["artifacts"] = [a.model_dump() for a in artifacts]
        fence = ("attempts", attempt) if attempt is not None else None if lease is None else ("lease", lease)
        return self._apply(job_id, "queued,running", fields, fence=fence)

    def annotate(self, job_id: str, *, attempt: int, **fields: Any) -> bool:
        """Set plain fields (``pair_count``…) of a running job, fenced by ``attempt``."""
        return self._apply(job_id, "running", fields, fence=("attempts", attempt))

    def request_cancel(self, job_id: str) -> JobRecord | None:
        """Cancel a queued job now, or flag a running one; the record after, None when unknown."""
        cancelled = ErrorResponse(code=CancelledError.code, detail="cancelled by the client before it started")
        if not self._apply(
            job_id,
            JobStatus.queued.value,
            {
                "status": JobStatus.cancelled.value,
                "finished_at": _now(),
                "cancel_requested": True,
                "error_code": cancelled.code,
                "error_detail": cancelled.detail,
            },
        ):
            self._apply(job_id, JobStatus.running.value, {"cancel_requested": True})
        return self.get(job_id)

    def cancel_requested(self, job_id: str) -> bool:
        """Return True when a client asked to cancel (read at every stage boundary)."""
        return self.redis.hget(self._job_key(job_id), "cancel_requested") == "true"

    # --- leases -----------------------------------------------------------------------------
    def _lease_keys(self) -> tuple[str, str]:
        return f"{self.prefix}:leases", f"{self.prefix}:redispatch"

    def claim(self, job_id: str, *, worker: str, holder: str, dispatch: int, lease_s: float) -> Claim:
        """Claim the job for a new attempt under a lease of ``lease_s`` seconds held by ``holder``.

        Parameters
        ----------
        worker : str
            Worker node name (recorded on the job, shown to clients).
        holder : str
            The worker instance that renews the lease (unique per process start).
        dispatch : int
            The dispatch number the message carries (1 for the API's own message).
        lease_s : float
            Seconds the lease lasts unless renewed.
        """
        leases, _ = self._lease_keys()
        outcome, _n = self._claim(
            keys=[self._job_key(job_id), leases], args=[dispatch, holder, worker, repr(_now()), lease_s, job_id]
        )
        names = {1: "claimed", 0: "unknown", -1: "final", -2: "stale", -3: "leased"}
        name = names[int(outcome)]
        return Claim(outcome=name, record=self.get(job_id) if name == "claimed" else None)

    def renew(self, job_id: str, holder: str, lease_s: float) -> bool:
        """Extend ``holder``'s lease on a running job; False when the job is no longer its own."""
        leases, _ = self._lease_keys()
        return bool(self._renew(keys=[self._job_key(job_id), leases], args=[holder, lease_s, job_id]))

    def superseded(self, job_id: str, attempt: int) -> bool:
        """Return True when ``attempt`` no longer runs the job (a later attempt claimed it, or it was requeued)."""
        status, attempts = self.redis.hmget(self._job_key(job_id), ["status", "attempts"])
        return status != JobStatus.running.value or attempts != str(attempt)

    def redis_now(self) -> float:
        """Redis's clock, seconds since the epoch (the clock leases are kept in)."""
        sec, usec = self.redis.time()
        return float(sec) + float(usec) / 1e6

    def reap(self) -> list[tuple[str, int]]:
        """Requeue every running job whose lease lapsed; return ``(job id, new dispatch)`` pairs.

        Atomic per job: of several reapers racing on one job, exactly one gets it.  Each requeued
        job waits in the outbox until :meth:`dispatched` confirms its message was sent.
        """
        leases, outbox = self._lease_keys()
        due: list[str] = self.redis.zrangebyscore(leases, "-inf", self.redis_now())  # type: ignore[assignment]
        out = []
        for job_id in due:
            dispatch = int(self._reap(keys=[self._job_key(job_id), leases, outbox], args=[job_id, repr(_now())]))
            if dispatch:
                out.append((job_id, dispatch))
        return out

    def undispatched(self, older_than_s: float) -> list[tuple[JobRecord, int]]:
        """Requeued jobs whose message was not confirmed sent ``older_than_s`` ago (their reaper died)."""
        _, outbox = self._lease_keys()
        cutoff = self.redis_now() - older_than_s
        ids: list[str] = self.redis.zrangebyscore(outbox, "-inf", cutoff)  # type: ignore[assignment]
        out = []
        for job_id in ids:
            record = self.get(job_id)
            if record is None or record.status is not JobStatus.queued:
                self.redis.zrem(outbox, job_id)
            else:
                out.append((record, record.dispatch))
        return out

    def lease_expiry(self, job_id: str) -> float | None:
        """When the job's lease lapses (Redis clock), None when it holds none."""
        score = self.redis.zscore(self._lease_keys()[0], job_id)
        return None if score is None else float(score)

    def dispatched(self, job_id: str) -> None:
        """Confirm the requeued job's message was handed to the broker."""
        self.redis.zrem(self._lease_keys()[1], job_id)

    # --- workers ----------------------------------------------------------------------------
    # Heartbeats live in one hash (payloads) and one sorted set (expiry times), so finding the
    # live workers never scans the keyspace, however many job records Redis holds.
    def _workers_keys(self) -> tuple[str, str]:
        return f"{self.prefix}:workers", f"{self.prefix}:workers:expiry"

    def heartbeat(self, worker: str, info: dict[str, Any], ttl_s: float) -> None:
        """Announce a live worker for ``ttl_s`` seconds (and drop workers whose beat lapsed)."""
        payloads, expiry = self._workers_keys()
        now = _now()
        stale: list[str] = self.redis.zrangebyscore(expiry, "-inf", now)  # type: ignore[assignment]
        pipe = self.redis.pipeline(transaction=True)
        pipe.hset(payloads, worker, json.dumps(info))
        pipe.zadd(expiry, {worker: now + ttl_s})
        for name in stale:
            if name != worker:
                pipe.hdel(payloads, name)
                pipe.zrem(expiry, name)
        pipe.execute()

    def forget_worker(self, worker: str) -> None:
        """Remove a worker's heartbeat (clean shutdown)."""
        payloads, expiry = self._workers_keys()
        pipe = self.redis.pipeline(transaction=True)
        pipe.hdel(payloads, worker)
        pipe.zrem(expiry, worker)
        pipe.execute()

    def live_workers(self) -> list[dict[str, Any]]:
        """Heartbeat payloads of workers seen within their TTL."""
        payloads, expiry = self._workers_keys()
        names: list[str] = self.redis.zrangebyscore(expiry, _now(), "+inf")  # type: ignore[assignment]
        if not names:
            return []
        values: list[str | None] = self.redis.hmget(payloads, names)  # type: ignore[assignment]
        return [json.loads(v) for v in values if v]


def queue_for(options: JobOptions, live_queues: set[str], *, gpu_fallback_to_cpu: bool) -> str:
    """Queue a job goes to: learned matchers to ``gpu`` unless no worker serves it.

    Parameters
    ----------
    options : JobOptions
        The job's options (its stereo method decides).
    live_queues : set of str
        Queues consumed by workers whose heartbeat is current.
    gpu_fallback_to_cpu : bool
        Send GPU methods to ``cpu`` when no live worker consumes ``gpu`` (the worker then runs
        the network on its CPU); otherwise they wait for a GPU worker.
    """
    if options.stereo not in GPU_STEREO_METHODS:
        return CPU_QUEUE
    if GPU_QUEUE in live_queues or not gpu_fallback_to_cpu:
        return GPU_QUEUE
    return CPU_QUEUE
