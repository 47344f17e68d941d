"""Artifact store: a local directory (a shared volume) or an S3-compatible bucket.

Both backends address objects by ``(job_id, name)`` only.  ``job_id`` must be a canonical UUID and
``name`` a member of the fixed artifact or input lists, so nothing a client sends can build a path
or key outside the job's own directory.  Layout (local root or bucket prefix)::

    <job_id>/<artifact name>          published artifacts (printable.stl, metrics.json, ...)
    <job_id>/inputs/<input name>      uploaded inputs (left.png, right.png, calibration.json, pair01_left.png…)
    <job_id>/scratch/pair-NN.npz      a multi-pair job's per-pair points, kept between the pair tasks and
                                      the fusion (removed when the job finishes)
"""

from __future__ import annotations

import os
import re
import shutil
import tempfile
import time
import uuid
from pathlib import Path
from typing import IO, Any, Protocol

from shared.config import Settings
from shared.errors import ArtifactMissingError, StorageError
from shared.schemas import ARTIFACT_MEDIA_TYPES, MAX_PAIRS_CEILING, is_input_name

_SCRATCH_DIR = "scratch"


def scratch_name(index: int) -> str:
    """Return the name of pair ``index``'s points (``FramePoints`` npz) in its job's scratch area."""
    if not 0 <= index < MAX_PAIRS_CEILING:
        raise ValueError(f"pair index {index} outside 0..{MAX_PAIRS_CEILING - 1}")
    return f"{_SCRATCH_DIR}/pair-{index:02d}.npz"


_SCRATCH_NAME = re.compile(rf"^{_SCRATCH_DIR}/pair-(\d{{2}})\.npz$")


def _is_scratch_name(name: str) -> bool:
    match = _SCRATCH_NAME.match(name)
    return match is not None and int(match.group(1)) < MAX_PAIRS_CEILING


def canonical_job_id(job_id: str) -> str:
    """Return ``job_id`` if it is a canonical lower-case UUID, else raise ``ValueError``.

    Parameters
    ----------
    job_id : str
        Candidate id from a client or a payload.
    """
    parsed = uuid.UUID(job_id)
    if str(parsed) != job_id:
        raise ValueError(f"job id {job_id!r} is not in canonical UUID form")
    return job_id


def relative_key(job_id: str, name: str) -> str:
    """Return ``"<job_id>/<name>"``, ``"<job_id>/inputs/<name>"`` (inputs) for a fixed name.

    Raises
    ------
    ValueError
        For a non-canonical job id or a name outside the artifact and input lists.
    """
    canonical_job_id(job_id)
    if name in ARTIFACT_MEDIA_TYPES:
        return f"{job_id}/{name}"
    if is_input_name(name):
        return f"{job_id}/inputs/{name}"
    if _is_scratch_name(name):
        return f"{job_id}/{name}"
    raise ValueError(f"{name!r} is not an artifact, input or scratch name")


def media_type(name: str) -> str:
    """Media type an object of this name is stored and served with."""
    if name in ARTIFACT_MEDIA_TYPES:
        return ARTIFACT_MEDIA_TYPES[name]
    if name.endswith(".json"):
        return "application/json"
    ext = name.rsplit(".", 1)[-1]
    return {"png": "image/png", "jpg": "image/jpeg", "tif": "image/tiff"}.get(ext, "application/octet-stream")


class ArtifactStore(Protocol):
    """What the API and the worker need from a store."""

    def put_file(self, job_id: str, name: str, src: Path) -> int:
        """Store the file at ``src`` under ``name``; return its size in bytes."""
        ...

    def put_bytes(self, job_id: str, name: str, data: bytes) -> int:
        """Store ``data`` under ``name``; return its size in bytes."""
        ...

    def fetch(self, job_id: str, name: str, dest: Path) -> Path:
        """Copy the object to the local file ``dest`` and return ``dest``."""
        ...

    def open(self, job_id: str, name: str) -> IO[bytes]:
        """Open the object for binary reading (caller closes)."""
        ...

    def read_bytes(self, job_id: str, name: str) -> bytes:
        """Return the whole object."""
        ...

    def size(self, job_id: str, name: str) -> int | None:
        """Size in bytes, or None when absent."""
        ...

    def local_path(self, job_id: str, name: str) -> Path | None:
        """Return a local file holding the object when the backend has one (lets the API use sendfile)."""
        ...

    def delete_job(self, job_id: str) -> None:
        """Remove every object of the job."""
        ...

    def delete_scratch(self, job_id: str) -> None:
        """Remove the job's scratch area (a multi-pair job's per-pair points)."""
        ...


class LocalArtifactStore:
    """Artifacts in a directory tree, written atomically (temp file + rename).

    Parameters
    ----------
    root : Path
        Store root; created when missing.  API and workers share it (a volume).
    """

    def __init__(self, root: Path) -> None:
        self.root = Path(root).resolve()

    def path(self, job_id: str, name: str) -> Path:
        """Absolute path of ``(job_id, name)``, checked to lie inside the job's directory."""
        path = (self.root / relative_key(job_id, name)).resolve()
        if not path.is_relative_to(self.root / job_id):
            raise ValueError(f"{name!r} resolves outside the job directory")
        return path

    def _write(self, job_id: str, name: str, writer: Any) -> int:
        dest = self.path(job_id, name)
        try:
            dest.parent.mkdir(parents=True, exist_ok=True)
            # Same-directory temp file: the rename is atomic, readers never see half a file.
            fd, tmp = tempfile.mkstemp(dir=dest.parent, prefix=f".{Path(name).name}.", suffix=".part")
            try:
                with os.fdopen(fd, "wb") as fh:
                    writer(fh)
                os.replace(tmp, dest)
            except BaseException:
                Path(tmp).unlink(missing_ok=True)
                raise
            return dest.stat().st_size
        except OSError as exc:
            raise StorageError(f"cannot write {name} for job {job_id}: {exc.strerror or exc}", name=name) from exc

    def put_file(self, job_id: str, name: str, src: Path) -> int:
        """Copy ``src`` into the store; return the stored size in bytes."""

        def copy(fh: IO[bytes]) -> None:
            with open(src, "rb") as source:
                shutil.copyfileobj(source, fh, length=1 << 20)

        return self._write(job_id, name, copy)

    def put_bytes(self, job_id: str, name: str, data: bytes) -> int:
        """Store ``data``; return its size in bytes."""
        return self._write(job_id, name, lambda fh: fh.write(data))

    def fetch(self, job_id: str, name: str, dest: Path) -> Path:
        """Copy the object to ``dest``."""
        try:
            shutil.copyfile(self._existing(job_id, name), dest)
        except OSError as exc:
            raise StorageError(f"cannot read {name} of job {job_id}: {exc.strerror or exc}", name=name) from exc
        return dest

    def open(self, job_id: str, name: str) -> IO[bytes]:
        """Open the object for binary reading."""
        return open(self._existing(job_id, name), "rb")

    def read_bytes(self, job_id: str, name: str) -> bytes:
        """Return the whole object."""
        return self._existing(job_id, name).read_bytes()

    def size(self, job_id: str, name: str) -> int | None:
        """Size in bytes, or None when absent."""
        path = self.path(job_id, name)
        return path.stat().st_size if path.is_file() else None

    def local_path(self, job_id: str, name: str) -> Path | None:
        """Return the file holding the object, or None when absent."""
        path = self.path(job_id, name)
        return path if path.is_file() else None

    def delete_job(self, job_id: str) -> None:
        """Remove the job's directory."""
        shutil.rmtree(self.root / canonical_job_id(job_id), ignore_errors=True)

    def delete_scratch(self, job_id: str) -> None:
        """Remove the job's scratch directory."""
        shutil.rmtree(self.root / canonical_job_id(job_id) / _SCRATCH_DIR, ignore_errors=True)

    def prune(self, older_than_s: float, *, now: float | None = None) -> list[str]:
        """Delete job directories not modified for ``older_than_s`` seconds; return their ids.

        Only directories named by a canonical UUID are touched, so a mis-set root never loses
        unrelated files.
        """
        cutoff = (time.time() if now is None else now) - older_than_s
        removed: list[str] = []
        if not self.root.is_dir():
            return removed
        for entry in self.root.iterdir():
            try:
                canonical_job_id(entry.name)
            except ValueError:
                continue
            if entry.is_dir() and entry.stat().st_mtime < cutoff:
                shutil.rmtree(entry, ignore_errors=True)
                removed.append(entry.name)
        return removed

    def _existing(self, job_id: str, name: str) -> Path:
        path = self.path(job_id, name)
        if not path.is_file():
            raise ArtifactMissingError(f"job {job_id} has no {name}", name=name)
        return path


class S3ArtifactStore:
    """Artifacts in an S3-compatible bucket (AWS, MinIO, Ceph) for workers on many hosts.

    Parameters
    ----------
    bucket : str
        Bucket name.
    prefix : str
        Key prefix; keys are ``<prefix>/<job_id>/<name>``.
    client : botocore S3 client, optional
        Injected in tests; built from ``endpoint_url``/``region`` otherwise.
    """

    def __init__(
        self,
        bucket: str,
        prefix: str = "",
        *,
        endpoint_url: str | None = None,
        region: str | None = None,
        client: Any = None,
    ) -> None:
        self.bucket = bucket
        self.prefix = prefix.strip("/")
        if client is None:
            import boto3

            client = boto3.client("s3", endpoint_url=endpoint_url, region_name=region)
        self.client = client

    def key(self, job_id: str, name: str) -> str:
        """Object key of ``(job_id, name)``."""
        rel = relative_key(job_id, name)
        return f"{self.prefix}/{rel}" if self.prefix else rel

    def _call(self, what: str, name: str, fn: Any, *args: Any, **kwargs: Any) -> Any:
        from botocore.exceptions import BotoCoreError, ClientError

        try:
            return fn(*args, **kwargs)
        except ClientError as exc:
            status = exc.response.get("ResponseMetadata", {}).get("HTTPStatusCode")
            if exc.response.get("Error", {}).get("Code") in ("404", "NoSuchKey", "NotFound") or status == 404:
                raise ArtifactMissingError(f"no {name} in the store", name=name) from exc
            raise StorageError(f"cannot {what} {name}: {exc}", name=name) from exc
        except (BotoCoreError, OSError) as exc:
            raise StorageError(f"cannot {what} {name}: {exc}", name=name) from exc

    def put_file(self, job_id: str, name: str, src: Path) -> int:
        """Upload ``src``; return its size in bytes."""
        self._call(
            "upload",
            name,
            self.client.upload_file,
            str(src),
            self.bucket,
            self.key(job_id, name),
            ExtraArgs={"ContentType": media_type(name)},
        )
        return Path(src).stat().st_size

    def put_bytes(self, job_id: str, name: str, data: bytes) -> int:
        """Upload ``data``; return its size in bytes."""
        self._call(
            "upload",
            name,
            self.client.put_object,
            Bucket=self.bucket,
            Key=self.key(job_id, name),
            Body=data,
            ContentType=media_type(name),
        )
        return len(data)

    def fetch(self, job_id: str, name: str, dest: Path) -> Path:
        """Download to ``dest``."""
        self._call("download", name, self.client.download_file, self.bucket, self.key(job_id, name), str(dest))
        return dest

    def open(self, job_id: str, name: str) -> IO[bytes]:
        """Stream the object (a botocore StreamingBody)."""
        reply = self._call("read", name, self.client.get_object, Bucket=self.bucket, Key=self.key(job_id, name))
        body: IO[bytes] = reply["Body"]
        return body

    def read_bytes(self, job_id: str, name: str) -> bytes:
        """Return the whole object."""
        with self.open(job_id, name) as body:
            data: bytes = body.read()
        return data

    def size(self, job_id: str, name: str) -> int | None:
        """Size in bytes, or None when absent."""
        try:
            reply = self._call("inspect", name, self.client.head_object, Bucket=self.bucket, Key=self.key(job_id, name))
        except ArtifactMissingError:
            return None
        return int(reply["ContentLength"])

    def local_path(self, job_id: str, name: str) -> Path | None:
        """S3 objects have no local file."""
        return None

    def delete_job(self, job_id: str) -> None:
        """Delete every key under the job's prefix."""
        self._delete_prefix(self.key(job_id, "metrics.json").rsplit("/", 1)[0] + "/")

    def delete_scratch(self, job_id: str) -> None:
        """Delete the keys of the job's scratch area."""
        self._delete_prefix(self.key(job_id, scratch_name(0)).rsplit("/", 1)[0] + "/")

    def _delete_prefix(self, prefix: str) -> None:
        paginator = self.client.get_paginator("list_objects_v2")
        pages = self._call("list", prefix, lambda: list(paginator.paginate(Bucket=self.bucket, Prefix=prefix)))
        for page in pages:
            keys = [{"Key": obj["Key"]} for obj in page.get("Contents", [])]
            if keys:
                self._call("delete", prefix, self.client.delete_objects, Bucket=self.bucket, Delete={"Objects": keys})


def store_from_settings(settings: Settings) -> LocalArtifactStore | S3ArtifactStore:
    """Build the backend ``settings.artifact_backend`` names."""
    if settings.artifact_backend == "s3":
        if not settings.s3_bucket:
            raise StorageError("artifact_backend 's3' needs MARSPRINT_S3_BUCKET")
        return S3ArtifactStore(
            settings.s3_bucket,
            settings.s3_prefix,
            endpoint_url=settings.s3_endpoint or None,
            region=settings.s3_region or None,
        )
    return LocalArtifactStore(settings.artifact_dir)
