// The one context every panel of the dashboard shares: what the page knows about the server
// (`S`), the DOM helpers, the message helpers and a small event bus between panels.
//
// Panels (web/panels/*.js) export `init(ctx)`; app.js builds the context, then calls each
// panel's init, which binds its listeners and puts the functions other panels call on `ctx`
// (`ctx.status.render`, `ctx.gains.load`, ...). Nothing is bound at import.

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

export const PALETTE = ['#4ea1ff', '#ff9f43', '#2ed573', '#e056fd', '#ffd32a', '#ff6b81', '#7bed9f'];
export const DESIRED = '#9aa4b2';

/** The text for a failed request; 401 says what to do about it. */
export function errorText(e) {
  if (e && e.status === 401) {
    return auth.token
      ? `Not authorised: the server refused the operator token (${e.message})`
      : `Not authorised: enter the operator token first (${e.message})`;
  }
  return (e && e.message) || String(e);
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

/** The shared context: state, helpers, and an event bus (`on`, `emit`). */
export function createContext() {
  const listeners = new Map();
  return {
    S: {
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
      serverUp: true, // false while neither REST nor the WebSocket reaches the console
    },
    $,
    h,
    setMsg,
    banner,
    errorText,
    on(event, fn) {
      if (!listeners.has(event)) listeners.set(event, []);
      listeners.get(event).push(fn);
    },
    emit(event, ...args) {
      for (const fn of listeners.get(event) || []) fn(...args);
    },
  };
}
