"""The Celery app of the worker, configured from :class:`shared.config.Settings`.

``python -m celery -A services.worker.celery_app worker --queues cpu`` starts a worker (the
compose file's command).  Besides running tasks, each worker process keeps a heartbeat key in
Redis (``/readyz`` counts them and the API routes GPU jobs by the queues they announce), renews
the leases of the jobs it runs and requeues those of lost workers (services/worker/reaper.py),
and each pool child imports the pipeline once at start, not on its first job.
"""

from __future__ import annotations

import logging
import os
import socket
import threading
import time
from collections.abc import Callable
from typing import Any

from celery import Celery, signals

from services.worker.reaper import LeaseKeeper
from shared.config import CPU_QUEUE, celery_config, get_settings
from shared.jobs import TASK_NAME, JobStore
from shared.storage import LocalArtifactStore, store_from_settings

logger = logging.getLogger("marsprint.worker")

settings = get_settings()
app = Celery("marsprint", include=["services.worker.tasks", "services.worker.pair_tasks"])
app.config_from_object(celery_config(settings))


class Heartbeat:
    """A daemon thread refreshing this worker's entry in ``<prefix>:workers`` until stopped.

    Parameters
    ----------
    jobs : JobStore
        Where the heartbeat is written.
    name : str
        Worker node name (unique per worker).
    info : dict
        Published payload (queues, pid, concurrency).
    period_s : float
        Refresh period; the key lives three periods, so one missed beat is tolerated.
    """

    def __init__(
        self,
        jobs: JobStore,
        name: str,
        info: dict[str, Any],
        period_s: float,
        *,
        housekeeping: Callable[[], None] | None = None,
        housekeeping_every_s: float = 3600.0,
        on_beat: Callable[[], object] | None = None,
    ) -> None:
        self.jobs, self.name, self.info, self.period_s = jobs, name, info, period_s
        self.on_beat = on_beat
        self.housekeeping, self.housekeeping_every_s = housekeeping, housekeeping_every_s
        self._last_housekeeping = float("-inf")
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="marsprint-heartbeat", daemon=True)

    def start(self) -> None:
        """Beat once now, then every period."""
        self.beat()
        self._thread.start()

    def beat(self) -> None:
        """Write the key once, then run ``on_beat`` (errors are logged; the next beat retries)."""
        try:
            self.jobs.heartbeat(self.name, self.info, ttl_s=3 * self.period_s)
        except Exception as exc:  # noqa: BLE001 - a beat must never kill the worker
            logger.warning("heartbeat failed: %s", exc)
        if self.on_beat is not None:
            try:
                self.on_beat()
            except Exception as exc:  # noqa: BLE001 - nor may the lease upkeep
                logger.warning("lease upkeep failed: %s", exc)

    def _run(self) -> None:
        self.tidy()
        while not self._stop.wait(self.period_s):
            self.beat()
            self.tidy()

    def tidy(self) -> None:
        """Run the housekeeping hook when it is due (errors are logged, never raised)."""
        now = time.monotonic()
        if self.housekeeping is None or now - self._last_housekeeping < self.housekeeping_every_s:
            return
        self._last_housekeeping = now
        try:
            self.housekeeping()
        except Exception as exc:  # noqa: BLE001 - housekeeping must never kill the worker
            logger.warning("housekeeping failed: %s", exc)

    def stop(self) -> None:
        """Stop beating and remove the key."""
        self._stop.set()
        try:
            self.jobs.forget_worker(self.name)
        except Exception as exc:  # noqa: BLE001 - shutting down anyway
            logger.warning("could not remove heartbeat: %s", exc)


_heartbeat: Heartbeat | None = None


def prune_artifacts() -> None:
    """Delete local job directories older than the job retention (their records expired too).

    S3 buckets expire objects with a lifecycle rule instead (docs/SCALING.md).
    """
    store = store_from_settings(settings)
    if isinstance(store, LocalArtifactStore):
        removed = store.prune(settings.job_retention_s)
        if removed:
            logger.info("pruned %d expired job directories", len(removed))


def _send_dispatch(payload: dict[str, Any], queue: str, job_id: str, dispatch: int) -> None:
    # The task id stays the job id (the failure handler and `celery inspect` rely on it).
    app.send_task(
        TASK_NAME, args=[payload], kwargs={"dispatch": dispatch}, queue=queue, task_id=job_id, ignore_result=True
    )


def _resend_pair(state: Any, queue: str) -> None:
    from services.worker.pair_tasks import resend_pair

    resend_pair(app, state, queue)


@signals.worker_ready.connect  # type: ignore[untyped-decorator]
def _start_heartbeat(sender: Any = None, **_: Any) -> None:
    global _heartbeat
    # The lease identity is the task module's (it claims under it); imported here, as the task
    # module imports this one for ``app``.
    from services.worker.tasks import INSTANCE

    queues = sorted(sender.app.amqp.queues.consume_from) if sender is not None else [CPU_QUEUE]
    name = getattr(sender, "hostname", None) or f"celery@{socket.gethostname()}"
    info = {
        "name": name,
        "queues": queues,
        "pid": os.getpid(),
        "concurrency": settings.worker_concurrency,
        "instance": INSTANCE,
    }
    jobs = JobStore.from_settings(settings)
    leases = LeaseKeeper(
        jobs, INSTANCE, settings.job_lease_s, settings.worker_heartbeat_s, send=_send_dispatch, send_pair=_resend_pair
    )
    _heartbeat = Heartbeat(
        jobs, name, info, settings.worker_heartbeat_s, housekeeping=prune_artifacts, on_beat=leases.tick
    )
    _heartbeat.start()
    logger.info("worker %s ready on queues %s", name, ",".join(queues))


@signals.worker_shutdown.connect  # type: ignore[untyped-decorator]
def _stop_heartbeat(**_: Any) -> None:
    if _heartbeat is not None:
        _heartbeat.stop()


@signals.worker_process_init.connect  # type: ignore[untyped-decorator]
def _preload_pipeline(**_: Any) -> None:
    # Import after the fork, in each child: importing the numerical stack in the parent would
    # start thread pools that do not survive fork().
    from services.worker.pipeline import run  # noqa: F401
