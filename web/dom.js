// DOM and message helpers every panel uses: `$` (an element by test id), `h` (create one),
// inline messages under a control, the page's banner, the text of a failed request, the chart
// colours, the page layout's resize, and writes that touch the DOM only when the value
// differs (`setText`, `setData`, `setProp`: a status frame arrives ten times a second, and most
// of what it shows has not changed). No state: what the page knows is in store.js.

import { auth } from './api.js';

/** The element with `data-testid="id"`. */
export const $ = (id, root = document) => root.querySelector(`[data-testid="${id}"]`);

/** `document.createElement` with attributes (`class`, `testid`, `text`, `on*`, `dataset`). */
export function h(tag, attrs = {}, ...children) {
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

/** `el.textContent = text`, unless it already reads so (no mutation, no layout). */
export function setText(el, text) {
  const t = String(text);
  if (el && el.textContent !== t) el.textContent = t;
}

/** `el.dataset[key] = value`, unless it already is. */
export function setData(el, key, value) {
  const v = String(value);
  if (el && el.dataset[key] !== v) el.dataset[key] = v;
}

/** `el[prop] = value` (hidden, disabled, value, title...), unless it already is. */
export function setProp(el, prop, value) {
  if (el && el[prop] !== value) el[prop] = value;
}

export const PALETTE = ['#4ea1ff', '#ff9f43', '#2ed573', '#e056fd', '#ffd32a', '#ff6b81', '#7bed9f'];
/** One colour per strategy, on every surface: the same as the server's figures
 *  (`server/src/doc/figures/mod.rs`, `color`; a test compares the two). */
export const STRATEGY_COLORS = { single: '#3b8eea', dual: '#f08a24', 'double-dual': '#22b35e' };
/** A strategy's colour (another name: the palette's fourth). */
export const strategyColor = (name) => STRATEGY_COLORS[name] || PALETTE[3];
export const DESIRED = '#9aa4b2';

/** The text for a failed request; 401 says what to do about it. */
export function errorText(e) {
  const said = plain((e && e.message) || String(e));
  if (e && e.status === 401) {
    return auth.token
      ? `Not authorised: the server refused the operator token (${said})`
      : `Not authorised: enter the operator token first (${said})`;
  }
  return said;
}

/** A server sentence for the page: its code quotes (`name`) become typographic ones. */
export function plain(text) {
  return String(text).replace(/`([^`]*)`/g, '‘$1’');
}

/** An inline message under a control: '' clears it; kind is 'error', 'ok' or 'info'. */
export function setMsg(id, text, kind = 'error') {
  const el = typeof id === 'string' ? $(id) : id;
  if (!el) return;
  el.textContent = text || '';
  el.dataset.kind = text ? kind : '';
}

let messageTimer = null;
/** The banner under the top bar (401s, network errors, run events). */
export function banner(text, kind = 'error') {
  const el = $('message');
  el.textContent = text;
  el.dataset.kind = kind;
  el.hidden = !text;
  clearTimeout(messageTimer);
  if (text && kind !== 'error') messageTimer = setTimeout(() => (el.hidden = true), 6000);
}

/** The messages that say "Not authorised" (stale once a good token is in use). */
export function clearNotAuthorised() {
  for (const el of document.querySelectorAll('.msg, [data-testid="message"]')) {
    if (/^Not authorised/.test(el.textContent)) {
      el.textContent = '';
      el.dataset.kind = '';
      if (el.dataset.testid === 'message') el.hidden = true;
    }
  }
}

let layoutObserver = null;
const layoutListeners = [];
/** Calls `fn()` whenever the page's layout (`.layout`) changes size: charts fit their boxes. */
export function onLayoutResize(fn) {
  layoutListeners.push(fn);
  if (layoutObserver) return;
  layoutObserver = new ResizeObserver(() => {
    for (const f of layoutListeners) f();
  });
  layoutObserver.observe(document.querySelector('.layout'));
}
