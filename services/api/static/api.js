// Talking to the /v1 API of the server that serves the page: errors, the API key, event streams.

const KEY_STORE = 'marsprint.apiKey';

/** A refusal from the API (or the network), carrying the API's stable code and readable detail. */
export class ApiError extends Error {
  constructor(status, code, detail) {
    super(`${code}: ${detail}`);
    this.status = status;
    this.code = code;
    this.detail = detail;
  }
}

export function apiKey() {
  return sessionStorage.getItem(KEY_STORE) ?? '';
}

export function setApiKey(key) {
  if (key) sessionStorage.setItem(KEY_STORE, key);
  else sessionStorage.removeItem(KEY_STORE);
}

function apiHeaders(extra = {}) {
  const key = apiKey();
  return key ? { ...extra, 'X-API-Key': key } : { ...extra };
}

/** fetch() against the API; a non-2xx answer becomes an ApiError carrying the API's code and detail. */
export async function api(path, options = {}) {
  let res;
  try {
    res = await fetch(path, { ...options, headers: apiHeaders(options.headers) });
  } catch (err) {
    if (err.name === 'AbortError') throw err;
    throw new ApiError(0, 'network_error', `the server could not be reached (${err.message})`);
  }
  if (!res.ok) {
    let body = null;
    try { body = await res.json(); } catch { /* not the API's JSON error shape */ }
    if (body && typeof body.code === 'string') throw new ApiError(res.status, body.code, String(body.detail ?? ''));
    throw new ApiError(res.status, `http_${res.status}`, res.statusText || 'request failed');
  }
  return res;
}

/** What this deployment accepts (GET /v1/limits): upload limits, option bounds, calibration keys, stages. */
export async function loadLimits() {
  return (await api('/v1/limits')).json();
}

/** URL usable by <img>/<a>: the plain href, or (when an API key must be sent) a blob URL. */
export async function artifactUrl(href) {
  if (!apiKey()) return href;
  const res = await api(href);
  return URL.createObjectURL(await res.blob());
}

/**
 * Read a text/event-stream response and call onEvent({event, data}) for each event.
 * fetch() rather than EventSource so the API key header can be sent and an error answer's
 * JSON body (code, detail) can be read.
 */
export async function readEvents(res, onEvent) {
  const reader = res.body.pipeThrough(new TextDecoderStream()).getReader();
  let buffer = '';
  for (;;) {
    const { value, done } = await reader.read();
    if (done) return;
    buffer += value.replace(/\r\n?/g, '\n');
    let end;
    while ((end = buffer.indexOf('\n\n')) >= 0) {
      const block = buffer.slice(0, end);
      buffer = buffer.slice(end + 2);
      let event = 'message';
      const data = [];
      for (const line of block.split('\n')) {
        if (!line || line.startsWith(':')) continue; // comments are keep-alive pings
        const colon = line.indexOf(':');
        const field = colon < 0 ? line : line.slice(0, colon);
        const val = colon < 0 ? '' : line.slice(colon + 1).replace(/^ /, '');
        if (field === 'event') event = val;
        else if (field === 'data') data.push(val);
      }
      if (data.length) onEvent({ event, data: data.join('\n') });
    }
  }
}
