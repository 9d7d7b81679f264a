// The labconsole dashboard: controls, live scopes and trials, built from what the server
// says (GET /api/rig, the WebSocket hello) rather than from per-rig code.
//
// Sections: helpers · operator token · status · strategy and gains · trajectories · run ·
// live scopes · trials · boot.

import { api, auth, checkToken, onAuthorized, onUnauthorized, trajectoryPath, Telemetry } from './api.js';
import { Ring, Scope, Placeholder, XYPlot, StaticPlot, decimate, fmt } from './scope.js';

// ---------------------------------------------------------------------------------------
// Helpers

/** The element with `data-testid="id"`. */
const $ = (id, root = document) => root.querySelector(`[data-testid="${id}"]`);

function h(tag, attrs = {}, ...children) {
  const e = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs)) {
    if (v == null || v === false) continue;
    if (k === 'class') e.className = v;
    else if (k === 'testid') e.dataset.testid = v;
    else if (k === 'text') e.textContent = v;
    else if (k.startsWith('on')) e.addEventListener(k.slice(2), v);
    else if (k === 'dataset') Object.assign(e.dataset, v);
    else e.setAttribute(k, v === true ? '' : v);
  }
  for (const c of children) if (c != null) e.append(c);
  return e;
}

const PALETTE = ['#4ea1ff', '#ff9f43', '#2ed573', '#e056fd', '#ffd32a', '#ff6b81', '#7bed9f'];
const DESIRED = '#9aa4b2';

/** The text for a failed request; 401 says what to do about it. */
function errorText(e) {
  if (e && e.status === 401) {
    return auth.token
      ? `Not authorised: the server refused the operator token (${e.message})`
      : `Not authorised: enter the operator token first (${e.message})`;
  }
  return (e && e.message) || String(e);
}

/** An inline message under a control: '' clears it; kind is 'error', 'ok' or 'info'. */
function setMsg(id, text, kind = 'error') {
  const el = typeof id === 'string' ? $(id) : id;
  if (!el) return;
  el.textContent = text || '';
  el.dataset.kind = text ? kind : '';
}

let messageTimer = null;
/** The banner under the top bar (401s, network errors, run events). */
function banner(text, kind = 'error') {
  const el = $('message');
  el.textContent = text;
  el.dataset.kind = kind;
  el.hidden = !text;
  clearTimeout(messageTimer);
  if (text && kind !== 'error') messageTimer = setTimeout(() => (el.hidden = true), 6000);
}

/** Everything the dashboard knows about the server. */
const S = {
  rig: null, // GET /api/rig
  hello: null, // WebSocket hello
  status: null, // GET /api/status or the last status frame
  statusAt: 0,
  gains: null, // GET /api/gains
  trajectories: [],
  authRequired: true, // read-only without a token unless the server says none is needed
  canMutate: false,
  tokenRefused: false, // the server answered 401 to the token in use
  stateEvents: 0, // state/fault frames seen: a reply older than the newest of them is stale
};

// ---------------------------------------------------------------------------------------
// Operator token and read-only mode

function refreshAuth() {
  const token = auth.token;
  S.canMutate = !!token || !S.authRequired;
  $('readonly-notice').hidden = S.canMutate;
  const badge = $('auth-status');
  if (token && S.tokenRefused) {
    badge.textContent = 'token refused';
    badge.dataset.kind = 'refused';
  } else {
    badge.textContent = token ? 'operator' : S.authRequired ? 'read-only' : 'open: no token needed';
    badge.dataset.kind = token ? 'operator' : 'readonly';
  }
  $('token-clear').disabled = !token;
  applyEnabled();
}

/** Enables each `data-mutating` control from the token and the rig's state. */
function applyEnabled() {
  const st = S.status && S.status.state;
  const allowed = {
    'run-start': !st || st === 'idle',
    'run-pause': st === 'running',
    'run-resume': st === 'paused',
    'run-stop': st === 'running' || st === 'paused',
  };
  for (const el of document.querySelectorAll('[data-mutating]')) {
    const id = el.dataset.testid;
    let ok = S.canMutate && (allowed[id] ?? true);
    if (id === 'trajectory-delete') ok = ok && isUploaded($('trajectory').value);
    el.disabled = !ok;
  }
  $('estop').disabled = false; // open to everyone, always
}

/** Clears the messages an earlier refused token left (a good token makes them stale). */
function clearAuthMessages() {
  banner('');
  const run = $('run-msg');
  if (/^Not authorised/.test(run.textContent)) setMsg('run-msg', '');
}

$('token-form').addEventListener('submit', async (ev) => {
  ev.preventDefault();
  const input = $('token-input');
  const token = input.value.trim();
  if (!token) {
    setMsg('token-msg', 'Enter a token, or use Forget to go read-only.');
    return;
  }
  // Checked on entry, so that a wrong token is said wrong now, not when an action fails.
  let good;
  try {
    good = await checkToken(token);
  } catch (e) {
    setMsg('token-msg', `Not kept: ${errorText(e)}`);
    return;
  }
  if (!good) {
    setMsg('token-msg', 'Wrong token: the server refused it (401). Nothing was kept.');
    return;
  }
  auth.set(token);
  S.tokenRefused = false;
  input.value = '';
  setMsg('token-msg', 'Token accepted by the server; kept for this tab only (sessionStorage).', 'ok');
  clearAuthMessages();
  refreshAuth();
});

$('token-clear').addEventListener('click', () => {
  auth.set('');
  S.tokenRefused = false;
  setMsg('token-msg', 'Token forgotten: read-only.', 'info');
  refreshAuth();
});

onUnauthorized((e) => {
  S.tokenRefused = !!auth.token;
  refreshAuth();
  setMsg('token-msg', auth.token ? 'The server refused this token (401).' : 'A token is needed (401).');
  banner(errorText(e));
});

onAuthorized(() => {
  if (!S.tokenRefused) return;
  S.tokenRefused = false;
  setMsg('token-msg', '');
  clearAuthMessages();
  refreshAuth();
});

/** A token kept from earlier in this tab is checked again when the page loads. */
async function recheckToken() {
  const token = auth.token;
  if (!token) return;
  try {
    S.tokenRefused = !(await checkToken(token));
  } catch {
    return; // the server cannot say now; the first action will
  }
  if (S.tokenRefused) setMsg('token-msg', 'The server refused the kept token (401): enter it again.');
  refreshAuth();
}

// ---------------------------------------------------------------------------------------
// Status: state, fault, run, loop statistics

let lastOverruns = null;

/**
 * Shows a status document (or part of one). With `mark` (S.stateEvents when the request was
 * sent), a reply overtaken by a state event keeps that event's state and fault.
 */
function renderStatus(s, mark) {
  if (mark != null && mark !== S.stateEvents) {
    s = { ...s };
    delete s.state;
    delete s.fault;
  }
  // Just after our own switch, a status read before the switch took effect is stale.
  if (strategyHold && s.strategy && s.strategy !== strategyHold.name) {
    if (performance.now() < strategyHold.until) s = { ...s, strategy: strategyHold.name };
    else strategyHold = null;
  }
  S.status = { ...(S.status || {}), ...s };
  S.statusAt = performance.now();
  const st = S.status;
  if (st.auth_required === false || (st.auth && st.auth.required === false)) S.authRequired = false;
  const stateEl = $('state');
  stateEl.textContent = st.state || 'unknown';
  stateEl.dataset.state = st.state || 'unknown';
  document.body.dataset.state = st.state || 'unknown';
  const fault = $('fault');
  fault.hidden = !st.fault;
  fault.textContent = st.fault || '';
  if (st.rig) $('rig').textContent = st.rig;
  if (st.plant) $('plant').textContent = st.plant;
  if (st.strategy) showStrategy(st.strategy);
  const active = st.state === 'running' || st.state === 'paused';
  const run = $('run-info');
  if (active) {
    run.textContent = `run ${st.run_id ?? '?'} · ${st.trajectory ?? ''} · ${Number(st.t_s ?? 0).toFixed(1)} s`;
  } else {
    run.textContent = st.trajectory ? `last: ${st.trajectory}` : 'no run';
  }
  $('run-progress').value = Number.isFinite(st.progress) ? st.progress : 0;
  const loop = st.loop;
  if (loop) {
    const p = (o, k) => (o && Number.isFinite(o[k]) ? o[k].toFixed(1) : '–');
    $('loop-rate').textContent = loop.rate_hz ?? '–';
    $('loop-ticks').textContent = loop.ticks ?? '–';
    for (const k of ['p50', 'p99', 'max']) {
      $(`loop-period-${k}`).textContent = p(loop.period_us, k);
      $(`loop-exec-${k}`).textContent = p(loop.exec_us, k);
    }
    const ov = $('loop-overruns');
    ov.textContent = loop.overruns ?? '–';
    ov.dataset.kind = lastOverruns != null && loop.overruns > lastOverruns ? 'error' : '';
    lastOverruns = loop.overruns;
  }
  refreshAuth();
}

async function loadStatus() {
  const mark = S.stateEvents;
  try {
    renderStatus(await api('GET', '/api/status'), mark);
  } catch (e) {
    if (e.status === 0) banner(errorText(e));
  }
}

// ---------------------------------------------------------------------------------------
// Strategy and gains

let strategyPending = false;
/** {name, until}: the strategy we just switched to, until the server confirms it. */
let strategyHold = null;

function fillStrategies(list) {
  const sel = $('strategy');
  const cur = (S.status && S.status.strategy) || sel.value;
  sel.replaceChildren(...list.map((s) => h('option', { value: s, text: s })));
  if (list.includes(cur)) sel.value = cur;
  // Trial form: one checkbox per strategy, all checked.
  const box = $('trial-strategies');
  const checked = new Set([...box.querySelectorAll('input:checked')].map((i) => i.value));
  const first = !box.children.length;
  box.replaceChildren(
    ...list.map((s) =>
      h(
        'label',
        { class: 'check' },
        h('input', { type: 'checkbox', value: s, testid: `trial-strategy-${s}`, checked: first || checked.has(s) }),
        s,
      ),
    ),
  );
}

/** The server's active strategy: badge, select (unless a change is in flight), gain tags. */
function showStrategy(name) {
  $('status-strategy').textContent = name;
  if (!strategyPending) $('strategy').value = name;
  for (const g of document.querySelectorAll('.gain-group')) g.dataset.active = String(g.dataset.strategy === name);
}

$('strategy').addEventListener('change', async (ev) => {
  const name = ev.target.value;
  strategyPending = true;
  setMsg('strategy-msg', `switching to ${name}…`, 'info');
  try {
    const doc = await api('PUT', '/api/strategy', { strategy: name });
    strategyPending = false;
    strategyHold = { name: doc.strategy, until: performance.now() + 1500 };
    renderStatus({ strategy: doc.strategy });
    setMsg('strategy-msg', '');
  } catch (e) {
    strategyPending = false;
    setMsg('strategy-msg', errorText(e));
    if (S.status && S.status.strategy) showStrategy(S.status.strategy);
  }
});

/** Builds (or refreshes) the gain inputs: one fieldset per strategy, one input per gain. */
function renderGains(doc) {
  S.gains = doc;
  const box = $('gains');
  const order = (S.rig && S.rig.strategies) || Object.keys(doc.gains);
  const names = order.filter((s) => doc.gains[s]);
  const shape = names.map((s) => `${s}:${Object.keys(doc.gains[s]).join(',')}`).join(';');
  if (box.dataset.shape !== shape) {
    box.dataset.shape = shape;
    box.replaceChildren(...names.map((s) => gainGroup(s, doc)));
  }
  for (const s of names) {
    for (const [name, v] of Object.entries(doc.gains[s])) {
      const input = $(`gain-${s}-${name}`);
      if (!input) continue;
      input.dataset.active = String(v);
      const activeEl = input.parentElement.querySelector('.gain-active');
      activeEl.textContent = `= ${v}`;
      // Leave alone what the user is typing and a refused value they may want to fix.
      if (document.activeElement !== input && input.getAttribute('aria-invalid') !== 'true') input.value = String(v);
    }
  }
  if (doc.active) renderStatus({ strategy: doc.active });
  else if (S.status && S.status.strategy) showStrategy(S.status.strategy);
  applyEnabled();
}

function gainGroup(strategy, doc) {
  const schema = (doc.schema && doc.schema[strategy]) || {};
  const fs = h('fieldset', { class: 'gain-group', dataset: { strategy } }, h('legend', {}, strategy, h('span', { class: 'active-tag', text: 'active' })));
  for (const name of gainOrder(Object.keys(doc.gains[strategy]))) {
    const sc = schema[name] || {};
    const id = `gain-${strategy}-${name}`;
    const range = Number.isFinite(sc.min) || Number.isFinite(sc.max) ? `${sc.min ?? '−∞'} … ${sc.max ?? '∞'}` : '';
    const input = h('input', {
      id,
      type: 'text',
      inputmode: 'decimal',
      spellcheck: 'false',
      autocomplete: 'off',
      testid: id,
      'data-mutating': true,
      dataset: { strategy, name },
      title: sc.doc || name,
    });
    input.addEventListener('input', () => delete input.dataset.submitted);
    input.addEventListener('keydown', (ev) => {
      if (ev.key === 'Enter') submitGain(input);
      if (ev.key === 'Escape') {
        input.value = input.dataset.active ?? '';
        input.removeAttribute('aria-invalid');
        setMsg(`gain-msg-${strategy}-${name}`, '');
      }
    });
    input.addEventListener('change', () => submitGain(input));
    fs.append(
      h(
        'div',
        { class: 'gain' },
        h('label', { for: id, title: sc.doc || '' }, name, h('small', { text: sc.unit && sc.unit !== '1' ? ` ${sc.unit}` : '' })),
        input,
        h('small', { class: 'gain-range', text: range }),
        h('small', { class: 'gain-active' }),
        h('div', { class: 'msg gain-msg', testid: `gain-msg-${strategy}-${name}`, role: 'alert' }),
      ),
    );
  }
  return fs;
}

/** Gains in a reading order: inner loop (kp, kd) first, filter settings last. */
function gainOrder(names) {
  const rank = (n) => (n === 'kp' ? 0 : n === 'kd' ? 1 : n.startsWith('deriv') ? 9 : 5);
  return [...names].sort((a, b) => rank(a) - rank(b) || a.localeCompare(b));
}

/** PUTs one gain; a refusal shows the server's sentence under the input. */
async function submitGain(input) {
  const { strategy, name } = input.dataset;
  const text = input.value.trim();
  if (input.dataset.submitted === text) return; // Enter then blur: once
  input.dataset.submitted = text;
  const msgId = `gain-msg-${strategy}-${name}`;
  const v = Number(text);
  if (text === '' || !Number.isFinite(v)) {
    input.setAttribute('aria-invalid', 'true');
    setMsg(msgId, `${name}: enter a number.`);
    return;
  }
  input.classList.add('pending');
  try {
    const doc = await api('PUT', '/api/gains', { [strategy]: { [name]: v } });
    input.removeAttribute('aria-invalid');
    setMsg(msgId, 'applied', 'ok');
    setTimeout(() => {
      const m = $(msgId);
      if (m && m.dataset.kind === 'ok') setMsg(msgId, '');
    }, 2500);
    renderGains(doc);
  } catch (e) {
    input.setAttribute('aria-invalid', 'true');
    setMsg(msgId, errorText(e));
  } finally {
    input.classList.remove('pending');
  }
}

async function loadGains() {
  try {
    renderGains(await api('GET', '/api/gains'));
  } catch (e) {
    setMsg('strategy-msg', `Gains: ${errorText(e)}`);
  }
}

// ---------------------------------------------------------------------------------------
// Trajectories: list, parameters, preview, upload

const DEFAULT_TRAJECTORY = { mapaman: 'bicycle8', rrr3: 'circle' };

function isUploaded(name) {
  const t = S.trajectories.find((x) => x.name === name);
  return !!t && !t.builtin;
}

/** `name` with `key=value,...` parameters: the trajectory spec string the API accepts. */
function specOf(name, params) {
  const p = (params || '').trim().replace(/^:/, '');
  if (!p) return name;
  return name.includes(':') ? `${name},${p}` : `${name}:${p}`;
}

function fillTrajectorySelect(sel, prefer) {
  const cur = prefer || sel.value;
  const built = S.trajectories.filter((t) => t.builtin);
  const up = S.trajectories.filter((t) => !t.builtin);
  const opt = (t) => h('option', { value: t.name, text: Number.isFinite(t.duration_s) ? `${t.name} · ${t.duration_s.toFixed(0)} s` : t.name, title: t.description || '' });
  const groups = [];
  if (built.length) groups.push(h('optgroup', { label: 'built in' }, ...built.map(opt)));
  if (up.length) groups.push(h('optgroup', { label: 'uploaded' }, ...up.map(opt)));
  sel.replaceChildren(...groups);
  const names = S.trajectories.map((t) => t.name);
  const rig = (S.rig && S.rig.rig) || (S.status && S.status.rig);
  const dflt = names.find((n) => n === DEFAULT_TRAJECTORY[rig]) || names.find((n) => n.startsWith(`${DEFAULT_TRAJECTORY[rig]}:`));
  if (names.includes(cur)) sel.value = cur;
  else if (dflt) sel.value = dflt;
}

async function loadTrajectories(prefer) {
  try {
    const doc = await api('GET', '/api/trajectories');
    S.trajectories = doc.trajectories || [];
    fillTrajectorySelect($('trajectory'), prefer);
    fillTrajectorySelect($('trial-trajectory'), prefer);
    applyEnabled();
    schedulePreview();
  } catch (e) {
    setMsg('trajectory-msg', `Trajectories: ${errorText(e)}`);
  }
}

let previewTimer = null;
let previewPlot = null;
let previewSeq = 0;

function schedulePreview() {
  clearTimeout(previewTimer);
  previewTimer = setTimeout(updatePreview, 300);
}

/** Fetches the selected trajectory (with its parameters) and plots its preview. */
async function updatePreview() {
  const name = $('trajectory').value;
  if (!name) return;
  const spec = specOf(name, $('trajectory-params').value);
  const seq = ++previewSeq;
  let doc;
  try {
    doc = await api('GET', trajectoryPath(spec));
  } catch (e) {
    if (seq !== previewSeq) return;
    setMsg('trajectory-msg', errorText(e));
    $('trajectory-info').textContent = '';
    return;
  }
  if (seq !== previewSeq) return;
  setMsg('trajectory-msg', '');
  const meta = S.trajectories.find((t) => t.name === name) || {};
  $('trajectory-info').textContent = [
    Number.isFinite(doc.duration_s) ? `${doc.duration_s.toFixed(1)} s` : null,
    doc.builtin === false || meta.builtin === false ? 'uploaded' : 'built in',
    meta.description || doc.description || null,
  ]
    .filter(Boolean)
    .join(' · ');
  const pv = doc.preview || {};
  const axes = axisList().filter((a) => Array.isArray(pv[a.name]));
  const extra = Object.keys(pv).filter((k) => k !== 't_s' && Array.isArray(pv[k]) && !axes.some((a) => a.name === k));
  const all = [...axes, ...extra.map((n) => ({ name: n, unit: n.split('_').pop() }))];
  const scales = [...new Set(all.map((a) => a.unit))];
  const shape = all.map((a) => a.name).join(',');
  const box = $('trajectory-preview');
  if (!previewPlot || previewPlot.shape !== shape) {
    if (previewPlot) previewPlot.destroy();
    previewPlot = new StaticPlot(box, {
      series: all.map((a, i) => ({ label: a.name, color: PALETTE[i % PALETTE.length], scale: a.unit })),
      scales,
      height: 120,
      live: false,
      testid: 'trajectory-preview-plot',
    });
    previewPlot.shape = shape;
  }
  previewPlot.set(pv.t_s || [], all.map((a) => pv[a.name]));
}

$('trajectory').addEventListener('change', () => {
  applyEnabled();
  schedulePreview();
});
$('trajectory-params').addEventListener('input', schedulePreview);

$('trajectory-file').addEventListener('change', (ev) => {
  const f = ev.target.files[0];
  if (f && !$('trajectory-name').value) {
    $('trajectory-name').value = f.name.replace(/\.[^.]*$/, '').replace(/[^A-Za-z0-9_-]+/g, '_').slice(0, 40);
  }
});

$('trajectory-upload').addEventListener('click', async () => {
  const f = $('trajectory-file').files[0];
  const name = $('trajectory-name').value.trim();
  if (!f) return setMsg('upload-msg', 'Choose a CSV file first.');
  if (!name) return setMsg('upload-msg', 'Give the trajectory a name.');
  setMsg('upload-msg', 'checking against the workspace…', 'info');
  try {
    const csv = await f.text();
    const doc = await api('POST', '/api/trajectories', { name, csv });
    $('trajectory-params').value = '';
    await loadTrajectories(doc.name);
    setMsg('upload-msg', `Uploaded ${doc.name}${Number.isFinite(doc.duration_s) ? ` (${doc.duration_s.toFixed(1)} s)` : ''}.`, 'ok');
  } catch (e) {
    setMsg('upload-msg', errorText(e));
  }
});

$('trajectory-delete').addEventListener('click', async () => {
  const name = $('trajectory').value;
  try {
    await api('DELETE', trajectoryPath(name));
    await loadTrajectories();
    setMsg('upload-msg', `Deleted ${name}.`, 'ok');
  } catch (e) {
    setMsg('upload-msg', errorText(e));
  }
});

// ---------------------------------------------------------------------------------------
// Run controls and e-stop

/**
 * A POST that answers with the status document. The command acts on the next control tick,
 * so the reply may still show the state before it: a state event or a status read shortly
 * after has the last word.
 */
async function command(path, body, msgId = 'run-msg') {
  const mark = S.stateEvents;
  try {
    const doc = await api('POST', path, body);
    if (doc && doc.state) renderStatus(doc, mark);
    setTimeout(loadStatus, 250);
    setMsg(msgId, '');
    return doc;
  } catch (e) {
    setMsg(msgId, errorText(e));
    loadStatus();
    return null;
  }
}

$('run-start').addEventListener('click', async () => {
  const spec = specOf($('trajectory').value, $('trajectory-params').value);
  if (!spec) return setMsg('run-msg', 'Choose a trajectory first.');
  const doc = await command('/api/run', { trajectory: spec });
  if (doc && doc.run_id != null) setMsg('run-msg', `run ${doc.run_id} started: ${spec}`, 'ok');
});
$('run-stop').addEventListener('click', () => command('/api/run/stop'));
$('run-pause').addEventListener('click', () => command('/api/run/pause'));
$('run-resume').addEventListener('click', () => command('/api/run/resume'));
$('reset').addEventListener('click', () => command('/api/reset'));

$('estop').addEventListener('click', async () => {
  const mark = S.stateEvents;
  try {
    renderStatus(await api('POST', '/api/estop'), mark);
    setTimeout(loadStatus, 250);
    banner('E-STOP latched. Reset to clear it.', 'warn');
  } catch (e) {
    banner(`E-STOP REQUEST FAILED: ${errorText(e)}`);
  }
});

// ---------------------------------------------------------------------------------------
// Live scopes

/** How the error sources name their measured channels (`roll_fb_deg`, `x_tab_mm`, ...). */
const SOURCE_SUFFIX = { computed: ['fb', 'computed', 'fk'], imu: ['imu'], tablet: ['tab', 'tablet'], truth: ['true', 'truth'] };
const SOURCE_ORDER = ['computed', 'imu', 'tablet', 'truth'];

/** The rig's task axes [{name, unit}] from /api/rig, else from the hello. */
function axisList() {
  const raw = (S.rig && S.rig.axes) || (S.hello && S.hello.axes) || [];
  return raw.map((a) => (typeof a === 'string' ? { name: a, unit: a.split('_').pop() } : a));
}

/**
 * For each task axis, its desired channel and its measured channel per error source, found
 * by name in `channels` (a Set): `roll_deg` → `roll_d_deg`, `roll_fb_deg`, `roll_imu_deg`, ...
 */
function mapChannels(channels) {
  const rigSources = S.rig && S.rig.sources ? Object.keys(S.rig.sources) : [];
  const sources = [...new Set([...SOURCE_ORDER, ...rigSources])];
  const axes = axisList().map((a) => {
    const unit = a.unit || a.name.split('_').pop();
    const base = a.name.endsWith(`_${unit}`) ? a.name.slice(0, -unit.length - 1) : a.name;
    const d = `${base}_d_${unit}`;
    const measured = {};
    for (const src of sources) {
      for (const suf of SOURCE_SUFFIX[src] || [src]) {
        const ch = `${base}_${suf}_${unit}`;
        if (channels.has(ch)) {
          measured[src] = ch;
          break;
        }
      }
    }
    return { name: a.name, base, unit, d: channels.has(d) ? d : null, measured };
  });
  const present = sources.filter((s) => axes.some((a) => a.measured[s]));
  return { axes, sources: present };
}

/**
 * The error channels computed at ingest: `err:<source>:<axis>` = desired − measured, and
 * for a planar rig `err:<source>:path_mm`, the Euclidean position error (3-RRR Table 1).
 */
function derivedChannels(map) {
  const out = [];
  for (const src of map.sources) {
    for (const a of map.axes) {
      if (a.d && a.measured[src]) out.push({ key: `err:${src}:${a.name}`, d: a.d, m: a.measured[src] });
    }
    const ex = `err:${src}:x_mm`;
    const ey = `err:${src}:y_mm`;
    if (out.some((o) => o.key === ex) && out.some((o) => o.key === ey)) out.push({ key: `err:${src}:path_mm`, path: [ex, ey] });
  }
  return out;
}

const scope = {
  ring: null,
  channelKey: '', // the hello's channel list, to know when to rebuild
  map: null,
  derived: [],
  source: null,
  windowS: 10,
  paused: false,
  pausedAt: null,
  frozen: null, // {ring, t0, t1, label}: a snapshot of every channel, drawn under the live plots
  charts: { tracking: [], error: [], joints: [], volts: [], xy: null },
  rateHz: null, // samples per second per channel of the subscription
  all: [],
  dirty: false,
  lastDraw: 0,
  drawMs: 0,
  frames: 0,
  seq: null,
  batches: 0,
  samples: 0,
  lagged: 0,
  missing: 0,
};

function chartsReady() {
  return S.hello && (S.rig || S.hello.axes);
}

/** (Re)builds every live chart for the hello's channels, the rig's axes and the source. */
function buildScopes() {
  if (!chartsReady()) return;
  const names = (S.hello.channels || []).map((c) => (typeof c === 'string' ? c : c.name));
  const units = Object.fromEntries((S.hello.channels || []).map((c) => (typeof c === 'string' ? [c, ''] : [c.name, c.unit])));
  const channels = new Set(names);
  const key = names.join(',');
  const rate = S.hello.rate_hz || (S.rig && S.rig.rate_hz) || 1000;
  if (!scope.ring || scope.channelKey !== key) {
    scope.ring = new Ring(Math.min(1 << 18, Math.ceil(rate * 62)));
    scope.channelKey = key;
    scope.seq = null;
  }
  scope.map = mapChannels(channels);
  scope.derived = derivedChannels(scope.map);

  // Error-source select: the sources that have channels.
  const srcSel = $('error-source');
  if (!scope.map.sources.includes(scope.source)) scope.source = scope.map.sources[0] || null;
  srcSel.replaceChildren(...scope.map.sources.map((s) => h('option', { value: s, text: sourceLabel(s) })));
  if (scope.source) srcSel.value = scope.source;

  for (const c of scope.all) {
    visibility.unobserve(c.root);
    c.destroy();
  }
  scope.all = [];
  const src = scope.source;
  const tr = $('plot-tracking');
  const er = $('plot-error');
  const charts = { tracking: [], error: [], joints: [], volts: [], xy: null };

  scope.map.axes.forEach((a, i) => {
    const color = PALETTE[i % PALETTE.length];
    const series = [];
    if (a.d) series.push({ key: a.d, label: 'desired', color: DESIRED, dash: [6, 3] });
    if (a.measured[src]) series.push({ key: a.measured[src], label: src, color });
    const t = new Scope(tr, { title: `${a.base} (${a.unit})`, series, testid: `plot-tracking-${a.name}` });
    if (!a.measured[src]) t.setNote(`no ${src} measurement of ${a.base}`);
    charts.tracking.push(t);
    const ek = `err:${src}:${a.name}`;
    const has = scope.derived.some((d) => d.key === ek);
    const title = `${a.base} error (${a.unit})`;
    const testid = `plot-error-${a.name}`;
    charts.error.push(
      has
        ? new Scope(er, { title, series: [{ key: ek, label: `${src} error`, color }], testid })
        : new Placeholder(er, { title, note: `no ${src} measurement of ${a.base}: choose another error source`, testid }),
    );
  });
  const pk = `err:${src}:path_mm`;
  if (scope.derived.some((d) => d.key === pk)) {
    charts.error.push(new Scope(er, { title: 'path error (mm)', series: [{ key: pk, label: `${src} |e|`, color: PALETTE[4] }], testid: 'plot-error-path_mm' }));
  }

  // XY path: planar rigs (x_mm and y_mm axes).
  const ax = scope.map.axes.find((a) => a.name === 'x_mm');
  const ay = scope.map.axes.find((a) => a.name === 'y_mm');
  const xyWrap = $('plot-xy-wrap');
  xyWrap.hidden = !(ax && ay && ax.d && ay.d);
  if (!xyWrap.hidden) {
    const pairs = [{ x: ax.d, y: ay.d, label: 'desired', color: DESIRED }];
    if (ax.measured[src] && ay.measured[src]) pairs.push({ x: ax.measured[src], y: ay.measured[src], label: src, color: PALETTE[0] });
    charts.xy = new XYPlot($('plot-xy-box'), { title: 'x–y (mm), equal scale', pairs, testid: 'plot-xy' });
  }

  // Joint space: one chart per joint (desired θ_d, corrected command, motor, rocker), then
  // the drive voltages.
  const joints = new Map();
  for (const n of names) {
    const m = /^j(\d+)_(.+)$/.exec(n);
    if (!m) continue;
    if (!joints.has(m[1])) joints.set(m[1], []);
    joints.get(m[1]).push({ name: n, kind: m[2] });
  }
  const JOINT_STYLE = {
    d_deg: { label: 'θ_d desired', color: DESIRED, dash: [6, 3] },
    cmd_deg: { label: 'command', color: PALETTE[1] },
    motor_deg: { label: 'motor', color: PALETTE[0] },
    rocker_deg: { label: 'rocker', color: PALETTE[2] },
  };
  const jbox = $('plot-joints');
  for (const [j, list] of joints) {
    const series = list.map((c, k) => ({ key: c.name, ...(JOINT_STYLE[c.kind] || { label: c.kind, color: PALETTE[(k + 3) % PALETTE.length] }) }));
    charts.joints.push(new Scope(jbox, { title: `joint ${j} (${units[list[0].name] || 'deg'})`, series, height: 130, testid: `plot-joint-${j}` }));
  }
  const volts = names.filter((n) => /^u\d+_v$/.test(n));
  if (volts.length) {
    charts.volts.push(
      new Scope($('plot-volts'), { title: 'drive voltage (V)', series: volts.map((n, k) => ({ key: n, label: n, color: PALETTE[k % PALETTE.length] })), height: 130, testid: 'plot-voltage' }),
    );
  }

  scope.charts = charts;
  scope.all = [...charts.tracking, ...charts.error, ...(charts.xy ? [charts.xy] : []), ...charts.volts, ...charts.joints];
  subscribeShown();
  for (const c of scope.all) visibility.observe(c.root);
  for (const c of scope.all) c.resize();
  if (scope.frozen) applyFrozen();
  redrawNow();
}

/** The channel keys a chart draws. */
function chartKeys(c) {
  if (c.series) return c.series.map((x) => x.key);
  if (c.pairs) return c.pairs.flatMap((p) => [p.x, p.y]);
  return [];
}

/** The telemetry channels a key needs: itself, or what a derived channel is computed from. */
function needs(key) {
  const d = scope.derived.find((x) => x.key === key);
  if (!d) return [key];
  return d.path ? d.path.flatMap(needs) : [d.d, d.m];
}

/**
 * Subscribes /ws to the channels the charts draw (the joint charts' only while their panel is
 * open) at two samples per pixel of a 10 s window 1000 px wide, half that when the joints are
 * shown too, so that the page's stream stays under 64 KiB/s (benches/load.rs measures the same
 * subscription with the joints closed).
 */
function subscribeShown() {
  const open = $('joints-panel').open;
  const shown = scope.all.filter((c) => open || !scope.charts.joints.includes(c));
  const all = new Set(scope.channelKey.split(','));
  const names = [...new Set(shown.flatMap(chartKeys).flatMap(needs))].filter((n) => all.has(n)).sort();
  if (names.length) telemetry.subscribe(names, open ? 100 : 200);
}

function sourceLabel(s) {
  return { computed: 'computed (encoders, FK)', imu: 'IMU', tablet: 'tablet', truth: 'truth (sim)' }[s] || s;
}

/** One telemetry batch into the ring, with the derived error channels. */
function ingest(m) {
  const ts = m.t_s;
  if (!scope.ring || !ts || !ts.length || ts.some((t) => t == null)) return;
  const ring = scope.ring;
  const last = ring.lastT;
  if (last != null && ts[0] < last - 0.01) {
    ring.clear(); // the server's clock restarted
  } else if (scope.seq != null && m.seq > scope.seq + 1 && last != null) {
    scope.missing += m.seq - scope.seq - 1;
    ring.push([(last + ts[0]) / 2], {}); // a NaN row: the lines break over the lost batches
  }
  scope.seq = m.seq;
  const ch = m.channels || {};
  const n = ts.length;
  for (const d of scope.derived) {
    const out = new Float64Array(n);
    if (d.path) {
      const ex = ch[d.path[0]];
      const ey = ch[d.path[1]];
      if (!ex || !ey) continue;
      for (let i = 0; i < n; i++) out[i] = Math.hypot(ex[i], ey[i]);
    } else {
      const a = ch[d.d];
      const b = ch[d.m];
      if (!a || !b) continue;
      for (let i = 0; i < n; i++) out[i] = a[i] == null || b[i] == null ? NaN : a[i] - b[i];
    }
    ch[d.key] = out;
  }
  ring.push(ts, ch);
  scope.batches++;
  scope.samples += n;
  scope.dirty = true;
}

/** The window on screen: the newest window, or the one at the moment of pausing. */
function viewWindow() {
  const t1 = scope.paused ? scope.pausedAt : scope.ring && scope.ring.lastT;
  if (t1 == null) return null;
  return [t1 - scope.windowS, t1];
}

/** Charts on screen (the others are redrawn when they scroll into view). */
const onScreen = new WeakSet();
const visibility = new IntersectionObserver((entries) => {
  for (const e of entries) {
    if (e.isIntersecting) onScreen.add(e.target);
    else onScreen.delete(e.target);
  }
  scope.dirty = true;
});

function drawAll() {
  const w = viewWindow();
  if (!w) return;
  const t = performance.now();
  for (const c of scope.all) if (onScreen.has(c.root)) c.update(scope.ring, w[0], w[1]);
  // uPlot paints in a microtask queued by each update: measure after those.
  queueMicrotask(() => {
    scope.drawMs = 0.8 * scope.drawMs + 0.2 * (performance.now() - t);
  });
  scope.frames++;
}

function redrawNow() {
  scope.dirty = false;
  drawAll();
}

/** The render loop: at most 30 fps, slower if drawing is slow, nothing if no new data. */
function frame(now) {
  requestAnimationFrame(frame);
  if (!scope.dirty || scope.paused) return;
  const interval = Math.max(1000 / 30, 2 * scope.drawMs);
  if (now - scope.lastDraw < interval) return;
  scope.lastDraw = now;
  scope.dirty = false;
  drawAll();
}
requestAnimationFrame(frame);

/** Draws the frozen snapshot under every chart. */
function applyFrozen() {
  const f = scope.frozen;
  for (const c of scope.all) c.freeze(f.ring, f.t0, f.t1, f.label);
}

$('joints-panel').addEventListener('toggle', () => {
  for (const c of scope.charts.joints) c.resize();
  subscribeShown();
  redrawNow();
});

$('scope-window').addEventListener('change', (ev) => {
  scope.windowS = Number(ev.target.value) || 10;
  redrawNow();
});

$('error-source').addEventListener('change', (ev) => {
  scope.source = ev.target.value;
  buildScopes();
});

$('scope-pause').addEventListener('click', () => {
  scope.paused = !scope.paused;
  scope.pausedAt = scope.paused && scope.ring ? scope.ring.lastT : null;
  const b = $('scope-pause');
  b.textContent = scope.paused ? 'Resume live' : 'Pause';
  b.setAttribute('aria-pressed', String(scope.paused));
  $('scope-note').textContent = scope.paused ? `paused at t = ${fmt(scope.pausedAt)} s` : '';
  if (!scope.paused) redrawNow();
});

$('freeze-trace').addEventListener('click', () => {
  const w = viewWindow();
  if (!w) return;
  // A snapshot of every channel in the window, so a later source switch can redraw it.
  const names = [...scope.ring.cols.keys()];
  const s = { x: new Float64Array(0), ys: [] };
  const n = scope.ring.copyWindow(names, w[0], w[1], s);
  const ring = new Ring(Math.max(1, n));
  const cols = {};
  names.forEach((nm, j) => (cols[nm] = s.ys[j].subarray(0, n)));
  ring.push(s.x.subarray(0, n), cols);
  const st = S.status || {};
  const when = new Date().toLocaleTimeString();
  const label = `frozen ${when} · ${st.strategy || '?'} · ${st.trajectory || 'no run'} · t ${w[0].toFixed(1)}–${w[1].toFixed(1)} s`;
  scope.frozen = { ring, t0: w[0], t1: w[1], label };
  applyFrozen();
  $('freeze-clear').disabled = false;
  $('scope-note').textContent = label;
});

$('freeze-clear').addEventListener('click', () => {
  scope.frozen = null;
  for (const c of scope.all) c.clearFrozen();
  $('freeze-clear').disabled = true;
  $('scope-note').textContent = '';
  redrawNow();
});

new ResizeObserver(() => {
  let changed = false;
  for (const c of scope.all) changed = c.resize() || changed;
  for (const p of trial.plots) p.resize();
  if (previewPlot) previewPlot.resize();
  if (changed) redrawNow();
}).observe(document.querySelector('.layout'));

// Telemetry rate, once a second.
let statBase = { t: performance.now(), batches: 0, samples: 0 };
setInterval(() => {
  const now = performance.now();
  const dt = (now - statBase.t) / 1000;
  const bps = (scope.batches - statBase.batches) / dt;
  const sps = (scope.samples - statBase.samples) / dt;
  statBase = { t: now, batches: scope.batches, samples: scope.samples };
  $('telemetry-stats').textContent =
    `${bps.toFixed(0)} batches/s · ${sps.toFixed(0)} samples/s · ${scope.drawMs.toFixed(1)} ms/draw` +
    (scope.lagged || scope.missing ? ` · lost ${scope.lagged || scope.missing} batches` : '');
}, 1000);

// ---------------------------------------------------------------------------------------
// Trials: launch, progress, results table, stored trials, samples

const trial = {
  watching: null, // id whose progress the bar shows
  watchedDone: false, // ...and it has finished
  open: null, // id shown in the results
  pollTimer: null,
  plots: [],
  samples: null, // parsed samples.csv of the open trial
  listTimer: null,
};

const FINISHED = new Set(['done', 'failed', 'aborted']);

/** `backlash_deg=1.2, dual.kpo=0.8` → {backlash_deg: 1.2, "dual.kpo": 0.8}. */
function parseOverrides(text) {
  const out = {};
  for (const part of text.split(/[,;\s]+/).filter(Boolean)) {
    const m = /^([A-Za-z0-9_.-]+)=(.+)$/.exec(part);
    if (!m) throw new Error(`Overrides: \`${part}\` is not KEY=VALUE.`);
    const v = Number(m[2]);
    if (!Number.isFinite(v)) throw new Error(`Overrides: \`${m[1]}\` needs a number, not \`${m[2]}\`.`);
    out[m[1]] = v;
  }
  return out;
}

$('trial-form').addEventListener('submit', async (ev) => {
  ev.preventDefault();
  const all = [...$('trial-strategies').querySelectorAll('input')].map((i) => i.value);
  const chosen = [...$('trial-strategies').querySelectorAll('input:checked')].map((i) => i.value);
  if (!chosen.length) return setMsg('trial-msg', 'Choose at least one strategy.');
  const req = {
    trajectory: specOf($('trial-trajectory').value, $('trial-trajectory-params').value),
    repeats: Math.max(1, Math.round(Number($('trial-repeats').value) || 1)),
    seed: Math.max(0, Math.round(Number($('trial-seed').value) || 0)),
    on: $('trial-on').value,
  };
  if (chosen.length === 1) req.strategy = chosen[0];
  else if (chosen.length < all.length) req.strategies = chosen;
  try {
    const ov = parseOverrides($('trial-overrides').value);
    if (Object.keys(ov).length) req.overrides = ov;
  } catch (e) {
    return setMsg('trial-msg', e.message);
  }
  try {
    const doc = await api('POST', '/api/trials', req);
    setMsg('trial-msg', `Trial ${doc.id} ${doc.state || 'queued'}.`, 'ok');
    watchTrial(doc.id);
    loadTrials();
  } catch (e) {
    setMsg('trial-msg', errorText(e));
  }
});

function showTrialProgress(id, state, progress) {
  if (id !== trial.watching) return;
  const p = Number.isFinite(progress) ? progress : state === 'done' ? 1 : 0;
  $('trial-progress').value = p;
  $('trial-progress-text').textContent = `trial ${id}: ${state} ${Math.round(p * 100)} %`;
  $('trial-progress').dataset.state = state;
}

/** Follows one trial's progress (polling, plus WebSocket events) and opens it when done. */
function watchTrial(id) {
  trial.watching = id;
  trial.watchedDone = false;
  clearTimeout(trial.pollTimer);
  showTrialProgress(id, 'queued', 0);
  const poll = async () => {
    if (trial.watching !== id) return;
    try {
      const doc = await api('GET', `/api/trials/${id}`);
      showTrialProgress(id, doc.state, doc.progress);
      if (FINISHED.has(doc.state)) {
        trial.watchedDone = true;
        loadTrials();
        openTrial(id, doc);
        return;
      }
    } catch (e) {
      setMsg('trial-msg', errorText(e));
    }
    trial.pollTimer = setTimeout(poll, 700);
  };
  trial.pollTimer = setTimeout(poll, 300);
}

function onTrialEvent(m) {
  // A trial started elsewhere (another screen, a script) is followed when ours is finished,
  // so a projector's window shows the comparison the lab is running.
  const idle = trial.watching == null || trial.watchedDone;
  if (idle && m.id !== trial.watching && (m.state === 'queued' || m.state === 'running')) watchTrial(m.id);
  showTrialProgress(m.id, m.state, m.progress);
  if (FINISHED.has(m.state)) {
    clearTimeout(trial.listTimer);
    trial.listTimer = setTimeout(loadTrials, 200);
  }
}

function requestSummary(r) {
  if (!r) return { strategies: 'all', trajectory: '?', repeats: '?', on: '?' };
  const strategies = r.strategies ? r.strategies.join(', ') : r.strategy || 'all';
  return { strategies, trajectory: r.trajectory ?? '?', repeats: r.repeats ?? '', on: r.on ?? 'sim' };
}

async function loadTrials() {
  let doc;
  try {
    doc = await api('GET', '/api/trials');
  } catch (e) {
    setMsg('trial-msg', `Trials: ${errorText(e)}`);
    return;
  }
  const rows = (doc.trials || []).slice().sort((a, b) => b.id - a.id);
  const active = rows.filter((t) => t.state === 'queued' || t.state === 'running').pop();
  if (active && (trial.watching == null || trial.watchedDone) && active.id !== trial.watching) watchTrial(active.id);
  const tbody = $('trial-list').querySelector('tbody');
  tbody.replaceChildren(
    ...rows.slice(0, 100).map((t) => {
      const r = requestSummary(t.request);
      const created = t.created ? new Date(t.created) : null;
      const stateText = t.state === 'running' ? `running ${Math.round((t.progress || 0) * 100)} %` : t.state;
      return h(
        'tr',
        { testid: `trial-row-${t.id}`, dataset: { state: t.state }, class: t.id === trial.open ? 'open' : '' },
        h('td', { text: t.id }),
        h('td', { text: created && !isNaN(created) ? created.toLocaleString() : t.created || '', title: t.created || '' }),
        h('td', { text: r.trajectory }),
        h('td', { text: r.strategies }),
        h('td', { text: r.repeats }),
        h('td', { text: r.on }),
        h('td', { text: stateText, class: `st-${t.state}` }),
        h(
          'td',
          { class: 'actions' },
          h('button', { type: 'button', class: 'small', testid: `trial-open-${t.id}`, text: 'open', onclick: () => openTrial(t.id) }),
          t.state === 'done' ? h('a', { href: `/api/trials/${t.id}/samples.csv`, download: `trial-${t.id}-samples.csv`, testid: `trial-csv-${t.id}`, text: 'csv' }) : null,
        ),
      );
    }),
  );
}

$('trial-refresh').addEventListener('click', loadTrials);

/** Shows one stored trial: header, paper-style results table, samples plot. */
async function openTrial(id, doc) {
  trial.open = id;
  for (const tr of $('trial-list').querySelectorAll('tr.open')) tr.classList.remove('open');
  const row = $(`trial-row-${id}`);
  if (row) row.classList.add('open');
  if (!doc) {
    try {
      doc = await api('GET', `/api/trials/${id}`);
    } catch (e) {
      setMsg('trial-msg', errorText(e));
      return;
    }
  }
  if (trial.open !== id) return;
  const r = requestSummary(doc.request);
  const head = $('trial-head');
  head.replaceChildren(
    h('b', { text: `Trial ${id}` }),
    ` · ${r.trajectory} · ${r.strategies} · ${r.repeats} repeats · seed ${doc.request?.seed ?? '–'} · on ${r.on} · ${doc.state}`,
    doc.state === 'done' ? h('a', { href: `/api/trials/${id}/samples.csv`, download: `trial-${id}-samples.csv`, testid: 'trial-csv', text: ' samples.csv' }) : null,
  );
  head.dataset.trialId = String(id);
  const results = $('trial-results');
  results.dataset.trialId = String(id);
  if (doc.state === 'failed') {
    const err = doc.error && typeof doc.error === 'object' ? doc.error.message || JSON.stringify(doc.error) : doc.error;
    results.replaceChildren(h('p', { class: 'msg', dataset: { kind: 'error' }, text: `Failed: ${err || 'no reason given'}` }));
  } else if (doc.result) {
    results.replaceChildren(...resultTables(doc.result));
  } else {
    results.replaceChildren(h('p', { class: 'hint', text: `No result yet (${doc.state}).` }));
  }
  clearTrialPlot();
  if (doc.state === 'done') loadSamples(id);
}

/** Axis names in the rig's order, then the rest (path_mm). */
function orderAxes(names) {
  const order = axisList().map((a) => a.name);
  return [...order.filter((n) => names.has(n)), ...[...names].filter((n) => !order.includes(n)).sort()];
}

/**
 * The papers' tables, one per error source: max and RMS per axis for each strategy, each
 * non-single strategy followed by its improvement over single in %.
 */
function resultTables(result) {
  const strategies = Object.keys(result.strategies || {});
  const order = (S.rig && S.rig.strategies) || [];
  strategies.sort((a, b) => (order.indexOf(a) + 1 || 99) - (order.indexOf(b) + 1 || 99));
  const srcSet = new Set();
  for (const s of strategies) for (const src of Object.keys(result.strategies[s].metrics || {})) srcSet.add(src);
  const sources = [...SOURCE_ORDER.filter((s) => srcSet.has(s)), ...[...srcSet].filter((s) => !SOURCE_ORDER.includes(s))];
  const unit = (axis) => axis.split('_').pop();
  const base = (axis) => axis.replace(/_[^_]+$/, '');
  const num = (v, d = 2) => (Number.isFinite(v) ? v.toFixed(d) : '–');
  const out = [];
  for (const src of sources) {
    const axisSet = new Set();
    for (const s of strategies) for (const a of Object.keys((result.strategies[s].metrics || {})[src] || {})) axisSet.add(a);
    const axes = orderAxes(axisSet);
    const table = h('table', { class: 'results-table', dataset: { source: src } });
    table.append(
      h('caption', {}, `${sourceLabel(src)} error · ${result.trajectory ?? ''} · mean of ${result.repeats ?? '?'} repeat${result.repeats === 1 ? '' : 's'}, seed ${result.seed ?? '?'}`),
      h(
        'thead',
        {},
        h(
          'tr',
          {},
          h('th', { text: 'strategy' }),
          ...axes.map((a) => h('th', { text: `max ${base(a)} ${unit(a)}` })),
          ...axes.map((a) => h('th', { text: `RMS ${base(a)} ${unit(a)}` })),
        ),
      ),
    );
    const tbody = h('tbody');
    for (const s of strategies) {
      const m = ((result.strategies[s].metrics || {})[src]) || {};
      tbody.append(
        h(
          'tr',
          { dataset: { strategy: s, source: src, kind: 'metrics' } },
          h('th', { text: s }),
          ...axes.map((a) => h('td', { dataset: { axis: a, stat: 'max' }, text: num(m[a] && m[a].max), title: String(m[a] && m[a].max) })),
          ...axes.map((a) => h('td', { dataset: { axis: a, stat: 'rms' }, text: num(m[a] && m[a].rms), title: String(m[a] && m[a].rms) })),
        ),
      );
      const imp = ((result.strategies[s].improvement_pct || {})[src]) || null;
      if (imp && s !== 'single') {
        const pct = (v) => (Number.isFinite(v) ? `${v >= 0 ? '' : '−'}${Math.abs(v).toFixed(0)} %` : '–');
        const cls = (v) => (Number.isFinite(v) ? (v > 0 ? 'better' : v < 0 ? 'worse' : '') : '');
        tbody.append(
          h(
            'tr',
            { class: 'improvement', dataset: { strategy: s, source: src, kind: 'improvement' } },
            h('th', { text: `${s} vs single` }),
            ...axes.map((a) => h('td', { class: cls(imp[a] && imp[a].max), dataset: { axis: a, stat: 'max_pct' }, text: pct(imp[a] && imp[a].max) })),
            ...axes.map((a) => h('td', { class: cls(imp[a] && imp[a].rms), dataset: { axis: a, stat: 'rms_pct' }, text: pct(imp[a] && imp[a].rms) })),
          ),
        );
      }
    }
    table.append(tbody);
    out.push(table);
  }
  // Run time per strategy.
  const timing = h('table', { class: 'results-table timing' });
  timing.append(
    h('caption', { text: 'run time' }),
    h('thead', {}, h('tr', {}, h('th', { text: 'strategy' }), h('th', { text: 'simulated s' }), h('th', { text: 'wall s' }), h('th', { text: '× real time' }))),
    h(
      'tbody',
      {},
      ...strategies.map((s) => {
        const r = result.strategies[s];
        return h('tr', { dataset: { strategy: s } }, h('th', { text: s }), h('td', { text: num(r.simulated_s, 1) }), h('td', { text: num(r.wall_s, 3) }), h('td', { text: num(r.realtime_factor, 0) }));
      }),
    ),
  );
  out.push(timing);
  if (!sources.length) out.unshift(h('p', { class: 'hint', text: 'The result has no metrics.' }));
  return out;
}

function clearTrialPlot() {
  for (const p of trial.plots) p.destroy();
  trial.plots = [];
  trial.samples = null;
  $('trial-plot-tools').hidden = true;
  $('trial-plot-note').textContent = '';
}

/**
 * samples.csv → Map "strategy#repeat" → {strategy, repeat, n, t: Float64Array, cols: {name:
 * Float64Array}} (empty fields are NaN).
 */
function parseSamples(text) {
  const lines = text.split('\n');
  const header = lines[0].trim().split(',');
  const iS = header.indexOf('strategy');
  const iR = header.indexOf('repeat');
  const iT = header.indexOf('t_s');
  const chans = header.map((n, i) => ({ n, i })).filter((c) => c.i !== iS && c.i !== iR && c.i !== iT);
  const groups = new Map();
  for (let l = 1; l < lines.length; l++) {
    const line = lines[l];
    if (!line) continue;
    const f = line.split(',');
    const key = `${f[iS]}#${f[iR]}`;
    let g = groups.get(key);
    if (!g) {
      g = { strategy: f[iS], repeat: f[iR], t: [], cols: chans.map(() => []) };
      groups.set(key, g);
    }
    g.t.push(parseFloat(f[iT]));
    for (let j = 0; j < chans.length; j++) {
      const s = f[chans[j].i];
      g.cols[j].push(s === '' || s === undefined ? NaN : parseFloat(s));
    }
  }
  for (const g of groups.values()) {
    g.n = g.t.length;
    g.t = Float64Array.from(g.t);
    const cols = {};
    chans.forEach((c, j) => (cols[c.n] = Float64Array.from(g.cols[j])));
    g.cols = cols;
  }
  return { channels: chans.map((c) => c.n), groups };
}

async function loadSamples(id) {
  $('trial-plot-note').textContent = 'loading samples…';
  let text;
  try {
    text = await api('GET', `/api/trials/${id}/samples.csv`, undefined, { text: true });
  } catch (e) {
    $('trial-plot-note').textContent = `samples.csv: ${errorText(e)}`;
    return;
  }
  if (trial.open !== id) return;
  trial.samples = parseSamples(text);
  const map = mapChannels(new Set(trial.samples.channels));
  trial.samples.map = map;
  const srcSel = $('trial-source');
  const prevSrc = srcSel.value;
  srcSel.replaceChildren(...map.sources.map((s) => h('option', { value: s, text: sourceLabel(s) })));
  if (map.sources.includes(prevSrc)) srcSel.value = prevSrc;
  else if (map.sources.includes(scope.source)) srcSel.value = scope.source;
  const repeats = [...new Set([...trial.samples.groups.values()].map((g) => g.repeat))];
  $('trial-repeat').replaceChildren(...repeats.map((r) => h('option', { value: r, text: r })));
  $('trial-plot-tools').hidden = false;
  drawTrialPlot();
}

/** Per axis, the tracking error of each strategy over the run (one repeat, one source). */
function drawTrialPlot() {
  const sm = trial.samples;
  if (!sm) return;
  for (const p of trial.plots) p.destroy();
  trial.plots = [];
  const src = $('trial-source').value;
  const rep = $('trial-repeat').value;
  const groups = [...sm.groups.values()].filter((g) => g.repeat === rep);
  const box = $('trial-plot');
  if (!groups.length || !src) {
    $('trial-plot-note').textContent = 'samples.csv has no error channels to plot.';
    return;
  }
  const n = Math.min(...groups.map((g) => g.n));
  const x = groups[0].t.subarray(0, n);
  const buckets = 800;
  const axes = sm.map.axes.filter((a) => a.d && a.measured[src]);
  for (const a of axes) {
    const ys = groups.map((g) => {
      const d = g.cols[a.d];
      const m = g.cols[a.measured[src]];
      const e = new Float64Array(n);
      for (let i = 0; i < n; i++) e[i] = d[i] - m[i];
      return e;
    });
    const out = { x: [], ys: [] };
    decimate(x, ys, n, buckets, out);
    const wrap = h('div', { class: 'scope' }, h('div', { class: 'scope-head' }, h('span', { class: 'scope-title', text: `${a.base} error (${a.unit}), ${src}` })));
    box.append(wrap);
    const p = new StaticPlot(wrap, { series: groups.map((g, i) => ({ label: g.strategy, color: PALETTE[i % PALETTE.length] })), height: 150, testid: `trial-plot-${a.name}` });
    p.set(out.x, out.ys);
    p.wrap = wrap;
    const destroy = p.destroy.bind(p);
    p.destroy = () => {
      destroy();
      wrap.remove();
    };
    trial.plots.push(p);
  }
  $('trial-plot-note').textContent = `${groups.length} strategies · ${n} samples each · error = desired − measured`;
}

$('trial-source').addEventListener('change', drawTrialPlot);
$('trial-repeat').addEventListener('change', drawTrialPlot);

// ---------------------------------------------------------------------------------------
// WebSocket frames

function onFrame(m) {
  switch (m.type) {
    case 'hello':
      S.hello = m;
      if (m.rig) $('rig').textContent = m.rig;
      if (m.status) renderStatus(m.status);
      if (!S.rig || (m.rig && S.rig.rig !== m.rig)) loadAll();
      else {
        // Reconnected: the server may have restarted; resynchronise what it owns.
        loadStatus();
        loadGains();
      }
      buildScopes();
      break;
    case 'telemetry':
      ingest(m);
      break;
    case 'status':
      renderStatus(m);
      break;
    case 'state':
      S.stateEvents++;
      renderStatus({ state: m.state, fault: m.fault ?? null });
      break;
    case 'fault':
      // After its `state` frame: the state (`fault` or `estop`) and the sentence saying why.
      S.stateEvents++;
      renderStatus({ state: m.state, fault: m.fault });
      break;
    case 'strategy':
      strategyHold = null; // the server's own word
      renderStatus({ strategy: m.strategy });
      break;
    case 'gains':
      loadGains();
      break;
    case 'run':
      if (m.event === 'completed' || m.event === 'stopped' || m.event === 'fault') {
        banner(`Run ${m.run_id} ${m.event}.`, m.event === 'fault' ? 'error' : 'info');
      }
      loadStatus();
      break;
    case 'trial':
      onTrialEvent(m);
      break;
    case 'lagged':
      scope.lagged += m.missed || 0;
      break;
    case 'subscribed':
      scope.rateHz = m.rate_hz;
      break;
    case 'error':
      // A refused `subscribe`: the server keeps sending what it sent before.
      banner(`The server refused the plots' subscription: ${m.message}`, 'error');
      break;
    case 'rejected':
      // The control thread refused a command (a run start carries its run_id).
      banner(m.run_id != null ? `Run ${m.run_id} refused: ${m.message}` : `Refused: ${m.message}`, 'error');
      break;
    default:
      break;
  }
}

const telemetry = new Telemetry({
  onFrame,
  onStatus(state, retryMs) {
    const el = $('connection');
    el.dataset.state = state;
    el.textContent =
      state === 'connected' ? 'connected' : state === 'connecting' ? 'connecting…' : `disconnected · retry in ${Math.max(1, Math.round(retryMs / 1000))} s`;
  },
});
$('connection').addEventListener('click', () => telemetry.retryNow());

// ---------------------------------------------------------------------------------------
// Boot

async function loadRig() {
  try {
    const rig = await api('GET', '/api/rig');
    S.rig = rig;
    if (rig.auth_required === false) S.authRequired = false;
    $('rig').textContent = rig.rig || '?';
    fillStrategies(rig.strategies || []);
    const axes = axisList();
    $('upload-hint').querySelector('code').textContent = ['t_s', ...axes.map((a) => a.name)].join(',');
    buildScopes();
  } catch (e) {
    banner(`Cannot read the rig: ${errorText(e)}`);
  }
}

let loading = null;
function loadAll() {
  if (loading) return loading;
  loading = (async () => {
    await loadRig();
    await Promise.allSettled([loadStatus(), loadGains(), loadTrajectories(), loadTrials()]);
  })().finally(() => (loading = null));
  return loading;
}

// Status by polling when the WebSocket is down or its status frames stop.
setInterval(() => {
  if (!telemetry.connected || performance.now() - S.statusAt > 3000) loadStatus();
}, 2000);

refreshAuth();
recheckToken();
loadAll();
telemetry.start();

// For automation and debugging (the browser tests read the charts through this).
window.labconsole = { S, scope, trial, telemetry };
