// The request form: set up from the API's limits, checked in the browser, sent as multipart or JSON.
// The server's checks stay authoritative; these catch most mistakes before an upload.
import { ApiError, api } from './api.js';
import { $, formatBytes } from './dom.js';
import { appendPairs, applyPairLimits, checkPairRows, checkRoverPairs, initPairs, roverSource } from './pairs.js';

// How image kinds (extensions in /v1/limits) are named to people.
const KIND_NAMES = { png: 'PNG', jpg: 'JPEG', tif: 'TIFF' };

let limits = null;

// ---------------------------------------------------------------------------------------------
// Setting the form up from GET /v1/limits

function applyFieldLimits(el, field) {
  if (!el || !field) return;
  const lower = field.minimum ?? field.exclusive_minimum;
  const upper = field.maximum ?? field.exclusive_maximum;
  if (lower !== null && lower !== undefined) el.min = String(lower);
  if (upper !== null && upper !== undefined) el.max = String(upper);
  if (el.type === 'number') el.step = field.types.includes('number') ? 'any' : '1';
  if (field.pattern) el.pattern = field.pattern.replace(/^\^|\$$/g, '');
  if (field.default !== null && field.default !== undefined) el.value = String(field.default);
}

function applyChoices(select, field) {
  if (!select || !field?.choices) return;
  // Offer exactly the values the API accepts (a value without a label here shows its name).
  for (const option of [...select.options]) if (!field.choices.includes(option.value)) option.remove();
  const offered = new Set([...select.options].map((o) => o.value));
  for (const value of field.choices) if (!offered.has(value)) select.add(new Option(value, value));
  if (field.default !== null && field.default !== undefined) select.value = String(field.default);
}

function kindList(kinds) {
  const names = kinds.map((k) => KIND_NAMES[k] ?? k.toUpperCase());
  return names.length > 1 ? `${names.slice(0, -1).join(', ')} or ${names.at(-1)}` : names.join('');
}

/** Copy bounds, defaults, choices and hints from the limits document into the form. */
export function applyLimits(doc) {
  limits = doc;
  for (const el of document.querySelectorAll('#options input[type="number"]')) applyFieldLimits(el, doc.options[el.name]);
  for (const select of document.querySelectorAll('#options select')) applyChoices(select, doc.options[select.name]);
  const formats = doc.options.formats;
  for (const box of document.querySelectorAll('input[name="formats"]')) {
    if (formats.choices && !formats.choices.includes(box.value)) box.closest('label').remove();
    else box.checked = (formats.default ?? []).includes(box.value);
  }
  applyFieldLimits($('sol'), doc.rover_source.sol);
  applyFieldLimits($('sclk'), doc.rover_source.sclk);
  for (const name of ['mission', 'camera']) applyChoices($(name), doc.rover_source[name]);

  const kinds = Object.keys(doc.upload.image_media_types);
  const accept = [...Object.values(doc.upload.image_media_types), ...kinds.map((k) => `.${k}`)].join(',');
  $('left').accept = accept;
  $('right').accept = accept;
  const { max_upload_bytes: bytes, max_image_pixels: pixels } = doc.upload;
  $('left-hint').textContent = `Rectified ${kindList(kinds)}, up to ${formatBytes(bytes)} and ${pixels / 1e6} megapixels.`;
  const keys = $('calibration-keys');
  keys.textContent = calibrationKeys().join(', ');
  applyPairLimits(doc);
}

function calibrationKeys() {
  return Object.entries(limits.calibration).filter(([, f]) => f.required).map(([k]) => k);
}

// ---------------------------------------------------------------------------------------------
// Client-side checks

function setFieldError(name, message) {
  const slot = document.querySelector(`[data-error-for="${name}"]`);
  if (slot) slot.textContent = message;
  const input = $(name);
  if (input) input.setAttribute('aria-invalid', 'true');
}

export function clearErrors() {
  for (const slot of document.querySelectorAll('[data-error-for]')) slot.textContent = '';
  for (const el of document.querySelectorAll('[aria-invalid]')) el.removeAttribute('aria-invalid');
  const box = $('form-error');
  box.hidden = true;
  box.replaceChildren();
}

async function sniffImage(file) {
  const b = new Uint8Array(await file.slice(0, 8).arrayBuffer());
  const starts = (...sig) => sig.every((v, i) => b[i] === v);
  if (starts(0x89, 0x50, 0x4e, 0x47, 0x0d, 0x0a, 0x1a, 0x0a)) return 'png';
  if (starts(0xff, 0xd8, 0xff)) return 'jpg';
  if (starts(0x49, 0x49, 0x2a, 0x00) || starts(0x4d, 0x4d, 0x00, 0x2a)) return 'tif';
  return null;
}

/** Check one image file; returns {error} or {width, height} (null sizes for TIFF, which browsers cannot decode). */
async function checkImage(file, eye) {
  if (!file) return { error: `Choose the ${eye} image.` };
  const { max_upload_bytes: maxBytes, max_image_pixels: maxPixels, image_media_types: kinds } = limits.upload;
  if (file.size > maxBytes) {
    return { error: `${file.name} is ${formatBytes(file.size)}; the limit is ${formatBytes(maxBytes)}.` };
  }
  const kind = await sniffImage(file);
  if (!kind || !(kind in kinds)) return { error: `${file.name} is not a ${kindList(Object.keys(kinds))} image.` };
  if (kind === 'tif') return { width: null, height: null }; // the server reads TIFF headers
  let bitmap;
  try {
    bitmap = await createImageBitmap(file);
  } catch {
    return { error: `${file.name} could not be decoded as an image.` };
  }
  const { width, height } = bitmap;
  bitmap.close();
  if (width * height > maxPixels) {
    return { error: `${file.name} is ${width}×${height} = ${(width * height / 1e6).toFixed(1)} megapixels; the limit is ${maxPixels / 1e6}.` };
  }
  if (width < 2 || height < 2) return { error: `${file.name} is ${width}×${height}; too small for stereo.` };
  return { width, height };
}

async function checkCalibration(file) {
  if (!file) return null;
  const maxBytes = limits.upload.max_calibration_bytes;
  if (file.size > maxBytes) return `The calibration file is ${formatBytes(file.size)}; the limit is ${formatBytes(maxBytes)}.`;
  let parsed;
  try {
    parsed = JSON.parse(await file.text());
  } catch (err) {
    return `The calibration is not valid JSON (${err.message}).`;
  }
  if (!parsed || typeof parsed !== 'object' || Array.isArray(parsed)) return 'The calibration must be a JSON object.';
  const missing = calibrationKeys().filter((k) => typeof parsed[k] !== 'number' || !Number.isFinite(parsed[k]));
  if (missing.length) return `The calibration needs numbers for: ${missing.join(', ')}.`;
  const nonPositive = Object.entries(limits.calibration)
    .filter(([k, f]) => f.exclusive_minimum === 0 && typeof parsed[k] === 'number' && parsed[k] <= 0)
    .map(([k]) => k);
  if (nonPositive.length) return `These calibration values must be positive: ${nonPositive.join(', ')}.`;
  return null;
}

function checkNumber(id) {
  const el = $(id);
  const v = el.validity;
  if (v.valueMissing || el.value === '') return 'Enter a number.';
  if (v.badInput) return 'Not a number.';
  if (v.rangeUnderflow || v.rangeOverflow) return `Between ${el.min} and ${el.max}.`;
  if (v.stepMismatch) return 'A whole number.';
  return null;
}

export function sourceKind() {
  return document.querySelector('input[name="source"]:checked').value;
}

function chosenFormats() {
  return [...document.querySelectorAll('input[name="formats"]:checked')].map((el) => el.value);
}

/** Run every client-side check; show each message next to its field; true when all pass. */
async function validateForm() {
  clearErrors();
  const errors = {};
  for (const el of document.querySelectorAll('#options input[type="number"]')) {
    const message = checkNumber(el.id);
    if (message) errors[el.id] = message;
  }
  if (!chosenFormats().length) errors.formats = 'Pick at least one file format.';
  if (sourceKind() === 'upload') {
    const [left, right] = await Promise.all([checkImage($('left').files[0], 'left'), checkImage($('right').files[0], 'right')]);
    if (left.error) errors.left = left.error;
    if (right.error) errors.right = right.error;
    if (!left.error && !right.error && left.width !== null && right.width !== null
        && (left.width !== right.width || left.height !== right.height)) {
      errors.right = `The right image is ${right.width}×${right.height} but the left is ${left.width}×${left.height}; a stereo pair needs equal sizes.`;
    }
    const calibration = await checkCalibration($('calibration').files[0]);
    if (calibration) errors.calibration = calibration;
  } else if (sourceKind() === 'pairs') {
    const missing = checkPairRows();
    if (missing) errors.pairs = missing;
  } else {
    const sol = checkNumber('sol');
    if (sol) errors.sol = sol;
    Object.assign(errors, checkRoverPairs(new RegExp(limits.rover_source.sclk.pattern)));
  }
  for (const [name, message] of Object.entries(errors)) setFieldError(name, message);
  const first = Object.keys(errors)[0];
  if (first) ($(first) || document.querySelector(`input[name="${first}"]`))?.focus();
  return !first;
}

/** Show an error box under the form: the API's code and detail, pointing at the field it names. */
export function showFormError(err) {
  const box = $('form-error');
  const code = document.createElement('code');
  code.textContent = err.code;
  const text = document.createElement('span');
  text.textContent = ` ${err.detail}`;
  const title = document.createElement('strong');
  title.textContent = err.status ? `The server refused the request (HTTP ${err.status}): ` : 'The request failed: ';
  box.replaceChildren(title, code, text);
  box.hidden = false;
  // Point at the field the API names, when it names one.
  const field = { image_size_mismatch: 'right', invalid_calibration: 'calibration' }[err.code]
    ?? ['left', 'right', 'calibration'].find((name) => err.detail.startsWith(name));
  if (field && sourceKind() === 'upload') setFieldError(field, err.detail);
}

// ---------------------------------------------------------------------------------------------
// Submitting

/** The job options as the form states them (field names are JobOptions' names). */
function optionValues() {
  const options = {};
  for (const el of document.querySelectorAll('#options select, #options input[type="number"]')) {
    options[el.name] = el.type === 'number' ? Number(el.value) : el.value;
  }
  options.formats = chosenFormats();
  return options;
}

function requestBody() {
  const options = optionValues();
  if (sourceKind() === 'rover') {
    const source = roverSource({ mission: $('mission').value, sol: Number($('sol').value), camera: $('camera').value });
    return { body: JSON.stringify({ source, options }), headers: { 'Content-Type': 'application/json' } };
  }
  const form = new FormData();
  if (sourceKind() === 'pairs') {
    appendPairs(form);
  } else {
    form.append('left', $('left').files[0]);
    form.append('right', $('right').files[0]);
    const calibration = $('calibration').files[0];
    if (calibration) form.append('calibration', calibration);
  }
  for (const [key, value] of Object.entries(options)) {
    if (Array.isArray(value)) value.forEach((v) => form.append(key, v));
    else form.append(key, String(value));
  }
  return { body: form, headers: {} };
}

/** Check and send the request; onCreated(job) gets the accepted job. */
async function submit(event, onCreated) {
  event.preventDefault();
  const button = $('submit');
  if (button.disabled) return;
  button.disabled = true;
  button.textContent = 'Checking…';
  try {
    if (!limits) throw new ApiError(0, 'limits_unavailable', 'the service did not say what it accepts; reload the page');
    if (!(await validateForm())) return;
    button.textContent = 'Uploading…';
    const { body, headers } = requestBody();
    const res = await api('/v1/jobs', { method: 'POST', body, headers });
    onCreated(await res.json());
  } catch (err) {
    if (err instanceof ApiError) showFormError(err);
    else showFormError(new ApiError(0, 'client_error', err.message));
  } finally {
    button.disabled = false;
    button.textContent = 'Make my model';
  }
}

function showSourceFields() {
  const kind = sourceKind();
  const rover = kind === 'rover';
  $('upload-fields').hidden = kind !== 'upload';
  $('pairs-fields').hidden = kind !== 'pairs';
  $('rover-fields').hidden = !rover;
  $('sol').required = rover;
}

/** Wire the form: source switch and submit. */
export function initForm({ onCreated }) {
  $('job-form').addEventListener('submit', (event) => submit(event, onCreated));
  for (const radio of document.querySelectorAll('input[name="source"]')) radio.addEventListener('change', showSourceFields);
  initPairs();
  showSourceFields();
}
