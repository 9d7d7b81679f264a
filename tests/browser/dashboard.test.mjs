// Real-browser tests of the dashboard: playwright-core driving the system Chromium against a
// running `labconsole serve`.
//
//   LABCONSOLE_URL        base URL of the server, e.g. http://127.0.0.1:18080 (required)
//   LABCONSOLE_TOKEN      its operator token (required: the tests exercise both modes)
//   CHROMIUM              the browser binary (default /usr/bin/chromium)
//   LABCONSOLE_SCREENSHOT where to save the 1400x900 screenshot taken during a run
//                         (default: the OS temp dir; set it to ../../web/screenshot.png to
//                         refresh the README's picture)
//
// Run: cd tests/browser && npm ci && node --test --test-concurrency=1 dashboard.test.mjs
//
// The tests share one server, so they run one after another and each starts from an idle
// rig (stop + reset over REST).

import { test, before, after } from 'node:test';
import assert from 'node:assert/strict';
import { tmpdir } from 'node:os';
import { join } from 'node:path';
import { chromium } from 'playwright-core';
import { rest, until, ensureIdle, waitText, launchArgs, shortTrajectory, trajectoryNames, sleep, tid, reset, shown } from './helpers.mjs';
// The frames the dashboard reads against this server's Frame schema (its own test, run with
// this file's: tests/tools.rs runs the files it names).
import './frames.test.mjs';

const BASE = (process.env.LABCONSOLE_URL || '').replace(/\/+$/, '');
const TOKEN = process.env.LABCONSOLE_TOKEN || '';
const SCREENSHOT = process.env.LABCONSOLE_SCREENSHOT || join(tmpdir(), 'labconsole-dashboard.png');

// ---------------------------------------------------------------------------------------
// Browser helpers

let browser;
let rig; // GET /api/rig

before(async () => {
  const health = await rest('GET', '/api/health');
  assert.equal(health.status, 200, `GET /api/health at ${BASE}`);
  rig = (await rest('GET', '/api/rig')).json;
  // playwright's launch() gives the browser a fresh temporary profile (--user-data-dir).
  browser = await chromium.launch(launchArgs());
});

after(async () => {
  if (browser) await browser.close();
  await ensureIdle().catch(() => {});
});

/**
 * A fresh browser context on the dashboard (1400x900), connected; with `token` entered
 * through the page's token form. Uncaught page errors are collected in `errors`.
 */
async function openDashboard({ token = TOKEN } = {}) {
  const context = await browser.newContext({ viewport: { width: 1400, height: 900 } });
  const page = await context.newPage();
  const errors = [];
  page.on('pageerror', (e) => errors.push(e.message));
  await page.goto(`${BASE}/`);
  await waitText(page, 'connection', 'connected', 15000);
  await page.waitForFunction(() => window.labconsole && window.labconsole.S.rig && window.labconsole.S.gains && window.labconsole.scope.all.length > 0, null, { timeout: 10000 });
  if (token) {
    await page.fill(tid('token-input'), token);
    await page.click(tid('token-save'));
    await waitText(page, 'auth-status', 'operator');
  }
  return { page, context, errors };
}

async function closeDashboard({ context, errors }) {
  await context.close();
  assert.deepEqual(errors, [], 'the page threw');
}

// ---------------------------------------------------------------------------------------
// Tests

test('connects, says connected, and shows the rig from the server', { timeout: 60000 }, async () => {
  await ensureIdle();
  const d = await openDashboard();
  const { page } = d;
  await waitText(page, 'connection', 'connected');
  await waitText(page, 'rig', rig.rig);
  await waitText(page, 'state', 'idle');
  const options = await page.$$eval(`${tid('strategy')} option`, (os) => os.map((o) => o.value));
  assert.deepEqual(options, rig.strategies, 'strategy options are the rig strategies');
  // The list arrives after the page connects: wait for it rather than read it at once.
  await page.waitForFunction((sel) => document.querySelectorAll(sel).length > 0, `${tid('trajectory')} option`, { timeout: 15000 });
  const trajs = await page.$$eval(`${tid('trajectory')} option`, (os) => os.map((o) => o.value));
  assert.deepEqual(trajs.sort(), (await trajectoryNames()).sort(), 'trajectory options are the server list');
  // One tracking and one error chart per task axis.
  for (const a of rig.axes) {
    assert.equal(await page.locator(`${tid('plot-tracking')} ${tid(`plot-tracking-${a.name}`)}`).count(), 1, `tracking chart of ${a.name}`);
    assert.equal(await page.locator(`${tid('plot-error')} ${tid(`plot-error-${a.name}`)}`).count(), 1, `error chart of ${a.name}`);
  }
  // Telemetry flows and the loop statistics are shown.
  await page.waitForFunction(() => window.labconsole.scope.batches > 5, null, { timeout: 10000 });
  await waitText(page, 'loop-rate', /^\d+(\.\d+)?$/);
  await waitText(page, 'loop-period-p50', /^\d+\.\d$/);
  // A dropped connection is noticed and re-established by itself.
  await page.evaluate(() => window.labconsole.telemetry.ws.close());
  await waitText(page, 'connection', /^disconnected · retry in \d+ s$/, 3000);
  await waitText(page, 'connection', 'connected', 10000);
  const batches = await page.evaluate(() => window.labconsole.scope.batches);
  await page.waitForFunction((n) => window.labconsole.scope.batches > n + 5, batches, { timeout: 10000 });
  await closeDashboard(d);
});

test('a run moves the plots; freeze keeps a copy; stop ends it', { timeout: 90000 }, async () => {
  await ensureIdle();
  const d = await openDashboard();
  const { page } = d;
  const traj = shortTrajectory(await trajectoryNames(), 30);
  await page.selectOption(tid('trajectory'), traj.name);
  await page.fill(tid('trajectory-params'), traj.params);
  await page.waitForFunction(() => document.querySelector('[data-testid="trajectory-preview-plot"]'), null, { timeout: 10000 });
  await page.click(tid('run-start'));
  await waitText(page, 'state', 'running', 10000);
  await waitText(page, 'run-msg', /^run \d+ started/);

  // What the tracking charts draw: newest time, number of points, newest desired values.
  const probe = () =>
    page.evaluate(() => {
      const tr = window.labconsole.scope.charts.tracking;
      return {
        tEnd: Number(tr[0].root.dataset.tEnd),
        points: tr[0].u.data[0].length,
        desired: tr.map((c) => c.lastValues()[0]),
      };
    });
  await sleep(1000);
  const a = await probe();
  await sleep(3000);
  const b = await probe();
  assert.ok(b.tEnd > a.tEnd + 2, `the time axis moves (${a.tEnd} → ${b.tEnd})`);
  assert.ok(b.points >= a.points && b.points > 100, `the chart holds many points (${a.points} → ${b.points})`);
  // The desired trace follows the trajectory (which may dwell a few seconds at its start).
  let c = b;
  const moved = () => c.desired.some((v, i) => Number.isFinite(v) && Number.isFinite(a.desired[i]) && Math.abs(v - a.desired[i]) > 1e-3);
  for (let k = 0; k < 20 && !moved(); k++) {
    await sleep(500);
    c = await probe();
  }
  assert.ok(moved(), `a desired value changes during the run (${JSON.stringify(a.desired)} → ${JSON.stringify(c.desired)})`);
  // The bar follows the status frames (one a second): wait for the next rather than read once.
  const progress = await until(async () => (await page.$eval(tid('run-progress'), (p) => p.value)) || null, 5000, 'the run progress bar to move');
  assert.ok(progress > 0, `the run progress bar moves (${progress})`);

  await sleep(2500); // a fuller window for the picture
  await page.screenshot({ path: SCREENSHOT });

  // Freeze trace: a copy of the window becomes the reference, drawn on every chart's own axes,
  // and stays put while the live traces move on.
  await page.click(tid('freeze-trace'));
  assert.equal(await page.inputValue(tid('overlay-select')), 'frozen', 'the frozen run is the reference');
  const overlaid = await page.locator(`${tid('plot-tracking')} .scope[data-ref="true"]`).count();
  assert.equal(overlaid, rig.axes.length, 'the frozen copy is drawn on each tracking chart');
  const refEnd = () => page.evaluate(() => window.labconsole.scope.charts.tracking[0].ref.t.at(-1));
  const f1 = await refEnd();
  await sleep(1000);
  assert.equal(await refEnd(), f1, 'the frozen copy does not move');
  // Drawn on the live x axis: its series hold values at the live chart's own times.
  const drawn = await page.evaluate(() => {
    const c = window.labconsole.scope.charts.tracking[0];
    return c.u.data[1 + c.series.length].filter((v) => v != null).length;
  });
  assert.ok(drawn > 10, `the reference is drawn on the live axes (${drawn} points)`);
  await page.click(tid('freeze-clear'));
  assert.equal(await page.locator('.scope[data-ref="true"]').count(), 0, 'clear removes the frozen copies');

  await page.click(tid('run-stop'));
  await waitText(page, 'state', 'idle', 15000);
  await closeDashboard(d);
});

/**
 * The page's main-thread share over `ms` (DevTools Performance.getMetrics): `cpu`, the main
 * thread's CPU time (ThreadTime) over wall time, what the page itself costs; `task`, the time
 * its tasks took (TaskDuration) over wall time, which also counts the time the thread waited
 * for a core that other processes held (on a loaded 2-core machine, most of the difference).
 */
async function mainThreadShare(page, ms) {
  const cdp = await page.context().newCDPSession(page);
  await cdp.send('Performance.enable');
  const read = async () => Object.fromEntries((await cdp.send('Performance.getMetrics')).metrics.map((m) => [m.name, m.value]));
  const a = await read();
  await sleep(ms);
  const b = await read();
  await cdp.detach();
  const wall = b.Timestamp - a.Timestamp;
  return { cpu: (b.ThreadTime - a.ThreadTime) / wall, task: (b.TaskDuration - a.TaskDuration) / wall };
}

// Both are asserted: the stream under 64 KiB/s, the main thread busy (its CPU time) under 25 %
// of the time with the 10 s window during a run.
test('the page subscribes to what it shows: under 64 KiB/s and a main thread mostly idle during a run', { timeout: 90000 }, async () => {
  await ensureIdle();
  const d = await openDashboard();
  const { page } = d;
  const idle = await mainThreadShare(page, 5000);
  const traj = shortTrajectory(await trajectoryNames(), 40);
  const run = await rest('POST', '/api/run', { trajectory: traj.params ? `${traj.name}:${traj.params}` : traj.name });
  assert.equal(run.status, 202, run.text);
  await waitText(page, 'state', 'running', 10000);
  await sleep(1500);
  // Every batch carries only the charts' channels, at the subscription's rate.
  const { sub, all } = await page.evaluate(() => ({ sub: JSON.parse(window.labconsole.telemetry.subscription), all: window.labconsole.S.hello.channels.length }));
  assert.ok(sub.channels.length > 0 && sub.channels.length < all, `a subscription of some channels (${sub.channels})`);
  const bytes0 = await page.evaluate(() => window.labconsole.telemetry.bytes);
  const t0 = Date.now();
  const share = await mainThreadShare(page, 5000);
  const kib = (await page.evaluate(() => window.labconsole.telemetry.bytes) - bytes0) / 1024 / ((Date.now() - t0) / 1000);
  const pc = (x) => (100 * x).toFixed(1);
  console.log(`# page: WebSocket ${kib.toFixed(1)} KiB/s during a run; main thread busy ${pc(share.cpu)} % of the time during the run (its tasks' wall time ${pc(share.task)} %), ${pc(idle.cpu)} % (${pc(idle.task)} %) with the rig idle (10 s window)`);
  assert.ok(kib <= 64, `the page takes ${kib.toFixed(1)} KiB/s (at most 64)`);
  assert.ok(share.cpu < 0.25, `the main thread is busy ${pc(share.cpu)} % of the time during the run (under 25 %)`);
  const rate = await page.evaluate(() => window.labconsole.scope.rateHz);
  assert.ok(rate > 0 && rate <= sub.max_rate_hz, `the server confirmed ${rate} samples/s`);
  // Opening the joint charts subscribes to their channels too.
  await page.click(`${tid('joints-panel')} summary`);
  await page.waitForFunction((n) => JSON.parse(window.labconsole.telemetry.subscription).channels.length > n, sub.channels.length, { timeout: 5000 });
  await page.waitForFunction(() => window.labconsole.scope.charts.joints.every((c) => c.u.data[0].length > 10), null, { timeout: 10000 });
  await rest('POST', '/api/run/stop');
  await waitText(page, 'state', 'idle', 15000);
  await closeDashboard(d);
});

test('switching strategy in the page switches the server, and the page follows the server', { timeout: 60000 }, async () => {
  await ensureIdle();
  const d = await openDashboard();
  const { page } = d;
  const before = (await rest('GET', '/api/strategy')).json.strategy;
  const others = rig.strategies.filter((s) => s !== before);
  assert.ok(others.length >= 1, 'the rig has more than one strategy');
  const target = others[0];
  await page.selectOption(tid('strategy'), target);
  await until(async () => (await rest('GET', '/api/strategy')).json.strategy === target, 5000, `the server to report ${target}`);
  await waitText(page, 'status-strategy', target);
  // Another client switches: the page's select and badge follow.
  const third = rig.strategies.find((s) => s !== target);
  assert.equal((await rest('PUT', '/api/strategy', { strategy: third })).status, 200);
  await waitText(page, 'status-strategy', third);
  await page.waitForFunction(([sel, v]) => document.querySelector(sel).value === v, [tid('strategy'), third], { timeout: 5000 });
  await rest('PUT', '/api/strategy', { strategy: before });
  await waitText(page, 'status-strategy', before);
  await closeDashboard(d);
});

test('a bad gain is refused with the server message inline; a good one is applied', { timeout: 60000 }, async () => {
  await ensureIdle();
  const d = await openDashboard();
  const { page } = d;
  const gains = (await rest('GET', '/api/gains')).json;
  const strategy = gains.gains.dual ? 'dual' : Object.keys(gains.gains)[0];
  const schema = gains.schema[strategy];
  // The inner proportional gain: nudging it 10 % keeps the rig well inside its stability margin.
  const name = 'kp' in schema ? 'kp' : Object.keys(schema)[0];
  const { min, max } = schema[name];
  const original = gains.gains[strategy][name];
  const bad = Number.isFinite(min) && min > -5 ? -5 : 1e9;
  // What the server says about the bad value (a refused request changes nothing).
  const refusal = await rest('PUT', '/api/gains', { [strategy]: { [name]: bad } });
  assert.equal(refusal.status, 422);
  assert.equal(refusal.json.error.code, 'invalid_gain');
  const message = refusal.json.error.message;

  const input = tid(`gain-${strategy}-${name}`);
  // The active strategy's gains are docked beside the plots; the others are folded below.
  if (!(await page.isVisible(input))) await page.click(`${tid('gains-others')} summary`);
  await page.fill(input, String(bad));
  await page.press(input, 'Enter');
  // The page shows the server's sentence, its code quotes made typographic.
  const said = tid(`gain-msg-${strategy}-${name}`);
  await until(async () => ((await page.textContent(said)) || '').includes(shown(message)), 10000, 'the refusal sentence');
  // The field shows again what the rig runs, and the sentence says so.
  assert.equal(Number(await page.inputValue(input)), original, 'the refused value is put back');
  assert.ok((await page.textContent(tid(`gain-msg-${strategy}-${name}`))).includes(`${name} stays ${original}`));
  assert.equal((await rest('GET', '/api/gains')).json.gains[strategy][name], original, 'the refused value changed nothing');

  const good = original > 0 ? Math.min(original * 1.1, Number.isFinite(max) ? max : Infinity) : (Number.isFinite(min) ? min : 0) + 0.01;
  await page.fill(input, String(good));
  await page.press(input, 'Enter');
  await until(async () => Math.abs((await rest('GET', '/api/gains')).json.gains[strategy][name] - good) < 1e-6 * Math.max(1, Math.abs(good)), 5000, `${strategy}.${name} = ${good} on the server`);
  await waitText(page, `gain-msg-${strategy}-${name}`, 'applied');
  const msg = await page.textContent(tid(`gain-msg-${strategy}-${name}`));
  assert.ok(!msg.includes(shown(message)), 'the refusal message is gone');
  await rest('PUT', '/api/gains', { [strategy]: { [name]: original } });
  await closeDashboard(d);
});

test('e-stop latches during a run and reset clears it', { timeout: 60000 }, async () => {
  await ensureIdle();
  const d = await openDashboard();
  const { page } = d;
  const traj = shortTrajectory(await trajectoryNames(), 30);
  const started = await rest('POST', '/api/run', { trajectory: traj.params ? `${traj.name}:${traj.params}` : traj.name });
  assert.equal(started.status, 202, started.text);
  await waitText(page, 'state', 'running');
  await page.click(tid('estop'));
  await waitText(page, 'state', 'estop');
  assert.ok(await page.isVisible(tid('fault')), 'the fault sentence is shown');
  assert.match(await page.textContent(tid('fault')), /^E-STOP latched.*Clear the cause, then Reset\.$/, 'the operator reads what to do');
  assert.ok(await page.isDisabled(tid('run-start')), 'no run can start while stopped');
  assert.equal((await rest('GET', '/api/status')).json.state, 'estop', 'the server latched the stop');
  await page.click(tid('reset'));
  await waitText(page, 'state', 'idle');
  assert.ok(await page.isHidden(tid('fault')), 'the fault is cleared');
  await closeDashboard(d);
});

test('a comparison with one repeat on a short trajectory fills the results table', { timeout: 180000 }, async () => {
  const d = await openDashboard();
  const { page } = d;
  const traj = shortTrajectory(await trajectoryNames(), 10);
  await page.selectOption(tid('trial-trajectory'), traj.name);
  await page.fill(tid('trial-trajectory-params'), traj.params);
  await page.fill(tid('trial-repeats'), '1');
  for (const s of rig.strategies) await page.check(tid(`trial-strategy-${s}`));
  await page.click(tid('trial-start'));
  await waitText(page, 'trial-msg', /^Trial \d+ /);
  const id = Number(/Trial (\d+)/.exec(await page.textContent(tid('trial-msg')))[1]);
  await waitText(page, 'trial-progress-text', new RegExp(`^trial ${id}: done 100 %$`), 150000);
  await page.waitForFunction(([sel, id]) => document.querySelector(sel).dataset.trialId === String(id) && document.querySelector(`${sel} table`), [tid('trial-results'), id], { timeout: 10000 });

  const doc = (await rest('GET', `/api/trials/${id}`)).json;
  assert.equal(doc.state, 'done');
  assert.deepEqual(Object.keys(doc.result.strategies).sort(), [...rig.strategies].sort(), 'every strategy ran');
  const results = page.locator(tid('trial-results'));
  for (const [s, r] of Object.entries(doc.result.strategies)) {
    for (const [src, axes] of Object.entries(r.metrics)) {
      for (const [axis, m] of Object.entries(axes)) {
        for (const stat of ['max', 'rms']) {
          const cell = results.locator(`tr[data-kind="metrics"][data-strategy="${s}"][data-source="${src}"] td[data-axis="${axis}"][data-stat="${stat}"]`);
          assert.equal((await cell.textContent()).trim(), m[stat].toFixed(2), `${s} ${src} ${axis} ${stat}`);
        }
      }
    }
    if (s !== 'single') {
      const src = Object.keys(r.improvement_pct)[0];
      const axis = Object.keys(r.improvement_pct[src])[0];
      const v = r.improvement_pct[src][axis].rms;
      const cell = results.locator(`tr[data-kind="improvement"][data-strategy="${s}"][data-source="${src}"] td[data-axis="${axis}"][data-stat="rms_pct"]`);
      const text = (await cell.textContent()).trim();
      assert.equal(text, `${v < 0 ? '−' : ''}${Math.abs(v).toFixed(0)} %`, `${s} improvement over single, ${src} ${axis}`);
    }
  }
  // Its samples: a download link that serves the CSV, and a plot of them.
  const href = await page.getAttribute(tid('trial-csv'), 'href');
  const csv = await rest('GET', href);
  assert.equal(csv.status, 200);
  assert.match(csv.headers.get('content-type') || '', /text\/csv/);
  assert.match(csv.text, /^strategy,repeat,t_s,/);
  await page.waitForFunction(() => document.querySelectorAll('[data-testid^="trial-plot-"] canvas').length > 0, null, { timeout: 15000 });
  // It is in the stored list, and opening it from there shows it again.
  await page.waitForSelector(tid(`trial-row-${id}`), { timeout: 5000 });
  await page.click(tid(`trial-open-${id}`));
  await page.waitForFunction(([sel, id]) => document.querySelector(sel).dataset.trialId === String(id), [tid('trial-results'), id], { timeout: 5000 });
  await closeDashboard(d);
});

/**
 * A short built-in trajectory's preview (`pv`, over the rig's task `axes`) and `csvOf(scale)`:
 * it written back as an upload's CSV, its times stretched by `scale`.
 */
async function builtinAsCsv() {
  const builtin = shortTrajectory(await trajectoryNames(), 20);
  const spec = builtin.params ? `${builtin.name}:${builtin.params}` : builtin.name;
  const pv = (await rest('GET', `/api/trajectories/${encodeURIComponent(spec)}`)).json.preview;
  const axes = rig.axes.map((a) => a.name);
  const csvOf = (scale = 1) => [['t_s', ...axes].join(','), ...pv.t_s.map((t, i) => [t * scale, ...axes.map((a) => pv[a][i])].join(','))].join('\n') + '\n';
  return { builtin, pv, axes, csvOf };
}

test('an uploaded CSV trajectory is checked, previewed, selectable and deletable', { timeout: 60000 }, async () => {
  const d = await openDashboard();
  const { page } = d;
  // A reachable trajectory: the preview of a built-in one, written back as CSV.
  const { pv, axes, csvOf } = await builtinAsCsv();
  const csv = csvOf();
  const name = `ui_test_${Date.now() % 100000}`;
  await page.click('.upload summary');
  await page.setInputFiles(tid('trajectory-file'), { name: `${name}.csv`, mimeType: 'text/csv', buffer: Buffer.from(csv) });
  assert.equal(await page.inputValue(tid('trajectory-name')), name, 'the name comes from the file name');
  await page.click(tid('trajectory-upload'));
  await waitText(page, 'upload-msg', new RegExp(`^Uploaded ${name}`));
  assert.equal(await page.inputValue(tid('trajectory')), name, 'the upload is selected');
  assert.ok((await trajectoryNames()).includes(name), 'the server lists it');
  await waitText(page, 'trajectory-info', /uploaded/);

  // An unreachable one: the first task axis pushed far out; the server's sentence is shown.
  const far = [['t_s', ...axes].join(','), ...pv.t_s.map((t, i) => [t, ...axes.map((a, k) => pv[a][i] + (k === 0 ? 5000 : 0))].join(','))].join('\n');
  const refused = await rest('POST', '/api/trajectories', { name: `${name}_far`, csv: far });
  assert.equal(refused.status, 422, refused.text);
  await page.setInputFiles(tid('trajectory-file'), { name: 'far.csv', mimeType: 'text/csv', buffer: Buffer.from(far) });
  await page.fill(tid('trajectory-name'), `${name}_far`);
  await page.click(tid('trajectory-upload'));
  await waitText(page, 'upload-msg', refused.json.error.message);

  // Delete the good one.
  await page.selectOption(tid('trajectory'), name);
  await page.click(tid('trajectory-delete'));
  await waitText(page, 'upload-msg', `Deleted ${name}.`);
  assert.ok(!(await trajectoryNames()).includes(name), 'the server no longer lists it');
  assert.ok(!(await page.$$eval(`${tid('trajectory')} option`, (os) => os.map((o) => o.value))).includes(name));
  await closeDashboard(d);
});

test('an upload under a name that exists is refused with a sentence and changes nothing', { timeout: 60000 }, async () => {
  const d = await openDashboard();
  const { page } = d;
  const { builtin, csvOf } = await builtinAsCsv();
  // One uploaded by another client after the page loaded its list, and a built-in one.
  const name = `ui_dup_${Date.now() % 100000}`;
  const first = await rest('POST', '/api/trajectories', { name, csv: csvOf(1) });
  assert.ok(first.status >= 200 && first.status < 300, first.text);
  const stored = (await rest('GET', `/api/trajectories/${name}`)).text;
  const posts = [];
  page.on('request', (r) => r.method() === 'POST' && r.url().endsWith('/api/trajectories') && posts.push(r.url()));
  await page.click('.upload summary');
  for (const taken of [name, builtin.name]) {
    await page.setInputFiles(tid('trajectory-file'), { name: 'other.csv', mimeType: 'text/csv', buffer: Buffer.from(csvOf(2)) });
    await page.fill(tid('trajectory-name'), taken);
    await page.click(tid('trajectory-upload'));
    await waitText(page, 'upload-msg', `A trajectory named ${taken} exists already: give another name, or delete that one first.`);
    assert.equal(await page.getAttribute(tid('upload-msg'), 'data-kind'), 'error');
  }
  assert.deepEqual(posts, [], 'nothing was uploaded');
  assert.equal((await rest('GET', `/api/trajectories/${name}`)).text, stored, 'the stored trajectory is unchanged');
  assert.equal((await rest('DELETE', `/api/trajectories/${name}`)).status < 300, true);
  await closeDashboard(d);
});

test('without a token the page is read-only, except the e-stop; a wrong token is refused on entry', { timeout: 60000 }, async () => {
  await ensureIdle();
  const d = await openDashboard({ token: null });
  const { page } = d;
  await waitText(page, 'auth-status', 'read-only');
  assert.ok(await page.isVisible(tid('readonly-notice')), 'the read-only notice is shown');
  assert.match(await page.textContent(tid('readonly-notice')), /read-only/i);
  for (const id of ['run-start', 'reset', 'strategy', 'trial-start', 'trajectory-upload']) {
    assert.ok(await page.isDisabled(tid(id)), `${id} is disabled`);
  }
  const n = await page.locator('input[data-testid^="gain-"]').count();
  assert.ok(n > 0, 'gain inputs exist');
  assert.equal(await page.locator('input[data-testid^="gain-"]:disabled').count(), n, 'every gain input is disabled');
  // The e-stop is open to everyone.
  assert.ok(await page.isEnabled(tid('estop')), 'the e-stop is enabled');
  await page.click(tid('estop'));
  await waitText(page, 'state', 'estop');
  await reset();
  await waitText(page, 'state', 'idle');

  // A wrong token is checked on entry (GET /api/auth): said wrong at once, nothing kept, the
  // controls stay locked.
  await page.fill(tid('token-input'), 'not-the-token');
  await page.click(tid('token-save'));
  await waitText(page, 'token-msg', /^Wrong token: the server refused it \(401\)/);
  await waitText(page, 'auth-status', 'read-only');
  assert.ok(await page.isDisabled(tid('run-start')), 'a wrong token unlocks nothing');
  assert.equal(await page.evaluate(() => sessionStorage.length), 0, 'a wrong token is not kept');
  // The right one is accepted and unlocks.
  await page.fill(tid('token-input'), TOKEN);
  await page.click(tid('token-save'));
  await waitText(page, 'auth-status', 'operator');
  await waitText(page, 'token-msg', /^Token accepted by the server/);
  assert.ok(await page.isHidden(tid('readonly-notice')));
  assert.ok(await page.isEnabled(tid('run-start')));
  // Forget: back to read-only.
  await page.click(tid('token-clear'));
  await waitText(page, 'auth-status', 'read-only');
  assert.ok(await page.isDisabled(tid('run-start')));
  await closeDashboard(d);
});
