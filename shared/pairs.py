"""The pairs of a multi-pair job in Redis: their plan, states, leases, and the job's progress over them.

A multi-pair job (several rover clocks, every pair at a position, or several uploads) runs as a
Celery chord: one ``marsprint.pair`` task per pair (fetch, rectify, match, points), then
``marsprint.fuse`` (fusion and print).  The job record (:mod:`shared.jobs`) stays the one the
client reads; each pair has its own small record beside it, ``<prefix>:pair:<job id>:<index>``,
with the same fields and life cycle as a job (``queued`` → ``running`` → final, ``attempts``,
``dispatch``, ``lease``), so the job store's Lua scripts (:mod:`shared.job_scripts`) change it
atomically and fence every attempt in the same way:

* a pair task claims its pair under a lease in ``<prefix>:pair-leases`` (member ``<job>:<index>``),
  renewed at every heartbeat of the worker running it;
* a pair whose lease lapsed lost its worker: any worker's reaper requeues it (dispatch + 1) and
  re-sends its message *into the same chord* (same task id, group and callback, kept on the pair
  record when it was claimed), so the chord still completes once per pair;
* a superseded attempt, a stale redelivery and a duplicate of a pair held by a live worker are
  dropped without counting in the chord (Celery's ``Ignore``), so the fusion never starts early
  nor twice.

Pure redis-py, like :mod:`shared.jobs` (the API reads pair states to show per-pair progress).
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from typing import Any

import redis

from shared import job_scripts
from shared.schemas import ErrorResponse, JobStatus, PairProgress, PairTaskPayload

#: Celery task names of a multi-pair job: one per pair, then the chord's callback.
PAIR_TASK_NAME = "marsprint.pair"
FUSE_TASK_NAME = "marsprint.fuse"
#: Job percent reached when every pair is done; the fusion and the print take the rest.
PAIRS_SHARE = 90.0

# Drop a job's lease without finishing it (the planner hands the job over to its pair tasks).
# KEYS[1] = job hash, KEYS[2] = leases.  ARGV[1] = holder, ARGV[2] = job id.  Returns 1 when released.
_RELEASE = """
if redis.call('HGET', KEYS[1], 'lease') ~= ARGV[1] then return 0 end
redis.call('HDEL', KEYS[1], 'lease')
redis.call('ZREM', KEYS[2], ARGV[2])
return 1
"""


@dataclass(frozen=True)
class PairState:
    """One pair's record: its public progress, its task message and the chord it belongs to."""

    progress: PairProgress
    payload: PairTaskPayload
    dispatch: int
    chord: dict[str, Any] | None

    @property
    def final(self) -> bool:
        """True once the pair succeeded, failed or was cancelled."""
        return self.progress.status.final


class PairStore:
    """Pair records, pair leases and the per-job plan flag, beside the job store's keys.

    Parameters
    ----------
    client : redis.Redis
        A client built with ``decode_responses=True`` (the job store's).
    retention_s : int
        Lifetime of the records (the job's retention).
    prefix : str
        The job store's key prefix.
    """

    def __init__(self, client: redis.Redis, *, retention_s: int, prefix: str = "marsprint") -> None:
        self.redis, self.retention_s, self.prefix = client, retention_s, prefix
        self._transition = client.register_script(job_scripts.TRANSITION)
        self._claim = client.register_script(job_scripts.CLAIM)
        self._renew = client.register_script(job_scripts.RENEW)
        self._reap = client.register_script(job_scripts.REAP)
        self._release = client.register_script(_RELEASE)

    # --- keys -------------------------------------------------------------------------------
    def _pair_key(self, job_id: str, index: int) -> str:
        return f"{self.prefix}:pair:{job_id}:{index}"

    def _plan_key(self, job_id: str) -> str:
        return f"{self.prefix}:pairs:{job_id}"

    def _lease_keys(self) -> tuple[str, str]:
        return f"{self.prefix}:pair-leases", f"{self.prefix}:pair-redispatch"

    @staticmethod
    def member(job_id: str, index: int) -> str:
        """Lease member (and Celery task id) of a pair: ``<job id>:pair:<index>``."""
        return f"{job_id}:pair:{index}"

    @staticmethod
    def parse_member(member: str) -> tuple[str, int] | None:
        """Inverse of :meth:`member`; None for anything else (a whole job's task id)."""
        job_id, sep, index = member.rpartition(":pair:")
        return (job_id, int(index)) if sep and index.isdigit() else None

    # --- plan -------------------------------------------------------------------------------
    def plan(self, job_id: str, payloads: list[PairTaskPayload]) -> bool:
        """Create the pair records of a job once; return False when it was already planned."""
        if not self.redis.hsetnx(self._plan_key(job_id), "count", str(len(payloads))):
            return False
        pipe = self.redis.pipeline(transaction=True)
        now = str(time.time())
        for payload in payloads:
            key = self._pair_key(job_id, payload.index)
            fields: dict[Any, Any] = {
                "status": JobStatus.queued.value,
                "percent": "0",
                "attempts": "0",
                "dispatch": "1",
                "label": payload.label,
                "payload": payload.model_dump_json(),
                "updated_at": now,
            }
            pipe.hset(key, mapping=fields)
            pipe.expire(key, self.retention_s)
        pipe.expire(self._plan_key(job_id), self.retention_s)
        pipe.execute()
        return True

    def mark_sent(self, job_id: str) -> None:
        """Record that the job's chord was handed to the broker."""
        self.redis.hset(self._plan_key(job_id), "sent", "1")

    def sent(self, job_id: str) -> bool:
        """Return True once the job's chord was handed to the broker."""
        return self.redis.hget(self._plan_key(job_id), "sent") == "1"

    def release_job(self, job_id: str, holder: str, job_key: str, job_leases: str) -> bool:
        """Drop ``holder``'s lease on the job record (its pairs carry their own leases from now on)."""
        return bool(self._release(keys=[job_key, job_leases], args=[holder, job_id]))

    # --- one pair ---------------------------------------------------------------------------
    def claim(
        self, job_id: str, index: int, *, worker: str, holder: str, dispatch: int, lease_s: float
    ) -> tuple[str, int]:
        """Claim a pair for a new attempt: ``(outcome, attempt)`` as :meth:`shared.jobs.JobStore.claim`."""
        leases, _ = self._lease_keys()
        outcome, n = self._claim(
            keys=[self._pair_key(job_id, index), leases],
            args=[dispatch, holder, worker, repr(time.time()), lease_s, self.member(job_id, index)],
        )
        names = {1: "claimed", 0: "unknown", -1: "final", -2: "stale", -3: "leased"}
        return names[int(outcome)], int(n) if int(outcome) == 1 else 0

    def remember_chord(self, job_id: str, index: int, chord: dict[str, Any]) -> None:
        """Keep what re-sends the pair into its chord (callback, group id, group index)."""
        self.redis.hset(self._pair_key(job_id, index), "chord", json.dumps(chord))

    def progress(self, job_id: str, index: int, stage: str, percent: float, *, attempt: int) -> bool:
        """Record a running pair's stage and percent (of ``attempt`` only)."""
        return self._set(job_id, index, "running", {"stage": stage, "percent": round(percent, 2)}, attempt)

    def finish(
        self, job_id: str, index: int, status: JobStatus, *, error: ErrorResponse | None = None, attempt: int | None
    ) -> bool:
        """Move a pair to a final state (fenced by ``attempt`` when given); False when it changed nothing."""
        fields: dict[str, Any] = {"status": status.value}
        if status is JobStatus.succeeded:
            fields["percent"] = 100.0
        if error is not None:
            fields |= {"error_code": error.code, "error_detail": error.detail}
        # An attempt finishes only while it runs the pair: once reaped (queued again, same attempt
        # number) it is superseded, whatever it computed.
        ok = self._set(job_id, index, "queued,running" if attempt is None else "running", fields, attempt)
        if ok:
            self.redis.zrem(self._lease_keys()[0], self.member(job_id, index))
        return ok

    def superseded(self, job_id: str, index: int, attempt: int) -> bool:
        """Return True when ``attempt`` no longer runs the pair (requeued, or a later attempt claimed it)."""
        status, attempts = self.redis.hmget(self._pair_key(job_id, index), ["status", "attempts"])
        return status != JobStatus.running.value or attempts != str(attempt)

    def _set(self, job_id: str, index: int, allowed: str, fields: dict[str, Any], attempt: int | None) -> bool:
        fence = ["", ""] if attempt is None else ["attempts", str(attempt)]
        args: list[Any] = [allowed, "", *fence]
        for key, value in {**fields, "updated_at": time.time()}.items():
            args += [key, str(value)]
        return bool(self._transition(keys=[self._pair_key(job_id, index)], args=args))

    # --- the job's pairs ----------------------------------------------------------------------
    def count(self, job_id: str) -> int:
        """Return the number of pairs planned for the job (0 before planning)."""
        return int(self.redis.hget(self._plan_key(job_id), "count") or 0)

    def states(self, job_id: str, count: int | None = None) -> list[PairState]:
        """Every pair's state, in order (pairs whose record expired are left out)."""
        n = self.count(job_id) if count is None else count
        pipe = self.redis.pipeline(transaction=False)
        for index in range(n):
            pipe.hgetall(self._pair_key(job_id, index))
        out = []
        for index, data in enumerate(pipe.execute()):
            if data:
                out.append(_state(index, data))
        return out

    def job_percent(self, job_id: str, count: int) -> float:
        """Return the job's percent while its pairs run: their mean progress, scaled to ``PAIRS_SHARE``."""
        pipe = self.redis.pipeline(transaction=False)
        for index in range(count):
            pipe.hmget(self._pair_key(job_id, index), ["status", "percent"])
        done = []
        for status, percent in pipe.execute():
            final = status is not None and JobStatus(status).final
            done.append(100.0 if final else float(percent or 0.0))
        return PAIRS_SHARE * sum(done) / (100.0 * max(1, count))

    # --- leases -------------------------------------------------------------------------------
    def renew(self, member: str, holder: str, lease_s: float) -> bool:
        """Extend ``holder``'s lease on a running pair (``member`` as :meth:`member`)."""
        parsed = self.parse_member(member)
        if parsed is None:
            return False
        leases, _ = self._lease_keys()
        return bool(self._renew(keys=[self._pair_key(*parsed), leases], args=[holder, lease_s, member]))

    def reap(self) -> list[PairState]:
        """Requeue every running pair whose lease lapsed; return their states (to be re-sent)."""
        leases, outbox = self._lease_keys()
        sec, usec = self.redis.time()
        due: list[str] = self.redis.zrangebyscore(leases, "-inf", float(sec) + float(usec) / 1e6)  # type: ignore[assignment]
        out = []
        for member in due:
            parsed = self.parse_member(member)
            if parsed is None:
                self.redis.zrem(leases, member)
                continue
            key = self._pair_key(*parsed)
            if int(self._reap(keys=[key, leases, outbox], args=[member, repr(time.time())])):
                data = self.redis.hgetall(key)
                if data:
                    out.append(_state(parsed[1], data))  # type: ignore[arg-type]
        return out

    def undispatched(self, older_than_s: float) -> list[PairState]:
        """Requeued pairs whose message was not confirmed sent ``older_than_s`` ago (their reaper died)."""
        _, outbox = self._lease_keys()
        sec, usec = self.redis.time()
        members: list[str] = self.redis.zrangebyscore(outbox, "-inf", float(sec) + usec / 1e6 - older_than_s)  # type: ignore[assignment]
        out = []
        for member in members:
            parsed = self.parse_member(member)
            data = self.redis.hgetall(self._pair_key(*parsed)) if parsed else None
            if not parsed or not data or data.get("status") != JobStatus.queued.value:
                self.redis.zrem(outbox, member)
            else:
                out.append(_state(parsed[1], data))  # type: ignore[arg-type]
        return out

    def dispatched(self, job_id: str, index: int) -> None:
        """Confirm a requeued pair's message was handed to the broker."""
        self.redis.zrem(self._lease_keys()[1], self.member(job_id, index))


def _state(index: int, data: dict[str, str]) -> PairState:
    error = None
    if data.get("error_code"):
        error = ErrorResponse(code=data["error_code"], detail=data.get("error_detail", ""))
    progress = PairProgress(
        index=index,
        label=data.get("label", f"pair {index}"),
        status=JobStatus(data.get("status", "queued")),
        stage=data.get("stage") or None,
        percent=round(min(100.0, max(0.0, float(data.get("percent") or 0.0))), 1),
        attempts=int(data.get("attempts") or 0),
        worker=data.get("worker") or None,
        error=error,
    )
    chord = json.loads(data["chord"]) if data.get("chord") else None
    return PairState(
        progress=progress,
        payload=PairTaskPayload.model_validate_json(data["payload"]),
        dispatch=int(data.get("dispatch") or 1),
        chord=chord,
    )


def pair_store(jobs: Any) -> PairStore:
    """Return the pair store beside a :class:`shared.jobs.JobStore` (same Redis, retention and prefix)."""
    return PairStore(jobs.redis, retention_s=jobs.retention_s, prefix=jobs.prefix)
