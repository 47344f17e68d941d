// marsprint web page: submit a print request, follow it, view and download the model.
// Plain ES modules, no build step; talks only to the /v1 API of the server that serves it.
// What the service accepts (limits, option bounds, calibration keys, stages) comes from
// GET /v1/limits, never from copies here.
//   api.js     requests, errors, the API key, event streams
//   form.js    the request form: limits applied, browser-side checks, submission
//   pairs.js   multi-pair requests: pair rows with camera models, rover clocks, every pair at a position
//   job.js     following a job, its results, the recent-jobs list
//   viewer.js  the 3D view
import { ApiError, apiKey, loadLimits, setApiKey } from './api.js';
import { $ } from './dom.js';
import { applyLimits, initForm, showFormError } from './form.js';
import { cancelJob, currentJobId, initJobs, openJob, refreshJobs } from './job.js';
import { Viewer } from './viewer.js';

const viewer = new Viewer($('viewer'));

function jobFromHash() {
  const m = location.hash.match(/^#job=([0-9a-fA-F-]{36})$/);
  if (m && m[1] !== currentJobId()) openJob(m[1]);
}

async function start() {
  let stages = [];
  try {
    const limits = await loadLimits();
    applyLimits(limits);
    stages = limits.stages;
  } catch (err) {
    const shown = err instanceof ApiError ? err : new ApiError(0, 'client_error', err.message);
    showFormError(new ApiError(shown.status, shown.code, `could not read what this service accepts: ${shown.detail}`));
  }
  initJobs({ stages, viewer });
  initForm({
    onCreated: (job) => {
      refreshJobs();
      openJob(job.id, job);
    },
  });
  $('cancel').addEventListener('click', cancelJob);
  $('refresh-jobs').addEventListener('click', refreshJobs);
  $('colour-toggle').addEventListener('change', () => viewer.applyColour());
  $('sigma-toggle').addEventListener('change', (e) => viewer.showSigma(e.target.checked));
  $('reset-view').addEventListener('click', () => viewer.resetView());
  const keyInput = $('api_key');
  keyInput.value = apiKey();
  keyInput.addEventListener('change', () => {
    setApiKey(keyInput.value);
    refreshJobs();
  });
  window.addEventListener('hashchange', jobFromHash);
  refreshJobs();
  jobFromHash();
  document.documentElement.dataset.ready = 'true';
}

start();
