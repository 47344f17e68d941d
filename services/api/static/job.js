// Following a job (event stream, stages, progress, errors), its results, and the recent-jobs list.
import { ApiError, api, artifactUrl, readEvents } from './api.js';
import { $, formatBytes, formatNumber } from './dom.js';

// How the stages /v1/limits names are shown; a stage without a label shows its name.
const STAGE_LABELS = {
  fetch: 'Fetching the rover pair', rectification: 'Rectification', inputs: 'Reading images', pairs: 'Stereo pairs',
  stereo: 'Stereo matching', depth: 'Depth', completion: 'Surface completion', printable: 'Printable solid',
  export: 'Writing files', metrics: 'Metrics', preview: 'Preview', done: 'Done',
};
const DOWNLOADS = [
  ['printable.stl', 'STL'], ['printable.obj', 'OBJ (coloured)'], ['printable.3mf', '3MF'], ['metrics.json', 'Metrics JSON'],
  ['dem.tif', 'DEM GeoTIFF'], ['uncertainty.obj', 'OBJ (coloured by σ)'], ['uncertainty.ply', 'PLY (coloured by σ)'],
];
const FINAL = ['succeeded', 'failed', 'cancelled'];

let stages = [];
let viewer = null;
let current = { id: null, abort: null };

/** Give the module the stage order (from /v1/limits) and the 3D viewer. */
export function initJobs(options) {
  stages = options.stages;
  viewer = options.viewer;
}

export function currentJobId() {
  return current.id;
}

// ---------------------------------------------------------------------------------------------
// Progress

function renderStages(job) {
  const list = $('stages');
  const names = [...stages];
  // Rover jobs (and pairs with camera models) report stages of their own first: shown as they arrive.
  if (job.stage && job.stage !== 'done' && !names.includes(job.stage)) names.unshift(job.stage);
  const at = job.status === 'succeeded' ? names.length : names.indexOf(job.stage);
  list.replaceChildren(...names.map((name, i) => {
    const li = document.createElement('li');
    li.textContent = STAGE_LABELS[name] ?? name;
    li.dataset.stage = name;
    if (i < at) li.className = 'done';
    else if (i === at && job.status === 'running') { li.className = 'current'; li.setAttribute('aria-current', 'step'); }
    return li;
  }));
}

/** One line per pair of a multi-pair job: label, state, percent, worker, and why it failed. */
function renderPairs(job) {
  const list = $('pair-progress');
  list.hidden = !job.pairs?.length;
  if (list.hidden) return;
  list.replaceChildren(...job.pairs.map((pair) => {
    const li = document.createElement('li');
    li.className = `pair ${pair.status}`;
    li.dataset.pair = String(pair.index);
    const name = document.createElement('span');
    name.className = 'what';
    name.textContent = pair.label;
    const bar = document.createElement('progress');
    bar.max = 100;
    bar.value = Math.round(pair.percent);
    bar.setAttribute('aria-label', `${pair.label}: ${Math.round(pair.percent)} %`);
    const state = document.createElement('span');
    state.className = `badge ${pair.status}`;
    const stage = pair.status === 'running' && pair.stage ? ` · ${STAGE_LABELS[pair.stage] ?? pair.stage}` : '';
    state.textContent = `${pair.status}${stage}${pair.attempts > 1 ? ` · attempt ${pair.attempts}` : ''}`;
    li.append(name, ' ', bar, ' ', state);
    if (pair.worker) li.title = `on ${pair.worker}`;
    if (pair.error) {
      const why = document.createElement('span');
      why.className = 'why';
      why.textContent = ` ${pair.error.code}: ${pair.error.detail}`;
      li.append(why);
    }
    return li;
  }));
}

function renderProgress(job) {
  const percent = Math.round(job.percent ?? 0);
  $('progress').value = percent;
  $('percent').textContent = `${percent} %`;
  const stage = STAGE_LABELS[job.stage] ?? job.stage;
  const text = {
    queued: 'Queued — waiting for a worker.',
    running: `Running: ${stage ?? 'starting'} (${percent} %)${job.cancel_requested ? ' — cancelling at the next stage' : ''}${job.attempts > 1 ? ` — attempt ${job.attempts}` : ''}`,
    succeeded: 'Finished (100 %).',
    failed: 'Failed.',
    cancelled: 'Cancelled.',
  }[job.status] ?? job.status;
  $('progress-label').textContent = text;
  $('job').dataset.status = job.status;
  $('cancel').hidden = FINAL.includes(job.status);
  renderStages(job);
  renderPairs(job);
}

function showJobError(title, code, detail) {
  const box = $('job-error');
  const head = document.createElement('strong');
  head.textContent = title;
  const parts = [head];
  if (code) {
    const c = document.createElement('code');
    c.textContent = code;
    parts.push(document.createTextNode(' '), c);
  }
  if (detail) parts.push(document.createTextNode(` ${detail}`));
  box.replaceChildren(...parts);
  box.hidden = false;
}

/** Show the job with this id (known: its record, when the caller has it) and follow it to the end. */
export async function openJob(id, known = null) {
  if (current.abort) current.abort.abort();
  const abort = new AbortController();
  current = { id, abort };
  if (location.hash !== `#job=${id}`) history.replaceState(null, '', `#job=${id}`);
  $('job').hidden = false;
  $('job-id').textContent = id.slice(0, 8);
  $('job-id').title = id;
  $('job-error').hidden = true;
  $('result').hidden = true;
  $('progress-block').hidden = false;
  try {
    const job = known ?? await (await api(`/v1/jobs/${id}`, { signal: abort.signal })).json();
    renderProgress(job);
    // On a narrow screen the job panel sits below the form: bring it into view.
    if ($('job').getBoundingClientRect().top > window.innerHeight) $('job').scrollIntoView({ block: 'start' });
    await onJobState(FINAL.includes(job.status) ? job : await follow(id, abort.signal));
  } catch (err) {
    if (err.name === 'AbortError') return;
    if (err instanceof ApiError) showJobError('Could not follow the job:', err.code, err.detail);
    else showJobError('Could not follow the job:', 'client_error', err.message);
  }
}

/** Follow the event stream until a final state; reconnects if the stream drops early. */
async function follow(id, signal) {
  for (let attempt = 0; ; attempt += 1) {
    let last = null;
    try {
      const res = await api(`/v1/jobs/${id}/events`, { signal, headers: { Accept: 'text/event-stream' } });
      await readEvents(res, ({ event, data }) => {
        const payload = JSON.parse(data);
        if (event === 'gone') throw new ApiError(404, payload.code, payload.detail);
        last = payload;
        renderProgress(payload);
      });
    } catch (err) {
      if (err.name === 'AbortError' || (err instanceof ApiError && err.status >= 400 && err.status < 500)) throw err;
      if (attempt >= 5) throw err;
    }
    if (last && FINAL.includes(last.status)) return last;
    $('progress-label').textContent = 'Connection to the server dropped; reconnecting…';
    await new Promise((resolve) => setTimeout(resolve, 1000 * (attempt + 1)));
  }
}

async function onJobState(job) {
  renderProgress(job);
  refreshJobs();
  if (job.status === 'failed') {
    showJobError('The job failed:', job.error?.code, job.error?.detail);
  } else if (job.status === 'cancelled') {
    showJobError('The job was cancelled.', job.error?.code, job.error?.detail);
  } else if (job.status === 'succeeded') {
    $('progress-block').hidden = true;
    await showResult(job);
  }
}

/** Ask the API to cancel the job on show. */
export async function cancelJob() {
  if (!current.id) return;
  try {
    const res = await api(`/v1/jobs/${current.id}`, { method: 'DELETE' });
    renderProgress(await res.json());
  } catch (err) {
    if (err instanceof ApiError) showJobError('Could not cancel:', err.code, err.detail);
  }
}

// ---------------------------------------------------------------------------------------------
// Results

function renderMetrics(report) {
  const p = report.printable ?? {};
  $('m-size').textContent = Array.isArray(p.bbox_mm) ? `${p.bbox_mm.map((v) => formatNumber(v)).join(' × ')} mm` : '—';
  $('m-volume').textContent = typeof p.volume_mm3 === 'number'
    ? `${formatNumber(p.volume_mm3 / 1000)} cm³ (${formatNumber(p.volume_mm3, 0)} mm³)` : '—';
  $('m-inferred').textContent = typeof p.inferred_fraction === 'number' ? `${formatNumber(100 * p.inferred_fraction)} %` : '—';
  $('m-watertight').textContent = p.watertight === true ? 'yes' : p.watertight === false ? 'no' : '—';
  $('m-watertight').className = p.watertight === true ? 'ok' : p.watertight === false ? 'bad' : '';
  $('notes').textContent = (report.notes ?? []).join(' ');
}

async function renderDownloads(job) {
  const published = new Map(job.artifacts.map((a) => [a.name, a]));
  const items = [];
  for (const [name, label] of DOWNLOADS) {
    const artifact = published.get(name);
    if (!artifact) continue;
    const li = document.createElement('li');
    const a = document.createElement('a');
    a.href = await artifactUrl(artifact.href);
    a.download = name;
    a.dataset.artifact = name;
    a.className = 'button';
    a.textContent = `${label}`;
    const size = document.createElement('span');
    size.className = 'size';
    size.textContent = formatBytes(artifact.size_bytes);
    li.append(a, ' ', size);
    items.push(li);
  }
  $('downloads').replaceChildren(...items);
}

async function showResult(job) {
  const published = new Set(job.artifacts.map((a) => a.name));
  const href = (name) => job.artifacts.find((a) => a.name === name)?.href;
  $('result').hidden = false;
  $('credit').hidden = job.kind !== 'rover';
  const tasks = [renderDownloads(job), viewer.load(job)];
  for (const [id, name] of [['img-preview', 'preview.png'], ['img-disparity', 'disparity.png']]) {
    const img = $(id);
    img.closest('figure').hidden = !published.has(name);
    if (published.has(name)) tasks.push(artifactUrl(href(name)).then((url) => { img.src = url; }));
  }
  if (published.has('metrics.json')) {
    tasks.push(api(`/v1/jobs/${job.id}/metrics`).then((r) => r.json()).then((report) => {
      renderMetrics(report);
      if (report.credit) { $('credit').textContent = report.credit; $('credit').hidden = false; }
      if (report.mosaic?.failures?.length) {
        const skipped = report.mosaic.failures.map((f) => `${f.pair_id ?? f.label ?? '?'} (${f.code})`).join(', ');
        $('notes').textContent = `Pairs skipped: ${skipped}. ${$('notes').textContent}`;
      }
    }));
  }
  const results = await Promise.allSettled(tasks);
  const failed = results.find((r) => r.status === 'rejected');
  if (failed) {
    const err = failed.reason;
    showJobError('Part of the result could not be loaded:', err.code ?? 'client_error', err.detail ?? err.message);
  }
}

// ---------------------------------------------------------------------------------------------
// Recent jobs

function describeJob(job) {
  if (job.kind === 'rover' && job.source) {
    const pairs = job.source.sclks ? ` · ${job.source.sclks.length} pairs` : job.source.all_at_position ? ' · every pair at a position' : '';
    return `${job.source.mission.toUpperCase()} sol ${job.source.sol} · ${job.source.camera}${pairs}`;
  }
  if (job.pairs?.length) return `Upload ${job.id.slice(0, 8)} · ${job.pairs.length} pairs fused`;
  return `Upload ${job.id.slice(0, 8)} · ${job.options.stereo} → ${job.options.completion}`;
}

function formatWhen(date) {
  const time = date.toLocaleTimeString([], { hour: '2-digit', minute: '2-digit' });
  if (date.toDateString() === new Date().toDateString()) return time;
  return `${date.toLocaleDateString([], { month: 'short', day: 'numeric' })} ${time}`;
}

let refreshing = null;

/** Reload the recent-jobs list (one request at a time). */
export async function refreshJobs() {
  if (refreshing) return refreshing;
  refreshing = (async () => {
    $('jobs-error').textContent = '';
    try {
      const page = await (await api('/v1/jobs?limit=10')).json();
      $('jobs-empty').hidden = page.items.length > 0;
      $('jobs').replaceChildren(...page.items.map((job) => {
        const li = document.createElement('li');
        const button = document.createElement('button');
        button.type = 'button';
        button.className = 'job-link';
        button.dataset.jobId = job.id;
        const status = document.createElement('span');
        status.className = `badge ${job.status}`;
        status.textContent = job.status === 'running' ? `running ${Math.round(job.percent)} %` : job.status;
        const what = document.createElement('span');
        what.className = 'what';
        what.textContent = describeJob(job);
        const when = document.createElement('time');
        when.dateTime = job.created_at;
        when.textContent = formatWhen(new Date(job.created_at));
        button.append(status, what, when);
        button.setAttribute('aria-label', `Open job ${job.id.slice(0, 8)}: ${job.status}, ${describeJob(job)}, ${when.textContent}`);
        button.addEventListener('click', () => openJob(job.id));
        li.append(button);
        return li;
      }));
    } catch (err) {
      $('jobs-error').textContent = err instanceof ApiError ? `Could not list jobs: ${err.code} ${err.detail}` : err.message;
    } finally {
      refreshing = null;
    }
  })();
  return refreshing;
}
