"""Job records in Redis, worker heartbeats, and the Celery settings both services share.

A job is one Redis hash ``<prefix>:job:<id>`` that expires ``job_retention_s`` after creation,
indexed newest-first in the sorted set ``<prefix>:jobs`` (score = creation time).  Status changes
are compare-and-set Lua scripts, so the API's cancel and the worker's progress never overwrite
each other: a record leaves a final state never, and ``running`` is entered only from
``queued`` or ``running`` (a redelivered job after its worker died).

Pure redis-py: the API imports this module, so nothing here may pull in the pipeline.
"""

from __future__ import annotations

import json
import time
from datetime import UTC, datetime
from typing import Any

import redis
from pydantic import BaseModel, ConfigDict, Field

from shared.config import Settings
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
    RoverSource,
    TaskInputs,
)

#: Celery task name the API sends and the worker registers (the API never imports the task).
TASK_NAME = "marsprint.reconstruct"
CPU_QUEUE = "cpu"
GPU_QUEUE = "gpu"
#: URL path of a job; artifact and event links hang off it.
JOB_PATH = "/v1/jobs/{job_id}"

_FINAL = ",".join(s.value for s in JobStatus if s.final)

# KEYS[1] = job hash.  ARGV[1] = comma-separated statuses the job may be in, ARGV[2] = field to
# increment by one ('' for none), ARGV[3..] = field/value pairs to set.  Returns 1 when applied.
_TRANSITION = """
local status = redis.call('HGET', KEYS[1], 'status')
if not status then return 0 end
for allowed in string.gmatch(ARGV[1], '[^,]+') do
  if allowed == status then
    if ARGV[2] ~= '' then redis.call('HINCRBY', KEYS[1], ARGV[2], 1) end
    if #ARGV > 2 then redis.call('HSET', KEYS[1], unpack(ARGV, 3)) end
    return 1
  end
end
return 0
"""

# KEYS[1] = an owner's unfinished jobs (sorted set, score = admission time).  ARGV[1] = quota,
# ARGV[2] = job id, ARGV[3] = job-key prefix, ARGV[4] = now, ARGV[5] = seconds an admitted id may
# wait for its record, ARGV[6] = set lifetime.  Members whose record is final or gone are dropped,
# so the set heals itself.  Returns -1 when admitted, else the unfinished count.  (Job keys are
# built in the script: fine on one Redis, not on a cluster.)
_ADMIT = """
local entries = redis.call('ZRANGE', KEYS[1], 0, -1, 'WITHSCORES')
local now, live = tonumber(ARGV[4]), 0
for i = 1, #entries, 2 do
  local status = redis.call('HGET', ARGV[3] .. entries[i], 'status')
  if status == 'queued' or status == 'running'
      or (not status and now - tonumber(entries[i + 1]) < tonumber(ARGV[5])) then
    live = live + 1
  else
    redis.call('ZREM', KEYS[1], entries[i])
  end
end
if live >= tonumber(ARGV[1]) then return live end
redis.call('ZADD', KEYS[1], now, ARGV[2])
redis.call('EXPIRE', KEYS[1], ARGV[6])
return -1
"""
#: An admitted job id counts against its owner this long before its record must exist.
_ADMISSION_GRACE_S = 60


def _now() -> float:
    return time.time()


def _stamp(ts: float | None) -> datetime | None:
    return None if ts is None else datetime.fromtimestamp(ts, tz=UTC)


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
    options: JobOptions = Field(default_factory=JobOptions)
    inputs: TaskInputs | None = None
    source: RoverSource | None = None
    error_code: str | None = None
    error_detail: str | None = None
    artifacts: list[StoredArtifact] = Field(default_factory=list)
    owner: str | None = None
    worker: str | None = None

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
        self._transition = client.register_script(_TRANSITION)
        self._admit = client.register_script(_ADMIT)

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

    def _apply(self, job_id: str, allowed: str, fields: dict[str, Any], incr: str = "") -> bool:
        args: list[Any] = [allowed, incr]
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

    def progress(self, job_id: str, stage: str, percent: float) -> bool:
        """Record the current stage and percent of a running job."""
        return self._apply(job_id, "running", {"stage": stage, "percent": round(percent, 2)})

    def finish(
        self,
        job_id: str,
        status: JobStatus,
        *,
        error: ErrorResponse | None = None,
        artifacts: list[StoredArtifact] | None = None,
    ) -> bool:
        """Move a running job to a final state; False when it already was final."""
        if not status.final:
            raise ValueError(f"{status} is not a final status")
        fields: dict[str, Any] = {"status": status.value, "finished_at": _now()}
        if status is JobStatus.succeeded:
            fields["percent"] = 100.0
        if error is not None:
            fields |= {"error_code": error.code, "error_detail": error.detail}
        if artifacts is not None:
            fields["artifacts"] = [a.model_dump() for a in artifacts]
        return self._apply(job_id, "queued,running", fields)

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


def celery_config(settings: Settings) -> dict[str, Any]:
    """Celery settings for the worker and the API's producer (``config_from_object``).

    Late acks with ``reject_on_worker_lost`` give at-least-once delivery: a job whose worker
    dies is redelivered (after ``visibility_timeout`` on Redis) and re-run, never lost.
    """
    return {
        "broker_url": settings.redis_url,
        "broker_connection_retry_on_startup": True,
        "broker_transport_options": {"visibility_timeout": settings.visibility_timeout_s},
        # Job state lives in the job store; Celery results would be a second, unread copy.
        "result_backend": None,
        "task_ignore_result": True,
        "task_serializer": "json",
        "accept_content": ["json"],
        "task_acks_late": True,
        "task_reject_on_worker_lost": True,
        "task_soft_time_limit": settings.job_time_limit_s,
        "task_time_limit": settings.job_time_limit_s + settings.job_kill_grace_s,
        "task_default_queue": CPU_QUEUE,
        # Plain dicts (not kombu objects) so this module needs no Celery import.
        "task_queues": {q: {"exchange": q, "routing_key": q} for q in (CPU_QUEUE, GPU_QUEUE)},
        # One job at a time per process: a prefetched job would wait behind a long one.
        "worker_prefetch_multiplier": 1,
        "worker_concurrency": settings.worker_concurrency,
        "worker_max_tasks_per_child": settings.worker_max_tasks_per_child,
        "worker_hijack_root_logger": False,
        "enable_utc": True,
    }
