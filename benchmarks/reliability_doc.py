"""docs/RELIABILITY.md from the reliability figures: the summary table, the lost-worker section, the promises.

Owns the document's template and its tables (:func:`write_doc`, :data:`COLUMNS`,
:func:`resume_figures`);
:mod:`benchmarks.reliability` measures and calls it.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

from benchmarks import common


def resume_figures(summary: dict[str, Any]) -> str | None:
    """``"median / worst"`` seconds to resume, or ``None`` when nothing was measured."""
    if not summary.get("n"):
        return None
    return f"{summary['median_s']:.3g} / {summary['worst_s']:.3g}"


COLUMNS = [
    ("part", "part", ""),
    ("cases", "cases", "d"),
    ("4xx", "4xx", "d"),
    ("failed_cleanly", "failed cleanly", "d"),
    ("5xx", "5xx", "d"),
    ("jobs", "jobs", "d"),
    ("succeeded", "succeeded", "d"),
    ("lost", "lost/dup", "d"),
    ("p50_ms", "p50 ms", ".1f"),
    ("p99_ms", "p99 ms", ".1f"),
    ("resume", "resume s median / worst", ""),
    ("rss", "worker RSS MiB warm→end", ""),
    ("ok", "ok", ""),
]


def markdown_table(table: list[dict[str, Any]]) -> str:
    """The table as GitHub Markdown."""
    head = "| " + " | ".join(label for _, label, _ in COLUMNS) + " |"
    rule = "|" + "|".join("---" if k == "part" else "---:" for k, _, _ in COLUMNS) + "|"
    body = ["| " + " | ".join(common.format_cell(r.get(k), f) for k, _, f in COLUMNS) + " |" for r in table]
    return "\n".join([head, rule, *body])


def corpus_table(cases: list[dict[str, Any]]) -> str:
    """Every corpus case and what it got."""
    lines = ["| case | HTTP | job | code | s |", "|---|---:|---|---|---:|"]
    for c in cases:
        lines.append(
            f"| {c['name']} | {c['status']} | {c.get('final') or '–'} | {c.get('code') or '–'} | "
            f"{c.get('seconds', 0):.2f} |"
        )
    return "\n".join(lines)


def failover_table(failover: dict[str, Any]) -> str:
    """Leases next to RabbitMQ's redelivery, as Markdown."""
    leases, amqp = failover["leases"], failover["rabbitmq"]
    kills, pauses = leases["kills"], leases["pauses"]
    stopped = sum(t["fault"] == "pause" and t["stopped_superseded"] for t in leases["trials"])
    lease_row = (
        f"| leases + reaper, Redis broker (shipped: heartbeat {leases['heartbeat_s']:.0f} s, lease "
        f"{leases['lease_s']:.0f} s) | {resume_figures(kills) or '–'} s ({kills['n']} kills; jobs run or published "
        f"twice over these and the pauses: {leases['duplicates']}) | "
        f"{resume_figures(pauses) or '–'} s ({pauses['n']} pauses) | found its attempt superseded and stopped, "
        f"nothing published ({stopped} of {pauses['n']}) | runs once: a redelivery while the lease lives "
        "is dropped (fault test) | nothing: every worker's heartbeat thread |"
    )
    if "skipped" in amqp:
        amqp_row = f"| RabbitMQ broker, late ack, no fence | not measured: {amqp['skipped']} | – | – | – | – |"
    else:
        pause = amqp["pause"]
        handed = pause["redelivered_after_s"]
        amqp_row = (
            f"| RabbitMQ {amqp['server']} broker, late ack, no fence | {resume_figures(amqp['kills']) or '–'} s "
            f"({amqp['kills']['n']} kills) | {'–' if handed is None else f'{handed:.1f}'} s (1 pause, AMQP "
            f"heartbeat {pause['heartbeat_s']} s; Celery's default is 120 s) | "
            + (
                "the message went to a second consumer while the paused one still held it; nothing fences the first"
                if pause["second_holder_while_first_alive"]
                else "the message was not handed on"
            )
            + " | "
            "redelivered at `consumer_timeout` (30 min by default): a job past it runs twice | "
            "a broker service with a durable volume |"
        )
    head = (
        "| mechanism | worker killed: resume s, median / worst | worker paused: job handed on after, "
        "median / worst | the paused worker, back | job longer than every timeout | needs |"
    )
    return "\n".join([head, "|---|---:|---:|---|---|---|", lease_row, amqp_row])


def gil_table(probe: list[dict[str, Any]]) -> str:
    """The GIL probe, as Markdown."""
    lines = ["| native call | s | longest stall of a sleeping thread, s |", "|---|---:|---:|"]
    lines += [f"| {p['call']} | {p['seconds']:.2f} | {p['thread_stall_s']:.3f} |" for p in probe]
    return "\n".join(lines)


def write_doc(
    path: Path,
    table: list[dict[str, Any]],
    figures: dict[str, Any],
    load: dict[str, Any],
    failover: dict[str, Any],
    reused: str | None = None,
) -> None:
    """Write docs/RELIABILITY.md from the measured figures (``reused``: where the older ones came from)."""
    meta = common.machine_facts()
    rss = "; ".join(
        f"{name}: idle {v['start']:.0f}, warm {v['warm']:.0f}, peak {v['peak']:.0f}, end {v['end']:.0f} MiB"
        for name, v in load["rss_mb"].items()
    )
    text = DOC_TEMPLATE.format(
        when=time.strftime("%Y-%m-%d %H:%M"),
        commit=meta["commit"],
        cpus=meta["cpus"],
        load=meta["loadavg_1m"],
        table=markdown_table(table),
        reused=""
        if reused is None
        else f"  Only the lost-worker rows and section were re-measured; the rest is from {reused}.",
        failover=failover_table(failover),
        gil=gil_table(failover.get("gil", [])),
        promises=promises_table(load["jobs"]),
        corpus=corpus_table(figures.get("cases", [])),
        **{k: v for k, v in load.items() if k != "rss_mb"},
        rss=rss,
    )
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)


#: (what, its promise in its own docs' words, what this suite measured).
PROMISES = [
    (
        "Celery, `task_acks_late` + `task_reject_on_worker_lost`",
        'at-least-once: a late-acknowledged task "will be redelivered to another worker in the event of the '
        'machine losing power, or the worker instance being killed mid-execution" (glossary); but "even if '
        "task_acks_late is enabled, the worker will acknowledge tasks when the worker process executing them "
        'abruptly exits or is signaled" unless `task_reject_on_worker_lost` is set (configuration)',
        "redelivery waits for `visibility_timeout` (an hour); the job lease does better: a killed worker's job "
        "resumes on another within seconds (attempts = 2), a paused one's attempt is fenced off, and none of "
        "the {jobs} jobs under load ran twice",
    ),
    (
        "Redis AOF, `appendfsync everysec` (the compose file's)",
        'with the default fsync policy "Redis can lose just one second of writes in a dramatic event like a '
        "server power outage, or a single write if something wrong with the Redis process itself happens, but "
        'the operating system is still running correctly" (redis.conf)',
        "not staged: a power cut cannot be simulated on this machine",
    ),
    (
        "Redis AOF, `appendfsync always`",
        '"fsync after every write to the append only log. Slow, Safest." (redis.conf)',
        "Redis SIGKILLed with four jobs queued and one running: every job still succeeded",
    ),
    (
        "marsprint",
        "every job ends `succeeded`, `failed` (stable code and reason) or `cancelled`; none lost, none run twice; "
        "no 5xx for anything a client sends",
        "the table above",
    ),
]


def promises_table(jobs: int) -> str:
    """The promises next to the measurements, as Markdown."""
    lines = ["| | promise | measured here |", "|---|---|---|"]
    lines += [f"| {what} | {promise} | {measured.format(jobs=jobs)} |" for what, promise, measured in PROMISES]
    return "\n".join(lines)


DOC_TEMPLATE = """# Reliability and security: figures

Reproduce every number below with `make reliability` (`python -m benchmarks.reliability`; add
`ARGS=--quick` for a 20-job load run).  The same corpus, fuzzing, fault and security tests run in
`make test` (tests/reliability/ and tests/e2e/test_faults.py, with a 12-job load run).  Measured
{when}, commit {commit}, {cpus} cores shared with other work (load average {load} at the end).{reused}

{table}

*cases*: requests sent (corpus cases, fuzzed requests, key checks, status polls); *4xx*: refused
with a stable code; *failed cleanly*: accepted jobs that ended `failed` with a stable code and a
reason; *jobs*: accepted (202) — the fuzzer's are only queued, no worker runs them; *lost/dup*:
jobs never final, or run twice; *p50/p99*: the API's answer time (corpus, fuzzing, keys: each
request; load: status polls); *worker RSS*: each worker's process tree once warm and at the end;
*resume*: seconds from the fault to the start of the job's next attempt.

## A lost worker: leases, next to RabbitMQ

When a worker dies mid-job (its container killed, its host lost, the OOM killer taking the main
process), Celery on Redis hands its job to another worker only after `visibility_timeout`, an
hour here.  Two ways to do better were measured side by side (benchmarks/failover.py):

{failover}

**Chosen: leases, with Redis staying the broker.**  Every worker's main process renews, at each
heartbeat, a lease on the job its pool runs (`<prefix>:leases`, scored by Redis's clock); a lease
that lapses for `job_lease_s` (15 s, three beats) gets the job requeued by whichever worker's
reaper sees it first (an atomic compare-and-set per job, so exactly one does), with its dispatch
number raised and a new message sent (an outbox re-sends it if that reaper dies in between).
RabbitMQ redelivers a killed consumer's message at once, faster than the lease, but both are far
inside the one-minute target, and RabbitMQ alone fails the two other cases: a paused or cut-off
worker's message is handed on after the heartbeat timeout with nothing to stop the first worker,
which carries on when it comes back; and a job longer than `consumer_timeout` (30 minutes by
default, RabbitMQ's consumers guide, "Delivery Acknowledgement Timeout"; our time limit is 30 min
plus grace) is redelivered while it runs.  Fencing the attempts is needed whatever the broker, and
the lease is that fence; it adds no service to `make up` or the compose stack.  (RabbitMQ plus the
fence would resume a killed worker's job in well under a second; it was left out for the service
it adds: `broker_url` is still the Redis URL.)

What fences an attempt: the claim, the progress writes and the final status are compare-and-set
on the attempt number, and every stage boundary and every artifact write first checks it, so an
attempt that finds itself superseded stops without publishing (the benchmark compares each
artifact's modification time with the winner's finish).  A message whose dispatch number is
below the record's (the broker's late redelivery of the first message) is dropped; one that
arrives while a live worker holds the lease (a job longer than `visibility_timeout`) is dropped
too, so a job of any length runs once while its worker lives.  A worker that could not reach
Redis waits one full lease before reaping, so a Redis restart does not requeue live workers' jobs.

The heartbeat runs in the worker's main process, which runs no pipeline code (prefork pool), so
a native call that holds the GIL in the pool child cannot delay it.  It matters: a thread beside
the pipeline would stall for the whole of Open3D's Poisson reconstruction, which holds the GIL,
while OpenCV's and scipy's calls release it:

{gil}

The fault test stops the pool child outright for longer than the visibility timeout: the lease
lives on.  A pool child dies with its main process (Celery's prefork sets `PR_SET_PDEATHSIG`);
where that is missing, an orphaned child stops at its next stage boundary.

In the compose stack the same code runs unchanged (no new service).  A worker container whose
main process (PID 1) is killed exits; another replica's reaper requeues the job once the lease
lapses, and a container restarted by its restart policy comes back with the same node name but a
new lease identity (host, pid, random suffix), so its predecessor's lease still lapses, and its
own reaper acts once it has reached Redis for one lease.

## What the job service promises, next to what it builds on

{promises}

Sources: Celery glossary, "late acknowledgment" (docs.celeryq.dev/en/stable/glossary.html);
Celery configuration, `task_reject_on_worker_lost`
(docs.celeryq.dev/en/stable/userguide/configuration.html#task-reject-on-worker-lost); redis.conf,
section APPEND ONLY MODE (github.com/redis/redis, redis.conf).

What bridges the gaps: a job whose worker died is requeued when the worker's lease on it lapses
(15 s; "A lost worker" above), not after the Redis `visibility_timeout` (3600 s, now only a fallback); a
redelivered message is dropped when the job is final, when a later dispatch superseded it, or
while a live worker holds the lease, so a job longer than any timeout runs once; a job the hard
time limit kills (Celery then acknowledges it) is marked
`failed: job_timeout` by the task's failure handler; a worker whose Redis restarts retries the final
status for 30 s.

## The faults, one by one

- **Worker's main process SIGKILLed mid-job** (tests/e2e/test_faults.py, lease 3 s): the other
  worker resumes the job when the lease lapses; it succeeds with attempts = 2 on the other worker,
  its pool child is gone, nothing it wrote is newer than the winner's finish.
- **Worker paused past its lease** (SIGSTOP of its process group), resumed once the other worker
  took the job: the paused attempt logs that it was superseded and stops; the job succeeds once,
  with attempts = 2, and the resumed worker serves the next job.
- **Job longer than the visibility timeout** (5 s, pool child stopped meanwhile): the broker's
  redelivery reaches an idle worker, which drops it (the lease lives); the job succeeds with
  attempts = 1.
- **Broker SIGKILLed** (Redis, append-only file, fsync always) with three jobs queued and one
  running: every job succeeds, each with attempts = 1.
- **Redis SIGKILLed and restarted** with `--appendonly yes --appendfsync always` on a data
  directory, four jobs queued and one running: the API answers 503 `job_store_unavailable` while Redis
  is down, then every job (and one submitted after the restart) succeeds.
- **API SIGKILLed and restarted** while a job runs: the running job finishes, the finished job's
  record and artifacts are served unchanged by the new process.
- **Time limits**: a stopped pool process stands for work stuck past its limit (a native call that
  ignores signals, swapping).  Resumed after the soft limit, the job ends `failed: job_timeout`; left
  stopped, the worker kills it at the hard limit and the job still ends `failed: job_timeout` (before
  this suite it stayed `running` until its record expired).  The same worker then runs a normal
  job to `succeeded`.
- **Artifact store full or unwritable**: the stack's artifact directory is remounted as a 256 KiB
  tmpfs (room for the inputs, not the meshes): the job ends `failed: artifact_store_error` ("No space
  left on device") and what it wrote is removed; read-only, the API answers 503 `artifact_store_error`
  and creates no job; given space again, the same worker's next job succeeds.  This needs root
  (a tmpfs mount); without it the test is skipped with that reason.  Permission bits cannot stand
  in, because root (CI here) ignores them.

## Load

{jobs} jobs submitted at once (16 threads) to {workers} single-process workers, while {pollers}
clients each read one job's status every {poll_interval_s} s: {succeeded} succeeded, {lost} lost,
{duplicated} run twice, in {wall_s:.0f} s ({jobs_per_min} jobs/min).  Submit latency p50
{submit_p50_ms} ms, p99 {submit_p99_ms} ms; {poll_requests} status polls, p50 {poll_p50_ms} ms,
p99 {poll_p99_ms} ms.  Worker memory (process tree): {rss}.  Pool processes are recycled every 50 jobs
(`worker_max_tasks_per_child`), which bounds native leaks.

## Security, where each property is checked

- API keys (`MARSPRINT_API_KEYS`): every documented job route answers 401 `unauthorized` without
  a valid key; probes stay open (tests/reliability/test_security.py); keys are compared in
  constant time, and another key's jobs are 404.
- Per-key quota (`MARSPRINT_MAX_ACTIVE_JOBS_PER_KEY`, default 10 unfinished jobs): 429
  `quota_exceeded`, checked before anything is stored; counted atomically in Redis.
- Upload caps: bytes (streamed count, declared length) and pixels (from the header, so a
  decompression bomb is refused before decoding): the PNG/JPEG/TIFF bomb cases of the corpus.
- Job ids are random UUID4; artifact names come from a fixed list: the corpus's `..`, encoded
  slash, absolute path and NUL cases all get 404.
- No SSRF: a rover request names a pair only by enums and digits (no field can hold a URL); the
  fetcher talks only to the configured hosts, redirects included (corpus case "NASA redirects to
  a foreign host" fails `source_host_not_allowed`).
- No stack traces: no corpus, fuzz or fault response contains one.
- CORS closed unless `MARSPRINT_CORS_ORIGINS` names origins (tests/api/routes/test_jobs.py).

## Every corpus case

{corpus}
"""
