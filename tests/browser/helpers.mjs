// Shared by the browser tests: REST from the test process, polling, an idle rig, text waits,
// the browser's launch options, a short trajectory for this rig.

import assert from 'node:assert/strict';

const BASE = (process.env.LABCONSOLE_URL || '').replace(/\/+$/, '');
const TOKEN = process.env.LABCONSOLE_TOKEN || '';
const CHROMIUM = process.env.CHROMIUM || '/usr/bin/chromium';

if (!BASE) throw new Error('LABCONSOLE_URL is not set: start `labconsole serve` and point the tests at it');
if (!TOKEN) throw new Error('LABCONSOLE_TOKEN is not set: the server under test must have an operator token');

export const tid = (id) => `[data-testid="${id}"]`;
export const sleep = (ms) => new Promise((r) => setTimeout(r, ms));

export async function rest(method, path, body, token = TOKEN) {
  const headers = {};
  if (token) headers.Authorization = `Bearer ${token}`;
  if (body !== undefined) headers['Content-Type'] = 'application/json';
  const res = await fetch(BASE + path, { method, headers, body: body === undefined ? undefined : JSON.stringify(body) });
  const text = await res.text();
  let json = null;
  try {
    json = text ? JSON.parse(text) : null;
  } catch {
    /* CSV or empty */
  }
  return { status: res.status, json, text, headers: res.headers };
}

/** Polls `fn` (async, returns truthy when done) until `ms` pass; fails with `what`. */
export async function until(fn, ms, what) {
  const t0 = Date.now();
  let last;
  while (Date.now() - t0 < ms) {
    last = await fn();
    if (last) return last;
    await sleep(150);
  }
  assert.fail(`timed out after ${ms} ms waiting for ${what}`);
}

/** Resets a fault or the e-stops the status shows (a reset names the `estop_seq` it saw). */
export async function reset() {
  const s = (await rest('GET', '/api/status')).json;
  return rest('POST', '/api/reset', s ? { estop_seq: s.estop_seq } : undefined);
}

/** Stops any run and clears any stop or fault, then waits for `idle`. */
export async function ensureIdle() {
  await rest('POST', '/api/run/stop');
  await reset();
  let last = null;
  await until(
    async () => {
      const s = (await rest('GET', '/api/status')).json;
      last = s;
      if (s && (s.state === 'estop' || s.state === 'fault')) await reset();
      if (s && (s.state === 'running' || s.state === 'paused')) await rest('POST', '/api/run/stop');
      return s && s.state === 'idle';
    },
    20000,
    'the rig to be idle',
  ).catch((e) => {
    throw new Error(`${e.message}; the server says state ${last && last.state}, fault: ${last && last.fault}`);
  });
}

/** Waits until the text of test id `id` satisfies `want` (a string or a RegExp). */
/** A server sentence as the page shows it: code quotes (`name`) become typographic ones. */
export function shown(text) {
  return String(text).replace(/`([^`]*)`/g, '‘$1’');
}

export async function waitText(page, id, want, ms = 10000) {
  try {
    await page.waitForFunction(
      ([sel, w, isRe]) => {
        const el = document.querySelector(sel);
        if (!el) return false;
        const t = el.textContent.trim();
        return isRe ? new RegExp(w).test(t) : t === w;
      },
      [tid(id), want instanceof RegExp ? want.source : want, want instanceof RegExp],
      { timeout: ms, polling: 100 },
    );
  } catch {
    const actual = await page.locator(tid(id)).first().textContent().catch(() => '(missing)');
    assert.fail(`[${id}] should be ${want} within ${ms} ms, it says "${actual && actual.trim()}"`);
  }
}

/** playwright's launch options (a fresh temporary profile each time). */
export function launchArgs() {
  return {
    executablePath: CHROMIUM,
    headless: true,
    args: ['--headless', '--no-sandbox', '--disable-gpu', '--disable-quic', '--no-first-run', '--disable-background-networking', '--disable-component-update', '--disable-sync'],
  };
}

/** The trajectory (select value and parameters) for a short live run or trial on this rig. */
export function shortTrajectory(names, seconds) {
  if (names.includes('bicycle8')) return { name: 'bicycle8', params: `duration_s=${seconds}` };
  const circle = names.filter((n) => n.startsWith('circle')).sort((a, b) => a.length - b.length || a.localeCompare(b));
  const small = circle.find((n) => /radius_mm=40/.test(n) && /speed_mm_s=42/.test(n)) || circle[0];
  if (small) return { name: small, params: '' };
  return { name: names[0], params: '' };
}

export async function trajectoryNames() {
  return (await rest('GET', '/api/trajectories')).json.trajectories.map((t) => t.name);
}

/** The spec string of a short trajectory on this rig. */
export async function shortSpec(seconds) {
  const t = shortTrajectory(await trajectoryNames(), seconds);
  return t.params ? `${t.name}:${t.params}` : t.name;
}

/**
 * A fresh browser context on the dashboard at `BASE`, connected, without a token; uncaught page
 * errors collected in `errors`.
 */
export async function openPage(browser, { width = 1400, height = 1000 } = {}) {
  const context = await browser.newContext({ viewport: { width, height } });
  const page = await context.newPage();
  const errors = [];
  page.on('pageerror', (e) => errors.push(e.message));
  await page.goto(`${BASE}/`);
  await waitText(page, 'connection', 'connected', 15000);
  return { page, context, errors };
}
