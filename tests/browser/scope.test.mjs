// Real-browser tests of the dashboard as a scope and a tuner (issue "The dashboard as a scope
// and a tuner"): the shared cursor and its read-out, tick labels, markers, a stored trial drawn
// on the live axes, an e-stop that keeps the measured traces, the step response and its
// metrics, gains diff and undo, a trial with the current gains, the backlash estimate after a
// live run, zoom and back to live, the 400 px layout.
//
// Same environment as dashboard.test.mjs (LABCONSOLE_URL, LABCONSOLE_TOKEN, CHROMIUM,
// LABCONSOLE_SCREENSHOT_DIR for the tuning and 400 px pictures).

import { test, before, after } from 'node:test';
import assert from 'node:assert/strict';
import { tmpdir } from 'node:os';
import { join } from 'node:path';
import { chromium } from 'playwright-core';
import { rest, until, ensureIdle, waitText, launchArgs, openPage, shortSpec, sleep, tid, reset } from './helpers.mjs';

const TOKEN = process.env.LABCONSOLE_TOKEN || '';
const SHOTS = process.env.LABCONSOLE_SCREENSHOT_DIR || tmpdir();

let browser;
let rig;

before(async () => {
  rig = (await rest('GET', '/api/rig')).json;
  browser = await chromium.launch(launchArgs());
});

after(async () => {
  if (browser) await browser.close();
  await ensureIdle().catch(() => {});
});

async function open({ width = 1400, height = 1000, token = TOKEN } = {}) {
  const { page, context, errors } = await openPage(browser, { width, height });
  await page.waitForFunction(() => window.labconsole && window.labconsole.S.rig && window.labconsole.S.gains && window.labconsole.scope.all.length > 0, null, { timeout: 10000 });
  if (token) {
    await page.fill(tid('token-input'), token);
    await page.click(tid('token-save'));
    await waitText(page, 'auth-status', 'operator');
  }
  return { page, context, errors };
}

async function close({ context, errors }) {
  await context.close();
  assert.deepEqual(errors, [], 'the page threw');
}

/** A finished one-repeat trial of `strategy` on a short trajectory, queued over REST. */
async function storedTrial(strategy, extra = {}) {
  const spec = await shortSpec(10);
  const q = await rest('POST', '/api/trials', { trajectory: spec, strategy, repeats: 1, seed: 3, on: 'sim', ...extra });
  assert.equal(q.status, 202, q.text);
  await until(async () => (await rest('GET', `/api/trials/${q.json.id}`)).json.state === 'done', 120000, `trial ${q.json.id} to finish`);
  return q.json.id;
}

/** Points the mouse at the middle of a chart's plotting area. */
async function hover(page, testid, fx = 0.5) {
  const box = await page.locator(`${tid(testid)} .u-over`).boundingBox();
  await page.mouse.move(box.x + box.width * fx, box.y + box.height / 2);
}

test('one cursor for every plot, with a read-out of every trace; ticks at 1/2/5 steps with distinct labels', { timeout: 60000 }, async () => {
  await ensureIdle();
  const d = await open();
  const { page } = d;
  await page.waitForFunction(() => window.labconsole.scope.charts.tracking.every((c) => c.u.data[0].length > 20), null, { timeout: 10000 });
  const first = `plot-tracking-${rig.axes[0].name}`;
  await hover(page, first, 0.6);
  await page.waitForFunction((sel) => document.querySelector(sel).dataset.active === 'true', tid('cursor-readout'), { timeout: 5000 });
  const ro = await page.evaluate(() => {
    const box = document.querySelector('[data-testid="cursor-readout"]');
    const charts = window.labconsole.scope.all.filter((c) => c.series && c.series.length && c.u && window.getComputedStyle(c.root).display !== 'none');
    return {
      t: Number(box.dataset.t),
      shown: [...box.querySelectorAll('.ro-chart')].map((e) => e.dataset.chart),
      values: [...box.querySelectorAll('.ro-v')].map((e) => e.textContent),
      charts: charts.map((c) => c.root.dataset.testid),
      // The cursor is shared: every chart's cursor is at the same run time.
      xs: window.labconsole.scope.charts.tracking.concat(window.labconsole.scope.charts.error.filter((c) => c.u)).map((c) => (c.u.cursor.left >= 0 ? c.u.posToVal(c.u.cursor.left, 'x') : null)),
    };
  });
  assert.ok(Number.isFinite(ro.t), `the read-out has a time (${ro.t})`);
  assert.deepEqual(ro.shown.sort(), ro.charts.sort(), 'the read-out has every chart');
  assert.ok(ro.values.length >= ro.charts.length, 'a value per trace');
  assert.ok(ro.values.filter((v) => /-?\d/.test(v)).length >= rig.axes.length, `numbers under the cursor: ${ro.values}`);
  for (const x of ro.xs) assert.ok(x != null && Math.abs(x - ro.t) < 0.05 * 10, `every chart's cursor at ${ro.t} (${ro.xs})`);
  // Legends carry values.
  const legends = await page.$$eval(`${tid('plot-tracking')} .scope-val`, (els) => els.map((e) => e.textContent));
  assert.ok(legends.length >= rig.axes.length && legends.every((v) => v !== ''), `legend values ${legends}`);
  // Ticks: steps of 1, 2 or 5 × 10^k, labels all different, at least two per axis.
  const axes = await page.evaluate(() =>
    window.labconsole.scope.all
      .filter((c) => c.u)
      .flatMap((c) => c.u.axes.map((a, i) => ({ chart: c.root.dataset.testid, i, splits: a._splits || [], values: a._values || [] }))),
  );
  for (const a of axes) {
    assert.ok(a.splits.length >= 2, `${a.chart} axis ${a.i} has ${a.splits.length} ticks`);
    assert.equal(new Set(a.values).size, a.values.length, `${a.chart} axis ${a.i} labels ${a.values} are distinct`);
    const step = a.splits[1] - a.splits[0];
    const m = step / 10 ** Math.floor(Math.log10(step) + 1e-9);
    assert.ok([1, 2, 5].some((k) => Math.abs(m - k) < 1e-6), `${a.chart} axis ${a.i} step ${step}`);
    for (let k = 0; k < a.values.length; k++) assert.ok(Math.abs(Number(a.values[k]) - a.splits[k]) <= step / 2, `${a.chart} axis ${a.i}: label ${a.values[k]} for ${a.splits[k]}`);
  }
  await close(d);
});

test('a strategy change puts a marker on the live plots', { timeout: 60000 }, async () => {
  await ensureIdle();
  const d = await open();
  const { page } = d;
  const before = (await rest('GET', '/api/strategy')).json.strategy;
  const other = rig.strategies.find((s) => s !== before);
  await sleep(500);
  assert.equal((await rest('PUT', '/api/strategy', { strategy: other })).status, 200);
  await page.waitForFunction((o) => window.labconsole.scope.markers.some((m) => m.kind === 'strategy' && m.label.includes(o)), other, { timeout: 5000 });
  await page.waitForFunction(() => window.labconsole.scope.charts.tracking.every((c) => Number(c.root.dataset.markers) >= 1), null, { timeout: 5000 });
  await rest('PUT', '/api/strategy', { strategy: before });
  await close(d);
});

test('a stored trial’s strategy and repeat drawn on the live axes', { timeout: 180000 }, async () => {
  await ensureIdle();
  const strategy = rig.strategies[0];
  const id = await storedTrial(strategy);
  const d = await open();
  const { page } = d;
  await page.click(tid('trial-refresh'));
  const value = `trial:${id}:${strategy}:0`;
  await page.waitForSelector(`${tid('overlay-select')} option[value="${value}"]`, { state: 'attached', timeout: 10000 });
  await page.selectOption(tid('overlay-select'), value);
  await page.waitForFunction(() => window.labconsole.scope.charts.tracking.every((c) => c.root.dataset.ref === 'true'), null, { timeout: 10000 });
  // Start a run: the reference is drawn at the live chart's own run times.
  const run = await rest('POST', '/api/run', { trajectory: await shortSpec(10) });
  assert.equal(run.status, 202, run.text);
  await page.waitForFunction(() => {
    const c = window.labconsole.scope.charts.tracking[0];
    return c.u.data[1 + c.series.length].filter((v) => v != null).length > 20;
  }, null, { timeout: 20000 });
  const label = await page.evaluate(() => window.labconsole.scope.charts.tracking[0].ref.label);
  assert.match(label, new RegExp(`trial ${id} · ${strategy} · repeat 1`));
  await rest('POST', '/api/run/stop');
  await close(d);
});

test('an e-stop keeps the measured traces; the desired shows the hold target; the drives are said to hold', { timeout: 60000 }, async () => {
  await ensureIdle();
  const d = await open();
  const { page } = d;
  const run = await rest('POST', '/api/run', { trajectory: await shortSpec(30) });
  assert.equal(run.status, 202, run.text);
  await waitText(page, 'state', 'running');
  await sleep(2500);
  await page.click(tid('estop'));
  await waitText(page, 'state', 'estop');
  const t0 = await page.evaluate(() => window.labconsole.scope.ring.lastT);
  await page.waitForFunction((t) => window.labconsole.scope.ring.lastT > t + 1.5, t0, { timeout: 10000 });
  const v = await page.evaluate((t) => {
    const sc = window.labconsole.scope;
    const s = { x: new Float64Array(0), ys: [] };
    const keys = sc.charts.tracking.flatMap((c) => c.series.map((x) => x.key));
    const n = sc.ring.copyWindow(keys, t + 0.5, sc.ring.lastT, s);
    const finite = keys.map((k, j) => s.ys[j].subarray(0, n).filter(Number.isFinite).length);
    const volts = sc.charts.volts[0];
    return { n, keys, finite, note: volts ? volts.noteEl.textContent : '', u: volts ? volts.lastValues() : [] };
  }, t0);
  assert.ok(v.n > 50, `samples after the stop (${v.n})`);
  v.keys.forEach((k, j) => assert.ok(v.finite[j] > 0.9 * v.n, `${k} keeps drawing in e-stop (${v.finite[j]} of ${v.n})`));
  assert.match(v.note, /hold|de-energised/, 'the voltage plot says what the drives do');
  await reset();
  await waitText(page, 'state', 'idle');
  await close(d);
});

test('gains: nudge, the diff against the defaults, undo', { timeout: 60000 }, async () => {
  await ensureIdle();
  const d = await open();
  const { page } = d;
  const g0 = (await rest('GET', '/api/gains')).json;
  const s = g0.active;
  const name = 'kp' in g0.gains[s] ? 'kp' : Object.keys(g0.gains[s])[0];
  const orig = g0.gains[s][name];
  const def = g0.schema[s][name].default;
  assert.equal(orig, def, 'the test starts from the defaults');
  // The dock is beside the plots: the active strategy's gains are visible without scrolling.
  const dock = await page.locator(tid(`gain-${s}-${name}`)).boundingBox();
  assert.ok(dock && dock.y < 1000, `the active gains are in view (${dock && dock.y})`);
  await waitText(page, 'gains-diff', new RegExp(`^${s}: the rig's defaults$`));
  await page.click(tid(`gain-up-${s}-${name}`));
  await until(async () => (await rest('GET', '/api/gains')).json.gains[s][name] > orig, 5000, `${s}.${name} nudged up`);
  const nudged = (await rest('GET', '/api/gains')).json.gains[s][name];
  assert.ok(Math.abs(nudged / orig - 1.1) < 0.01, `a 10 % nudge (${orig} → ${nudged})`);
  await page.waitForFunction((sel) => document.querySelector(sel).dataset.count === '1', tid('gains-diff'), { timeout: 5000 });
  assert.match(await page.textContent(tid("gains-diff")), new RegExp(`${name} .*← .*\\+10(\\.0+)? %`));
  await page.click(tid('gains-undo'));
  await until(async () => (await rest('GET', '/api/gains')).json.gains[s][name] === orig, 5000, `${s}.${name} back to ${orig}`);
  await page.waitForFunction((sel) => document.querySelector(sel).dataset.count === '0', tid('gains-diff'), { timeout: 5000 });
  assert.ok(await page.isDisabled(tid('gains-undo')), 'nothing left to undo');
  await close(d);
});

test('a trial runs with the current gains by default and shows the gains it used', { timeout: 180000 }, async () => {
  await ensureIdle();
  const d = await open();
  const { page } = d;
  const g0 = (await rest('GET', '/api/gains')).json;
  const s = g0.active;
  const name = 'kp' in g0.gains[s] ? 'kp' : Object.keys(g0.gains[s])[0];
  const orig = g0.gains[s][name];
  const changed = Number((orig * 1.05).toPrecision(4));
  await page.fill(tid(`gain-${s}-${name}`), String(changed));
  await page.press(tid(`gain-${s}-${name}`), 'Enter');
  await until(async () => (await rest('GET', '/api/gains')).json.gains[s][name] === changed, 5000, `${s}.${name} = ${changed}`);
  assert.equal(await page.inputValue(tid('trial-gains-from')), 'live', 'the current gains by default');
  const spec = await shortSpec(10);
  const [name0, params] = spec.includes(':') ? [spec.slice(0, spec.indexOf(':')), spec.slice(spec.indexOf(':') + 1)] : [spec, ''];
  await page.selectOption(tid('trial-trajectory'), name0);
  await page.fill(tid('trial-trajectory-params'), params);
  await page.fill(tid('trial-repeats'), '1');
  for (const x of rig.strategies) if (x !== s) await page.uncheck(tid(`trial-strategy-${x}`));
  await page.check(tid(`trial-strategy-${s}`));
  await page.click(tid('trial-start'));
  await waitText(page, 'trial-msg', /^Trial \d+ /);
  const id = Number(/Trial (\d+)/.exec(await page.textContent(tid('trial-msg')))[1]);
  await waitText(page, 'trial-progress-text', new RegExp(`^trial ${id}: done 100 %$`), 150000);
  const used = (await rest('GET', `/api/trials/${id}`)).json.request.gains[s][name];
  assert.equal(used, changed, 'the server ran it with the changed gain');
  await page.waitForSelector(`${tid('trial-gains')} tr[data-strategy="${s}"] .tg[data-gain="${name}"]`, { timeout: 10000 });
  const shown = await page.getAttribute(`${tid('trial-gains')} tr[data-strategy="${s}"] .tg[data-gain="${name}"]`, 'data-value');
  assert.equal(Number(shown), changed, 'the page shows the gain the trial used');
  assert.match(await page.textContent(tid('trial-gains')), /current|console/);
  await rest('PUT', '/api/gains', { [s]: { [name]: orig } });
  await close(d);
});

// The server under test simulates a plant with 1.2° of backlash (`--preset paper --set
// backlash_deg=1.2`, tests/tools.rs): a heave sine reverses every joint's load.
const BACKLASH_DEG = Number(process.env.LABCONSOLE_BACKLASH_DEG || 1.2);

// Before the step test: its picture of the dock shows this run's estimate.
test('after a live run the backlash estimate per joint, within 25 % of the plant’s; a joint never reversed said not observable', { timeout: 120000 }, async () => {
  await ensureIdle();
  const d = await open();
  const { page } = d;
  await page.waitForFunction((sel) => document.querySelector(sel).dataset.state, tid('backlash-estimate'), { timeout: 10000 });
  const run = await rest('POST', '/api/run', { trajectory: 'sine:axis=heave_mm,amplitude=20,freq_hz=0.25,cycles=3' });
  assert.equal(run.status, 202, run.text);
  const id = run.json.run_id;
  await waitText(page, 'state', 'running', 10000);
  // The estimate of this run, once its `run` end frame arrived.
  await page.waitForFunction(([sel, src]) => document.querySelector(sel).dataset.source === src, [tid('backlash-estimate'), `live run ${id}`], { timeout: 90000 });
  const joints = await page.$$eval(`${tid('backlash-estimate')} li[data-joint]`, (els) =>
    els.map((e) => ({ joint: e.dataset.joint, observable: e.dataset.observable, b: Number(e.dataset.backlashDeg), u: Number(e.dataset.uncertaintyDeg), text: e.querySelector('.bl-value').textContent })),
  );
  const rest_ = (await rest('GET', '/api/identify/backlash')).json;
  assert.equal(rest_.source, `live run ${id}`);
  assert.equal(joints.length, 3, `three joints shown: ${JSON.stringify(joints)}`);
  for (const [k, j] of joints.entries()) {
    assert.equal(j.observable, 'true', `joint ${j.joint} observable`);
    assert.ok(Math.abs(j.b - BACKLASH_DEG) <= 0.25 * BACKLASH_DEG, `joint ${j.joint}: ${j.b}° within 25 % of ${BACKLASH_DEG}°`);
    const r = rest_.joints[k];
    assert.equal(j.text, `${r.backlash_deg.toFixed(2)}° ± ${r.uncertainty_deg.toFixed(2)}°`, `joint ${j.joint} as the server says`);
  }
  // A joint whose load never reversed comes as `observable: false` with null values (API.md):
  // the server's answer with joint 2 made so, and the page reloaded (it asks on load).
  await page.route('**/api/identify/backlash', async (route) => {
    const doc = await (await route.fetch()).json();
    Object.assign(doc.joints[1], { observable: false, backlash_deg: null, uncertainty_deg: null, lost_motion_deg: null, reversals: 0 });
    await route.fulfill({ json: doc });
  });
  await page.reload();
  await page.waitForFunction((sel) => document.querySelectorAll(`${sel} li[data-joint]`).length === 3, tid('backlash-estimate'), { timeout: 15000 });
  const shown = await page.$$eval(`${tid('backlash-estimate')} li[data-joint] .bl-value`, (els) => els.map((e) => e.textContent));
  assert.equal(shown[1], 'not observable (load never reversed)');
  assert.match(shown[0], /^\d+\.\d\d° ± \d+\.\d\d°$/);
  assert.match(shown[2], /^\d+\.\d\d° ± \d+\.\d\d°$/);
  await close(d);
});

test('the default step with its rise, overshoot and settling per axis, as the server computed them', { timeout: 180000 }, async () => {
  await ensureIdle();
  const d = await open();
  const { page } = d;
  // Double-dual, the strategy with integral action: on the calibrated plant the PD loops
  // (single, dual) stall short of 90 % of the 5° step against the link friction, so their rise
  // time is none (shown "not reached"); double-dual's integral reaches the target.
  const before = (await rest('GET', '/api/strategy')).json.strategy;
  assert.equal((await rest('PUT', '/api/strategy', { strategy: 'double-dual' })).status, 200);
  await page.waitForFunction(([sel, v]) => document.querySelector(sel).value === v, [tid('strategy'), 'double-dual'], { timeout: 10000 });
  await page.click(tid('step-run'));
  await page.waitForSelector(`${tid('step-metrics')} table tbody tr`, { timeout: 150000 });
  const id = Number(await page.getAttribute(tid('step-metrics'), 'data-trial-id'));
  const doc = (await rest('GET', `/api/trials/${id}`)).json;
  assert.match(doc.request.trajectory, /^step/);
  assert.deepEqual(doc.request.strategies, ['double-dual']);
  const step = doc.runs[0].step;
  assert.ok(step && Object.keys(step).length, `the run's step metrics over REST: ${JSON.stringify(doc.runs[0])}`);
  for (const [src, axes] of Object.entries(step)) {
    for (const [axis, m] of Object.entries(axes)) {
      const row = `${tid('step-metrics')} tr[data-source="${src}"][data-axis="${axis}"]`;
      assert.ok(Number.isFinite(m.rise_s) && m.rise_s > 0, `${src} ${axis} rise ${m.rise_s}`);
      assert.ok(m.overshoot_pct >= 0, `${src} ${axis} overshoot ${m.overshoot_pct}`);
      // Each number as the server computed it, to the digits shown (a missing one says so).
      for (const [stat, none] of [['amplitude', '–'], ['rise_s', 'not reached'], ['overshoot_pct', '–'], ['settling_s', 'not settled']]) {
        const shown = (await page.textContent(`${row} td[data-stat="${stat}"]`)).trim();
        const want = m[stat];
        if (want == null) {
          assert.equal(shown, none, `${src} ${axis} ${stat}: none`);
          continue;
        }
        const v = Number(shown.replace('−', '-').split(' ')[0]);
        assert.ok(Math.abs(v - want) <= 0.006 * Math.abs(want) + 1e-3, `${src} ${axis} ${stat} shown "${shown}", REST ${want}`);
      }
    }
  }
  // The dock's backlash line has its answer (the last live run's estimate) before the picture.
  await page.waitForFunction((sel) => document.querySelector(sel).dataset.state, tid('backlash-estimate'), { timeout: 10000 });
  await page.screenshot({ path: join(SHOTS, 'labconsole-tuning.png'), clip: { x: 0, y: 0, width: 1400, height: 1000 } });
  assert.equal((await rest('PUT', '/api/strategy', { strategy: before })).status, 200);
  await close(d);
});

test('at 400 px: state, e-stop and plots first, controls below; the trials table scrolls', { timeout: 60000 }, async () => {
  await ensureIdle();
  const d = await open({ width: 400, height: 850 });
  const { page } = d;
  const y = async (sel) => (await page.locator(sel).first().boundingBox()).y;
  const estop = await page.locator(tid('estop')).boundingBox();
  assert.ok(estop.y + estop.height <= 850 && estop.x + estop.width <= 400, 'the e-stop is on screen');
  assert.ok(await page.isVisible(tid('state')), 'the state is on screen');
  const plots = await y(tid('plot-tracking'));
  assert.ok(plots < (await y(tid('token-form'))), 'plots before the token form');
  assert.ok(plots < (await y(tid('run-start'))), 'plots before the run controls');
  // Nothing wider than the screen but the trials table, which scrolls inside its box.
  const widths = await page.evaluate(() => ({ doc: document.documentElement.scrollWidth, wrap: (() => { const w = document.querySelector('.trial-list-wrap'); return { client: w.clientWidth, scroll: w.scrollWidth, overflow: getComputedStyle(w).overflowX, right: w.getBoundingClientRect().right }; })() }));
  assert.ok(widths.doc <= 400, `the page is not wider than the screen (${widths.doc})`);
  assert.equal(widths.wrap.overflow, 'auto');
  assert.ok(widths.wrap.right <= 400, 'the table box fits the screen');
  await page.screenshot({ path: join(SHOTS, 'labconsole-400px.png') });
  await close(d);
});

test('zooming changes the time axis and says the plots are not live; back to live follows again', { timeout: 60000 }, async () => {
  await ensureIdle();
  const d = await open();
  const { page } = d;
  await page.waitForFunction(() => window.labconsole.scope.charts.tracking.every((c) => c.u.data[0].length > 20), null, { timeout: 10000 });
  const xRange = () => page.evaluate(() => {
    const u = window.labconsole.scope.charts.tracking[0].u;
    return [u.scales.x.min, u.scales.x.max];
  });
  // Following: the axis moves on by itself.
  const live0 = await xRange();
  await page.waitForFunction((m) => window.labconsole.scope.charts.tracking[0].u.scales.x.max > m + 0.5, live0[1], { timeout: 10000 });
  assert.ok(await page.isHidden(tid('scope-live')), 'no "Back to live" while live');
  // A drag across the middle of the first chart zooms to what it spans.
  const box = await page.locator(`${tid(`plot-tracking-${rig.axes[0].name}`)} .u-over`).boundingBox();
  const y = box.y + box.height / 2;
  await page.mouse.move(box.x + box.width * 0.3, y);
  await page.mouse.down();
  await page.mouse.move(box.x + box.width * 0.5, y, { steps: 5 });
  await page.mouse.move(box.x + box.width * 0.6, y, { steps: 5 });
  await page.mouse.up();
  await waitText(page, 'scope-note', /^zoomed: /, 5000);
  assert.ok(await page.isVisible(tid('scope-live')), '"Back to live" is offered');
  const z = await xRange();
  const span = (r) => r[1] - r[0];
  assert.ok(span(z) < 0.5 * span(live0), `the window narrows (${span(live0).toFixed(2)} s → ${span(z).toFixed(2)} s)`);
  // Zoomed, the axis stays put while the data goes on.
  const batches = await page.evaluate(() => window.labconsole.scope.batches);
  await page.waitForFunction((n) => window.labconsole.scope.batches > n + 10, batches, { timeout: 10000 });
  assert.deepEqual(await xRange(), z, 'the zoomed axis does not follow');
  // The wheel zooms out about the cursor.
  await page.mouse.move(box.x + box.width * 0.5, y);
  await page.mouse.wheel(0, 200);
  await page.waitForFunction((s) => { const x = window.labconsole.scope.charts.tracking[0].u.scales.x; return x.max - x.min > s * 1.1; }, span(z), { timeout: 5000 });
  await waitText(page, 'scope-note', /^zoomed: /);
  // Back to live: the full window, following the newest data again.
  await page.click(tid('scope-live'));
  await waitText(page, 'scope-note', '');
  assert.ok(await page.isHidden(tid('scope-live')));
  const l1 = await xRange();
  assert.ok(Math.abs(span(l1) - span(live0)) < 0.05 * span(live0), `the live window again (${span(l1).toFixed(2)} s)`);
  await page.waitForFunction((m) => window.labconsole.scope.charts.tracking[0].u.scales.x.max > m + 0.5, l1[1], { timeout: 10000 });
  await close(d);
});
