"""The shipped job knobs, as the environment of tests/e2e's ``Stack``, for the service benchmarks.

The e2e stack shortens the time limits and the heartbeat (``tests/e2e/conftest.py``); the
service benchmarks (``failover``, ``service_pairs``) measure what a deployment runs, so they
put the defaults of :class:`shared.config.Settings` back.
"""

from __future__ import annotations

from shared.config import Settings

__all__ = ["SHIPPED_ENV"]

#: The knobs the e2e stack shortens and the service benchmarks restore.
_KNOBS = ("job_time_limit_s", "job_kill_grace_s", "visibility_timeout_s", "worker_heartbeat_s", "job_lease_s")

#: ``MARSPRINT_<KNOB>`` → its Settings default as the environment writes it (``"1800"``, ``"5"``).
SHIPPED_ENV: dict[str, str] = {f"MARSPRINT_{k.upper()}": f"{Settings.model_fields[k].default:g}" for k in _KNOBS}
