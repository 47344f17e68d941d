"""The job store's atomic status changes, as Redis Lua scripts (one round trip, no races).

Owns the script texts :class:`~shared.jobs.JobStore` registers: ``TRANSITION`` (compare-and-set
of a record's status), ``CLAIM``/``RENEW``/``REAP`` (a worker's lease on a job, on Redis's own
clock) and ``ADMIT`` (an owner's quota of unfinished jobs).  Each states its KEYS and ARGV.
"""

from __future__ import annotations

__all__ = ["ADMIT", "CLAIM", "REAP", "RENEW", "TRANSITION"]

# KEYS[1] = job hash.  ARGV[1] = comma-separated statuses the job may be in, ARGV[2] = field to
# increment by one ('' for none), ARGV[3] = fence field ('' for none) that must equal ARGV[4]
# (a running job claimed without a lease passes a lease fence), ARGV[5..] = field/value pairs to
# set.  Returns 1 when applied.
TRANSITION = """
local status = redis.call('HGET', KEYS[1], 'status')
if not status then return 0 end
if ARGV[3] ~= '' then
  local held = redis.call('HGET', KEYS[1], ARGV[3])
  if held ~= ARGV[4] and not (ARGV[3] == 'lease' and not held and status == 'running') then return 0 end
end
for allowed in string.gmatch(ARGV[1], '[^,]+') do
  if allowed == status then
    if ARGV[2] ~= '' then redis.call('HINCRBY', KEYS[1], ARGV[2], 1) end
    if #ARGV > 4 then redis.call('HSET', KEYS[1], unpack(ARGV, 5)) end
    return 1
  end
end
return 0
"""

# Lease times are Redis's own clock (TIME), so workers' clocks may disagree.
REDIS_NOW = "local t = redis.call('TIME') local now = tonumber(t[1]) + tonumber(t[2]) / 1000000"

# Claim a job for one attempt.  KEYS[1] = job hash, KEYS[2] = leases.  ARGV[1] = the message's
# dispatch number, ARGV[2] = lease holder (worker instance), ARGV[3] = worker name, ARGV[4] = the
# worker's clock (for started_at), ARGV[5] = lease seconds, ARGV[6] = job id.  Returns
# {outcome, n}: {1, attempt} claimed, {0, 0} unknown, {-1, 0} final, {-2, dispatch} stale
# message, {-3, 0} held by a live lease.
CLAIM = (
    REDIS_NOW
    + """
local status = redis.call('HGET', KEYS[1], 'status')
if not status then return {0, 0} end
if status ~= 'queued' and status ~= 'running' then return {-1, 0} end
local current = tonumber(redis.call('HGET', KEYS[1], 'dispatch') or '1')
local dispatch = tonumber(ARGV[1])
if dispatch < current then return {-2, current} end
if status == 'running' then
  local expiry = redis.call('ZSCORE', KEYS[2], ARGV[6])
  if expiry and tonumber(expiry) > now then return {-3, 0} end
end
local attempt = redis.call('HINCRBY', KEYS[1], 'attempts', 1)
redis.call('HSET', KEYS[1], 'status', 'running', 'started_at', ARGV[4], 'updated_at', ARGV[4],
  'worker', ARGV[3], 'lease', ARGV[2], 'dispatch', tostring(math.max(dispatch, current)))
redis.call('ZADD', KEYS[2], now + tonumber(ARGV[5]), ARGV[6])
return {1, attempt}
"""
)

# Renew a lease.  KEYS[1] = job hash, KEYS[2] = leases.  ARGV[1] = holder, ARGV[2] = lease
# seconds, ARGV[3] = job id.  Returns 1 when the holder still runs the job.
RENEW = (
    REDIS_NOW
    + """
if redis.call('HGET', KEYS[1], 'status') == 'running' and redis.call('HGET', KEYS[1], 'lease') == ARGV[1] then
  redis.call('ZADD', KEYS[2], now + tonumber(ARGV[2]), ARGV[3])
  return 1
end
return 0
"""
)

# Requeue a job whose lease lapsed.  KEYS[1] = job hash, KEYS[2] = leases, KEYS[3] = outbox.
# ARGV[1] = job id, ARGV[2] = the worker's clock (updated_at).  Returns the new dispatch number,
# or 0 when nothing was due.
REAP = (
    REDIS_NOW
    + """
local expiry = redis.call('ZSCORE', KEYS[2], ARGV[1])
if not expiry or tonumber(expiry) > now then return 0 end
redis.call('ZREM', KEYS[2], ARGV[1])
if redis.call('HGET', KEYS[1], 'status') ~= 'running' then return 0 end
local dispatch = tonumber(redis.call('HGET', KEYS[1], 'dispatch') or '1') + 1
redis.call('HSET', KEYS[1], 'status', 'queued', 'dispatch', tostring(dispatch), 'percent', '0',
  'updated_at', ARGV[2])
redis.call('HDEL', KEYS[1], 'lease', 'worker', 'stage')
redis.call('ZADD', KEYS[3], now, ARGV[1])
return dispatch
"""
)

# KEYS[1] = an owner's unfinished jobs (sorted set, score = admission time).  ARGV[1] = quota,
# ARGV[2] = job id, ARGV[3] = job-key prefix, ARGV[4] = now, ARGV[5] = seconds an admitted id may
# wait for its record, ARGV[6] = set lifetime.  Members whose record is final or gone are dropped,
# so the set heals itself.  Returns -1 when admitted, else the unfinished count.  (Job keys are
# built in the script: fine on one Redis, not on a cluster.)
ADMIT = """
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
