"""A job store on the private Redis of :mod:`tests.utils.redis_server`, one key prefix per test."""

from __future__ import annotations

import uuid
from collections.abc import Iterator

import pytest
import redis

from shared.jobs import JobStore


@pytest.fixture
def jobs(redis_url: str) -> Iterator[JobStore]:
    """A :class:`JobStore` under a fresh prefix (600 s retention); its keys are deleted afterwards."""
    client = redis.Redis.from_url(redis_url, decode_responses=True)
    store = JobStore(client, retention_s=600, prefix=f"t{uuid.uuid4().hex[:8]}")
    yield store
    for key in client.scan_iter(match=f"{store.prefix}:*"):
        client.delete(key)
