"""Fixtures of the shared-module tests."""

from tests.utils.job_store import jobs  # noqa: F401
from tests.utils.redis_server import redis_url  # noqa: F401
