"""The worker main process's lease upkeep: renew the leases of the jobs its pool runs, requeue lapsed ones.

Owns :class:`LeaseKeeper` (one :meth:`~LeaseKeeper.tick` per heartbeat, services/worker/celery_app.py)
and what it needs to re-send a job; the calls a task makes on its own lease (claim, check) live
in :mod:`services.worker.tasks`, which owns a job attempt's life cycle.

Each worker's main process runs one heartbeat thread (services/worker/celery_app.py).  At every
beat it renews the lease of each job its pool is running, then reaps: a running job whose lease
lapsed lost its worker (killed, its host gone, or cut off), so it goes back to ``queued`` with a
higher dispatch number and a new message is sent.  The per-job compare-and-set in the job store
lets every worker reap without a lock: of several reapers racing on one job exactly one wins.

The pipeline runs in the pool's child processes, never in the main process, so a native call
that holds the GIL for minutes (Open3D's pybind11 bindings do not release it) cannot stall the
beat: a live worker's lease is renewed however long its job runs.

A task claims its job when its message arrives and checks its ownership at every stage
boundary (:func:`services.worker.tasks.claim`, :func:`services.worker.tasks.check`); a
superseded attempt raises :class:`shared.jobs.AttemptSuperseded` and publishes nothing.
"""

from __future__ import annotations

import logging
import time
import uuid
from collections.abc import Callable, Iterable
from typing import Any

import redis

from shared.jobs import JobRecord, JobStore
from shared.pairs import PairState, PairStore, pair_store
from shared.schemas import TaskPayload

logger = logging.getLogger("marsprint.worker")

#: ``send(payload, queue, job_id, dispatch)`` hands one message to the broker.
SendFn = Callable[[dict[str, Any], str, str, int], None]


def active_job_ids() -> list[str]:
    """Ids of the jobs this worker's pool is running now (Celery task id = job id; main process only)."""
    from celery.worker import state

    for _ in range(3):
        try:
            return [request.id for request in list(state.active_requests)]
        except RuntimeError:  # the set changed while it was copied: try again
            continue
    return []


def payload_for(record: JobRecord) -> dict[str, Any]:
    """Rebuild, from its record, the task payload the API sent for this job."""
    payload = TaskPayload(
        job_id=uuid.UUID(record.id),
        kind=record.kind,
        options=record.options,
        inputs=record.inputs,
        source=record.source,
    )
    return payload.model_dump(mode="json")


class LeaseKeeper:
    """Renew this worker's leases and requeue lapsed ones; :meth:`tick` runs once per heartbeat.

    Parameters
    ----------
    jobs : JobStore
        The job store (leases live beside the records).
    holder : str
        This worker's lease identity (:data:`services.worker.tasks.INSTANCE`).
    lease_s : float
        Lease length, seconds (``Settings.job_lease_s``).
    period_s : float
        Heartbeat period, seconds; a requeued job whose message was not confirmed sent after
        two periods is sent again (its reaper died in between).
    send : SendFn
        Hands a message to the broker.
    active : callable
        Returns the ids of the jobs this worker runs now (default :func:`active_job_ids`); pair
        tasks of multi-pair jobs among them (ids ``<job>:pair:<n>``) renew their pair's lease.
    send_pair : callable, optional
        ``send_pair(state, queue)`` re-sends a requeued pair into its chord
        (``pair_tasks.resend_pair``); None leaves lapsed pairs alone (tests of jobs only).
    """

    def __init__(
        self,
        jobs: JobStore,
        holder: str,
        lease_s: float,
        period_s: float,
        send: SendFn,
        active: Callable[[], Iterable[str]] = active_job_ids,
        send_pair: Callable[[PairState, str], None] | None = None,
    ) -> None:
        self.jobs, self.holder, self.lease_s, self.period_s = jobs, holder, lease_s, period_s
        self.send, self.active = send, active
        self.pairs, self.send_pair = pair_store(jobs), send_pair
        # Reaping starts only after a full lease of reaching Redis: after an outage (Redis down,
        # this host cut off) every live worker gets one lease period to renew before anyone
        # takes a lapse for a death.
        self._reachable_since: float | None = None

    def tick(self) -> list[tuple[str, int]]:
        """Renew, then reap; return the ``(job id, dispatch)`` pairs this call requeued."""
        try:
            for task_id in self.active():
                if PairStore.parse_member(task_id) is not None:
                    self.pairs.renew(task_id, self.holder, self.lease_s)
                else:
                    self.jobs.renew(task_id, self.holder, self.lease_s)
            now = time.monotonic()
            if self._reachable_since is None:
                self._reachable_since = now
            if now - self._reachable_since < self.lease_s:
                return []
            requeued = self.jobs.reap()
            for job_id, dispatch in requeued:
                logger.warning("job %s: its worker's lease lapsed; requeued as dispatch %d", job_id, dispatch)
                record = self.jobs.get(job_id)
                if record is not None:
                    self._send(record, dispatch)
            for record, dispatch in self.jobs.undispatched(2 * self.period_s):
                logger.warning("job %s: requeued message not confirmed; sending dispatch %d again", record.id, dispatch)
                self._send(record, dispatch)
            if self.send_pair is not None:
                self._requeue_pairs()
            return requeued
        except redis.RedisError as exc:
            self._reachable_since = None
            logger.warning("lease upkeep failed: %s", exc)
            return []

    def _requeue_pairs(self) -> None:
        # A lapsed pair lost its worker: back to queued (dispatch + 1), re-sent into its chord.
        for state in self.pairs.reap():
            logger.warning(
                "job %s pair %d: its worker's lease lapsed; requeued as dispatch %d",
                state.payload.job_id,
                state.payload.index,
                state.dispatch,
            )
            self._send_pair(state)
        for state in self.pairs.undispatched(2 * self.period_s):
            self._send_pair(state)

    def _send_pair(self, state: PairState) -> None:
        job_id, index = str(state.payload.job_id), state.payload.index
        record = self.jobs.get(job_id)
        if self.send_pair is None or record is None:
            return
        try:
            self.send_pair(state, record.queue)
        except Exception as exc:  # noqa: BLE001 - the outbox retries at a later beat
            logger.warning("job %s pair %d: could not re-send: %s", job_id, index, exc)
            return
        self.pairs.dispatched(job_id, index)

    def _send(self, record: JobRecord, dispatch: int) -> None:
        try:
            self.send(payload_for(record), record.queue, record.id, dispatch)
        except Exception as exc:  # noqa: BLE001 - the outbox retries at a later beat
            logger.warning("job %s: could not send dispatch %d: %s", record.id, dispatch, exc)
            return
        self.jobs.dispatched(record.id)
