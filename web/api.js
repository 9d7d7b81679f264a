// REST calls (with the operator token) and the telemetry WebSocket.
//
// Everything that talks to the server lives here, so the rest of the dashboard only sees
// parsed JSON documents, `ApiError`s and telemetry frames.

const TOKEN_KEY = 'labconsole.operatorToken';

/** The operator token, kept in sessionStorage only (gone when the tab closes). */
export const auth = {
  get token() {
    try {
      return sessionStorage.getItem(TOKEN_KEY) || '';
    } catch {
      return ''; // storage disabled: behave as read-only
    }
  },
  set(token) {
    try {
      if (token) sessionStorage.setItem(TOKEN_KEY, token);
      else sessionStorage.removeItem(TOKEN_KEY);
    } catch {
      /* storage disabled */
    }
  },
};

/** A refused or failed request: HTTP status, the server's error code and its sentence. */
export class ApiError extends Error {
  constructor(status, code, message) {
    super(message);
    this.status = status;
    this.code = code;
  }
}

const unauthorizedListeners = [];
const authorizedListeners = [];

/** Calls `fn(error)` whenever the server answers 401. */
export function onUnauthorized(fn) {
  unauthorizedListeners.push(fn);
}

/** Calls `fn()` whenever a mutating request with the token succeeds (the token is good). */
export function onAuthorized(fn) {
  authorizedListeners.push(fn);
}

/**
 * One REST call. `body` (if any) is sent as JSON. Resolves to the parsed JSON document
 * (or the text with `{text: true}`, or null for 204); rejects with an ApiError carrying the
 * server's `{"error": {"code", "message"}}` when the answer is not 2xx.
 */
export async function api(method, path, body, { text = false } = {}) {
  const headers = { Accept: text ? 'text/csv, text/plain, */*' : 'application/json' };
  if (method !== 'GET' && method !== 'HEAD') {
    const token = auth.token;
    if (token) headers.Authorization = `Bearer ${token}`;
  }
  let payload;
  if (body !== undefined) {
    headers['Content-Type'] = 'application/json';
    payload = JSON.stringify(body);
  }
  let res;
  try {
    res = await fetch(path, { method, headers, body: payload, cache: 'no-store' });
  } catch (e) {
    throw new ApiError(0, 'network', `Cannot reach the console (${e.message}).`);
  }
  if (res.ok && headers.Authorization) for (const fn of authorizedListeners) fn();
  if (res.status === 204) return null;
  const raw = await res.text();
  if (res.ok) {
    if (text) return raw;
    try {
      return raw ? JSON.parse(raw) : null;
    } catch {
      throw new ApiError(res.status, 'bad_json', `${method} ${path} answered something that is not JSON.`);
    }
  }
  let err = null;
  try {
    err = JSON.parse(raw).error;
  } catch {
    /* not the JSON error shape */
  }
  const e = new ApiError(
    res.status,
    (err && err.code) || `http_${res.status}`,
    (err && err.message) || `${method} ${path} failed with HTTP ${res.status}.`,
  );
  if (res.status === 401) for (const fn of unauthorizedListeners) fn(e);
  throw e;
}

/**
 * Whether the server takes `token` (`GET /api/auth`, which changes nothing): true, false on a
 * 401; rejects with an ApiError when the server cannot say (down, rate limited).
 */
export async function checkToken(token) {
  let res;
  try {
    res = await fetch('/api/auth', { headers: { Accept: 'application/json', Authorization: `Bearer ${token}` }, cache: 'no-store' });
  } catch (e) {
    throw new ApiError(0, 'network', `Cannot reach the console (${e.message}).`);
  }
  if (res.ok) return true;
  if (res.status === 401) return false;
  throw new ApiError(res.status, `http_${res.status}`, `The console could not check the token (HTTP ${res.status}).`);
}

/** The path of one trajectory (names may be spec strings with `:`, `=` and `,`). */
export function trajectoryPath(spec) {
  return `/api/trajectories/${encodeURIComponent(spec)}`;
}

/**
 * Every frame type the server sends on /ws, as its `type` member names it: the `Frame` enum of
 * server/src/wire/frames.rs (a Rust test keeps the two lists equal, and checks that `onFrame`
 * in app.js has a case for each). Frames of any other type are not ours and are ignored. Which
 * fields of each the dashboard reads is web/frames.js's table (one row per type here).
 */
export const FRAME_TYPES = ['hello', 'telemetry', 'lagged', 'status', 'state', 'fault', 'strategy', 'gains', 'run', 'rejected', 'trial', 'subscribed', 'lease', 'lease_warning', 'error'];

/**
 * The telemetry WebSocket with automatic reconnect (exponential backoff with jitter,
 * 0.5 s doubling up to 10 s, reset once a connection delivers its hello).
 *
 * `onFrame(msg)` gets every parsed frame; `onStatus(state, retryInMs)` gets
 * 'connecting' | 'connected' | 'disconnected'. `subscribe(channels, maxRateHz)` asks for
 * only those channels, decimated (sent again after every reconnect's hello); `bytes` counts
 * the text received, for the page's own bytes/s.
 */
export class Telemetry {
  constructor({ onFrame, onStatus }) {
    this.onFrame = onFrame;
    this.onStatus = onStatus;
    this.ws = null;
    this.backoffMs = 500;
    this.timer = null;
    this.lastFrameAt = 0;
    this.streaming = false; // the server has sent periodic frames on this connection
    this.subscription = null; // the last `subscribe` message, as text
    this.bytes = 0;
    // Half-open connections (a laptop that slept, a dropped Wi-Fi) never fire `close`:
    // if a connection that was streaming goes quiet for 10 s, drop it and reconnect.
    setInterval(() => {
      if (this.ws && this.streaming && performance.now() - this.lastFrameAt > 10000) {
        this.ws.close();
        this.dropped(this.ws);
      }
    }, 2000);
  }

  start() {
    this.connect();
  }

  connect() {
    clearTimeout(this.timer);
    const url = new URL('/ws', location.href);
    url.protocol = location.protocol === 'https:' ? 'wss:' : 'ws:';
    this.onStatus('connecting');
    let ws;
    try {
      ws = new WebSocket(url);
    } catch {
      this.scheduleReconnect();
      return;
    }
    this.ws = ws;
    this.streaming = false;
    ws.onopen = () => {
      if (this.ws !== ws) return;
      this.lastFrameAt = performance.now();
      this.onStatus('connected');
    };
    ws.onmessage = (ev) => {
      if (this.ws !== ws) return;
      this.lastFrameAt = performance.now();
      let msg;
      try {
        msg = JSON.parse(ev.data);
      } catch {
        return; // not ours
      }
      if (!msg || !FRAME_TYPES.includes(msg.type)) return; // not ours either
      this.bytes += ev.data.length;
      if (msg.type === 'hello') {
        this.backoffMs = 500;
        if (this.subscription) ws.send(this.subscription);
      }
      if (msg.type === 'telemetry' || msg.type === 'status') this.streaming = true;
      this.onFrame(msg);
    };
    ws.onclose = () => this.dropped(ws);
    ws.onerror = () => {}; // `close` follows
  }

  dropped(ws) {
    if (this.ws !== ws) return;
    this.ws = null;
    this.scheduleReconnect();
  }

  scheduleReconnect() {
    const delay = Math.round(this.backoffMs * (0.8 + 0.4 * Math.random()));
    this.backoffMs = Math.min(this.backoffMs * 2, 10000);
    this.onStatus('disconnected', delay);
    this.timer = setTimeout(() => this.connect(), delay);
  }

  /** Only `channels` (names), at most `maxRateHz` samples per second each, from now on. */
  subscribe(channels, maxRateHz) {
    const text = JSON.stringify({ type: 'subscribe', channels, max_rate_hz: maxRateHz });
    if (text === this.subscription) return;
    this.subscription = text;
    if (this.connected) this.ws.send(text);
  }

  /** Reconnect now (the user clicked the connection badge). */
  retryNow() {
    if (this.ws) return;
    this.backoffMs = 500;
    this.connect();
  }

  get connected() {
    return !!this.ws && this.ws.readyState === WebSocket.OPEN;
  }
}
