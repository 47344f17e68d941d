// Multi-pair requests: rows of raw pairs with their camera models, and rover clocks or "every pair
// at the rover's position".  The cap (max_pairs_per_job) comes from GET /v1/limits.
import { $ } from './dom.js';

const EYES = [
  ['left', 'Left image', 'image'], ['right', 'Right image', 'image'],
  ['left_model', 'Left camera model', 'model'], ['right_model', 'Right camera model', 'model'],
];
const MODEL_ACCEPT = '.json,.lbl,.LBL,application/json,text/plain';

let maxPairs = Infinity; // until /v1/limits says
let imageAccept = '';

function rowCount() {
  return $('pair-rows').children.length;
}

function addRow() {
  const index = rowCount();
  if (index >= maxPairs) return;
  const li = document.createElement('li');
  li.className = 'pair-row';
  li.dataset.pair = String(index);
  for (const [field, label, kind] of EYES) {
    const id = `pair${index}-${field}`;
    const wrap = document.createElement('div');
    wrap.className = 'field';
    const l = document.createElement('label');
    l.htmlFor = id;
    l.textContent = `Pair ${index + 1}: ${label.toLowerCase()}`;
    const input = document.createElement('input');
    input.type = 'file';
    input.id = id;
    input.dataset.field = field;
    input.accept = kind === 'image' ? imageAccept : MODEL_ACCEPT;
    wrap.append(l, input);
    li.append(wrap);
  }
  $('pair-rows').append(li);
  updateButtons();
}

function updateButtons() {
  $('add-pair').disabled = rowCount() >= maxPairs;
  $('remove-pair').disabled = rowCount() <= 2;
}

/** Set the pair rows up from the limits document (the cap and the image kinds). */
export function applyPairLimits(doc) {
  maxPairs = doc.pairs?.max_pairs_per_job ?? maxPairs;
  imageAccept = Object.values(doc.upload.image_media_types).join(',');
  $('pairs-hint').textContent += ` Up to ${maxPairs} pairs.`;
  $('sclks-hint').textContent = `One clock per pair, separated by commas or spaces; at most ${maxPairs}.`;
  for (const input of document.querySelectorAll('#pair-rows input[data-field="left"], #pair-rows input[data-field="right"]')) {
    input.accept = imageAccept;
  }
}

/** Wire the pair rows (two to start with) and the rover pair choice. */
export function initPairs() {
  addRow();
  addRow();
  $('add-pair').addEventListener('click', addRow);
  $('remove-pair').addEventListener('click', () => {
    if (rowCount() > 2) $('pair-rows').lastElementChild.remove();
    updateButtons();
  });
  $('rover-pairs').addEventListener('change', showRoverChoice);
  showRoverChoice();
}

function showRoverChoice() {
  const mode = $('rover-pairs').value;
  $('sclks-field').hidden = mode !== 'several';
  $('sclk-field').hidden = mode === 'several';
  $('sclk-hint').textContent = mode === 'all'
    ? 'Optional: a clock whose pair fixes the rover position (needed when the rover drove that sol).'
    : 'Shared by both eyes; digits, optional decimals.';
}

/** The rover clocks the "several" choice names, split on commas and spaces. */
export function roverClocks() {
  return $('sclks').value.split(/[\s,;]+/).filter(Boolean);
}

/** Check the rover pair choice; returns {field: message}. */
export function checkRoverPairs(pattern) {
  const errors = {};
  const mode = $('rover-pairs').value;
  const sclk = $('sclk').value.trim();
  if (mode === 'several') {
    const clocks = roverClocks();
    if (clocks.length < 2) errors.sclks = 'Name at least two clocks (or choose one pair).';
    else if (clocks.length > maxPairs) errors.sclks = `${clocks.length} clocks; this service fuses at most ${maxPairs}.`;
    else if (new Set(clocks).size !== clocks.length) errors.sclks = 'A clock is named twice.';
    else if (!clocks.every((c) => pattern.test(c))) errors.sclks = 'Digits, optionally with up to 6 decimals.';
  } else if (mode === 'one' && !sclk) {
    errors.sclk = 'Enter the spacecraft clock.';
  } else if (sclk && !pattern.test(sclk)) {
    errors.sclk = 'Digits, optionally with up to 6 decimals.';
  }
  return errors;
}

/** The rover request's source object for the pair choice. */
export function roverSource(base) {
  const mode = $('rover-pairs').value;
  const sclk = $('sclk').value.trim();
  if (mode === 'several') return { ...base, sclks: roverClocks() };
  if (mode === 'all') return { ...base, all_at_position: true, ...(sclk ? { sclk } : {}) };
  return { ...base, sclk };
}

/** Check every pair row has its four files; returns a message or null. */
export function checkPairRows() {
  for (const row of $('pair-rows').children) {
    const missing = [...row.querySelectorAll('input[type="file"]')].filter((i) => !i.files[0]);
    if (missing.length) {
      const n = Number(row.dataset.pair) + 1;
      return `Pair ${n} needs ${missing.map((i) => i.labels[0].textContent.replace(/^Pair \d+: /, '')).join(', ')}.`;
    }
  }
  return null;
}

/** Append every pair's files to a multipart form, in order (repeated fields). */
export function appendPairs(form) {
  for (const row of $('pair-rows').children) {
    for (const [field] of EYES) form.append(field, row.querySelector(`input[data-field="${field}"]`).files[0]);
  }
}
