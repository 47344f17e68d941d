"""The one ``Settings`` object for the API, the worker and Celery (env vars ``MARSPRINT_*``).

Owns :class:`Settings`, the queue names and :func:`celery_config` (the Celery settings the
worker and the API's producer both derive from it).

Deployment limits and wiring live here only; what a user chooses per job is
``shared.schemas.JobOptions``.  The pipeline never reads this object: the worker layer
(``services/worker/prepare.py``) turns it into the pipeline's typed arguments.
"""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import Field, field_validator, model_validator
from pydantic_settings import BaseSettings, NoDecode, SettingsConfigDict

from shared.schemas.options import MAX_PAIRS_CEILING

#: Celery queues: ``cpu`` for classical stereo, ``gpu`` for learned matchers (see ``shared.jobs.queue_for``).
CPU_QUEUE = "cpu"
GPU_QUEUE = "gpu"


class Settings(BaseSettings):
    """Configuration read from the environment (prefix ``MARSPRINT_``) and an optional ``.env``."""

    # An empty variable means "not set": compose passes every knob through as ${VAR:-}, and
    # the default stated here is the only one.
    model_config = SettingsConfigDict(env_prefix="MARSPRINT_", env_file=".env", extra="ignore", env_ignore_empty=True)

    # --- inputs -------------------------------------------------------------------------
    max_image_pixels: int = Field(
        default=16_000_000,
        gt=0,
        description="Largest accepted image, pixels (each eye): beyond a 16 MP Navcam mosaic a job is not "
        "interactive.",
    )
    max_upload_bytes: int = Field(default=50 * 1024 * 1024, gt=0, description="Largest accepted upload, bytes.")
    max_request_bytes: int = Field(
        default=200 * 1024 * 1024,
        gt=0,
        description="Largest multipart request, bytes (every pair of a multi-pair upload together): a Navcam "
        "pair is ~3 MB of PNG, so a full 32-pair panorama fits with room to spare.",
    )
    max_work_pixels: int = Field(
        default=1_400_000,
        gt=0,
        description="Images above this pixel count are downscaled before matching: SGBM memory grows with "
        "W·H·ndisp (~1.3 MP fits 2 GB).",
    )

    # --- learned stereo -------------------------------------------------------------------
    device: str | None = Field(default=None, description="Torch device override (cpu, cuda, cuda:1).")
    raft_weights: str | None = Field(default=None, description="Path or URL of a RAFT-Stereo checkpoint.")
    raft_weights_sha256: str | None = Field(default=None, description="Expected SHA-256 of the checkpoint.")
    weights_dir: Path = Field(default=Path("weights"), description="Where bundled weights are extracted.")

    # --- rover image sources (NASA raw-image APIs) -------------------------------------------
    msl_api_base: str = Field(
        default="https://mars.nasa.gov/api/v1/raw_image_items/", description="Curiosity (MSL) raw-image API."
    )
    m2020_api_base: str = Field(default="https://mars.nasa.gov/rss/api/", description="Mars 2020 raw-image feed.")
    nasa_allowed_hosts: list[str] = Field(
        default_factory=lambda: ["mars.nasa.gov", "mars.jpl.nasa.gov"],
        description="Hosts the source clients may contact (API, images, redirects); JSON list in the environment.",
    )
    http_timeout_s: float = Field(default=20.0, gt=0, description="Connect/read timeout of one HTTP request.")
    http_retries: int = Field(default=3, ge=0, le=10, description="Retries after a timeout, refusal or HTTP 5xx/429.")
    http_backoff_s: float = Field(
        default=0.5, ge=0, description="First retry delay; doubles on every further retry (exponential backoff)."
    )
    source_cache_dir: Path = Field(
        default=Path("var/cache/nasa"), description="Downloaded images and records, keyed by image id."
    )
    source_page_size: int = Field(default=100, ge=1, le=1000, description="Records asked for per API page.")
    source_max_pages: int = Field(
        default=50, ge=1, description="Stop paging after this many pages (a sol rarely has 5 000 frames per camera)."
    )
    sclk_tolerance_s: float = Field(
        default=2.0,
        ge=0,
        description="A record matches the requested spacecraft clock within this many seconds (Mars 2020 ids "
        "carry the integer command sclk, records the exposure sclk ~1 s later).",
    )

    # --- service --------------------------------------------------------------------------
    redis_url: str = Field(
        default="redis://127.0.0.1:6379/0",
        description="Celery broker and job store (Celery keeps results only of multi-pair jobs' pair tasks).",
    )
    artifact_dir: Path = Field(default=Path("var/artifacts"), description="Local artifact store root.")
    api_host: str = Field(default="127.0.0.1")
    api_port: int = Field(default=8000, gt=0, lt=65536)

    # --- job service (API, worker, Celery) -----------------------------------------------------
    redis_prefix: str = Field(
        default="marsprint", pattern=r"^[A-Za-z0-9_.-]+$", description="Prefix of every job-store key in Redis."
    )
    job_retention_s: int = Field(
        default=7 * 24 * 3600, gt=0, description="Job records (and their artifacts) are kept this long after creation."
    )
    job_time_limit_s: int = Field(
        default=1800,
        gt=0,
        description="Soft time limit of one job: it then ends failed with code `job_timeout`; the hard kill "
        "follows `job_kill_grace_s` later.",
    )
    job_kill_grace_s: int = Field(default=30, ge=1, description="Seconds between the soft limit and the hard kill.")
    visibility_timeout_s: int = Field(
        default=3600,
        gt=0,
        description="Redis redelivers an unacknowledged message after this long.  Only a fallback now: a lost "
        "worker's job is requeued when its lease lapses, and a redelivery of a job a live worker holds is "
        "dropped, so a job longer than this still runs once; an hour keeps such duplicate deliveries rare.",
    )
    job_lease_s: float = Field(
        default=15.0,
        gt=0,
        description="A running job's lease, renewed at every worker heartbeat: a worker silent this long is "
        "taken for lost and its job requeued (the detection window).  Three heartbeat periods: one missed or "
        "late beat (a busy host, a Redis failover) does not requeue a live worker's job.",
    )
    worker_concurrency: int = Field(default=1, ge=1, le=64, description="Jobs one worker runs at once.")
    worker_max_tasks_per_child: int = Field(
        default=50, ge=1, description="Recycle a worker child after this many jobs (bounds leaked native memory)."
    )
    worker_heartbeat_s: float = Field(
        default=5.0,
        gt=0,
        description="Heartbeat period of a worker; /readyz counts workers seen within 3 periods.  Each beat also "
        "renews the worker's job leases and reaps lapsed ones, so a lost worker's job resumes within "
        "`job_lease_s` + one period (20 s by default).",
    )
    gpu_fallback_to_cpu: bool = Field(
        default=True,
        description="Send GPU-method jobs to the cpu queue when no live worker consumes the gpu queue.",
    )
    artifact_backend: Literal["local", "s3"] = Field(
        default="local", description="`local`: a directory (shared volume); `s3`: an S3-compatible bucket."
    )
    s3_endpoint: str | None = Field(default=None, description="S3 endpoint URL (MinIO, Ceph…); None = AWS.")
    s3_bucket: str | None = Field(default=None, description="Bucket of the s3 artifact backend.")
    s3_prefix: str = Field(default="marsprint", description="Key prefix inside the bucket.")
    s3_region: str | None = Field(default=None, description="Region of the bucket.")
    work_dir: Path | None = Field(default=None, description="Worker scratch directory; None = the system temp dir.")
    max_calibration_bytes: int = Field(default=64 * 1024, gt=0, description="Largest calibration JSON, bytes.")
    max_camera_model_bytes: int = Field(
        default=256 * 1024,
        gt=0,
        description="Largest uploaded camera model (model JSON, raw-image record or PDS3 label), bytes: a full "
        "PDS3 label is ~60 KB.",
    )
    max_pairs_per_job: int = Field(
        default=32,
        ge=1,
        le=MAX_PAIRS_CEILING,
        description="Most stereo pairs one job may fuse (named clocks, every pair at a position, or uploads); more "
        "are refused with `too_many_pairs`.  32 covers a full Navcam 360° panorama twice over while one job's "
        "points (~1 M per pair after decimation) stay within a worker's memory.",
    )
    result_backend_url: str | None = Field(
        default=None,
        description="Celery result backend of multi-pair jobs (the chord that fuses the pairs counts their "
        "results there); None = `redis_url`.",
    )
    result_expires_s: int = Field(
        default=24 * 3600,
        gt=0,
        description="How long Celery keeps a pair task's (tiny) result: longer than any job's pairs take.",
    )
    max_json_body_bytes: int = Field(default=64 * 1024, gt=0, description="Largest JSON request body, bytes.")
    sse_poll_s: float = Field(default=0.5, gt=0, description="How often the event stream re-reads a job.")
    api_keys: Annotated[list[str], NoDecode] = Field(
        default_factory=list,
        description="Accepted API keys (comma-separated in the environment); empty = no key needed.",
    )
    max_active_jobs_per_key: int = Field(
        default=10,
        ge=0,
        description="Unfinished (queued or running) jobs one API key may have at once; more are refused with "
        "429 `quota_exceeded` (0 = no quota; applies only when API keys are configured). Ten keeps one key "
        "from filling the queue ahead of everyone else while allowing a class to submit a batch.",
    )
    cors_origins: Annotated[list[str], NoDecode] = Field(
        default_factory=list, description="Origins allowed by CORS (comma-separated); empty = CORS closed."
    )

    @field_validator("api_keys", "cors_origins", mode="before")
    @classmethod
    def _comma_list(cls, value: object) -> object:
        if isinstance(value, str):
            return [item.strip() for item in value.split(",") if item.strip()]
        return value

    @model_validator(mode="after")
    def _consistent(self) -> Settings:
        if self.job_lease_s < 2 * self.worker_heartbeat_s:
            raise ValueError(
                f"job_lease_s ({self.job_lease_s}) must be at least two heartbeat periods "
                f"(2 x worker_heartbeat_s = {2 * self.worker_heartbeat_s}), or one late beat requeues a live job"
            )
        if self.visibility_timeout_s <= self.job_lease_s:
            raise ValueError(
                f"visibility_timeout_s ({self.visibility_timeout_s}) must exceed job_lease_s ({self.job_lease_s}): "
                "the broker's redelivery is the fallback, the lease the first response"
            )
        if self.artifact_backend == "s3" and not self.s3_bucket:
            raise ValueError("artifact_backend 's3' needs s3_bucket")
        return self


@lru_cache(maxsize=1)
def get_settings() -> Settings:
    """Return the process-wide settings (built once)."""
    return Settings()


def celery_config(settings: Settings) -> dict[str, Any]:
    """Celery settings for the worker and the API's producer (``config_from_object``).

    Late acks with ``reject_on_worker_lost`` give at-least-once delivery: a job whose worker
    dies is redelivered (after ``visibility_timeout`` on Redis) and re-run, never lost.
    """
    return {
        "broker_url": settings.redis_url,
        "broker_connection_retry_on_startup": True,
        "broker_transport_options": {"visibility_timeout": settings.visibility_timeout_s},
        # Job state lives in the job store.  Results are kept only by the tasks that opt in (the
        # pair tasks of a multi-pair job): a chord's callback fires when its header's results are in.
        "result_backend": settings.result_backend_url or settings.redis_url,
        "result_expires": settings.result_expires_s,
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
