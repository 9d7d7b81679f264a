// The console as its users meet it (run by tests/tools.rs with dashboard.test.mjs, against a
// MaPaMan-I server): a live step run ends with its numbers and its downloads on the page; a
// trial of the papers' experiment shows the papers' values beside ours and links to every
// figure and download; `#trial=ID` opens a trial; a viewer sees what the operator runs and
// why its controls are disabled; the phone (390×844) has a one-row header with the E-STOP in
// reach and tables that scroll in their box.
//
// Same environment as dashboard.test.mjs (LABCONSOLE_URL, LABCONSOLE_TOKEN, CHROMIUM).

import { test, before, after } from 'node:test';
import assert from 'node:assert/strict';
import { chromium } from 'playwright-core';
import { rest, until, ensureIdle, waitText, launchArgs, openPage, tid } from './helpers.mjs';

const TOKEN = process.env.LABCONSOLE_TOKEN || '';
let browser;

before(async () => {
  browser = await chromium.launch(launchArgs());
});

after(async () => {
  if (browser) await browser.close();
  await ensureIdle().catch(() => {});
});

/** A page signed in with the operator token (or a viewer's without one). */
async function page(opts = {}, { operator = true } = {}) {
  const d = await openPage(browser, opts);
  if (operator) {
    await d.page.fill(tid('token-input'), TOKEN);
    await d.page.click(tid('token-save'));
    await waitText(d.page, 'auth-status', 'operator');
  }
  return d;
}

async function close({ context, errors }) {
  await context.close();
  assert.deepEqual(errors, [], 'the page threw');
}

/** Every link's href answers 200 over REST (with the token). */
async function linksAnswer(p, box) {
  const hrefs = await p.$$eval(`${tid(box)} a[href^="/api/"]`, (as) => as.map((a) => a.getAttribute('href')));
  assert.ok(hrefs.length >= 4, `${box}: ${hrefs}`);
  for (const href of hrefs) {
    const r = await rest('GET', href);
    assert.equal(r.status, 200, `${href}: ${r.text.slice(0, 200)}`);
  }
  return hrefs;
}

test('a live step run ends with its step response, its numbers and its downloads on the page', { timeout: 90000 }, async () => {
  await ensureIdle();
  const d = await page();
  const p = d.page;
  // A heave step (not the default axis), run live from REST: the page follows the rig.
  const started = await rest('POST', '/api/run', { trajectory: 'step:axis=heave_mm,amplitude=6,hold_s=1.5', strategy: 'dual' });
  assert.equal(started.status, 202, started.text);
  const id = started.json.run_id;
  await p.waitForFunction(([sel, v]) => document.querySelector(sel).dataset.runId === v, [tid('last-run'), String(id)], { timeout: 60000 });
  assert.ok(await p.isVisible(tid('last-run')));
  const run = await until(async () => {
    const r = await rest('GET', `/api/runs/${id}`);
    return r.status === 200 && r.json;
  }, 10000, `run ${id} stored`);
  // The step-metrics box shows this run's response, as the server computed it.
  await p.waitForFunction(([sel, v]) => document.querySelector(sel).dataset.runId === v, [tid('step-metrics'), String(id)], { timeout: 10000 });
  const heave = run.step.computed.heave_mm;
  const row = `${tid('step-metrics')} tr[data-source="computed"][data-axis="heave_mm"]`;
  for (const stat of ['amplitude', 'final_value', 'steady_state_error']) {
    const shown = Number((await p.textContent(`${row} td[data-stat="${stat}"]`)).trim().replace('−', '-').split(' ')[0]);
    assert.ok(Math.abs(shown - heave[stat]) <= 0.006 * Math.abs(heave[stat]) + 1e-3, `${stat}: shown ${shown}, REST ${heave[stat]}`);
  }
  if (heave.reason) assert.ok((await p.textContent(tid('step-metrics'))).includes(heave.reason.slice(0, 30)));
  // The card's links: samples and figures of the stored run.
  const hrefs = await linksAnswer(p, 'last-run-links');
  // MaPaMan-I: the run's backlash estimate from its kept samples, as REST gives it.
  assert.ok(hrefs.includes(`/api/identify/backlash?run=${id}`), `${hrefs}`);
  const bl = await rest('GET', `/api/identify/backlash?run=${id}`);
  assert.equal(bl.json.source, `run ${id}`);
  assert.equal(bl.json.samples, run.samples);
  await close(d);
});

test('a trial of the papers’ ride shows their values in brackets and links to every figure and download', { timeout: 180000 }, async () => {
  await ensureIdle();
  const q = await rest('POST', '/api/trials', { trajectory: 'bicycle8', strategies: ['single', 'dual'], repeats: 1 });
  assert.equal(q.status, 202, q.text);
  const id = q.json.id;
  const doc = await until(async () => {
    const r = (await rest('GET', `/api/trials/${id}`)).json;
    return r && ['done', 'failed'].includes(r.state) && r;
  }, 150000, `trial ${id} done`);
  assert.equal(doc.state, 'done', JSON.stringify(doc.error));
  const paper = doc.result.strategies.single.paper;
  assert.ok(paper && paper.computed && Number.isFinite(paper.computed.roll_deg.max), JSON.stringify(doc.result.strategies.single));
  // `#trial=ID` opens it in a fresh page: a link one can share.
  const d = await openPage(browser);
  const p = d.page;
  await p.goto(`${process.env.LABCONSOLE_URL.replace(/\/+$/, '')}/#trial=${id}`);
  await p.waitForFunction(([sel, v]) => document.querySelector(sel).dataset.trialId === v, [tid('trial-results'), String(id)], { timeout: 20000 });
  assert.ok(await p.isVisible(tid('paper-values')));
  const cell = `${tid('trial-results')} tr[data-kind="metrics"][data-strategy="single"][data-source="computed"] td[data-axis="roll_deg"][data-stat="max"] .paper-value`;
  assert.equal(Number(await p.getAttribute(cell, 'data-paper')), paper.computed.roll_deg.max, 'the paper’s max roll error of the single loop');
  const hrefs = await linksAnswer(p, 'trial-downloads');
  for (const want of ['samples.csv', 'samples.parquet', 'recording.mcap', 'plot.svg', 'plot.png']) assert.ok(hrefs.some((h) => h.includes(want)), `${want} in ${hrefs}`);
  // Repeats are counted from 0 on the page, as in the API.
  assert.equal(await p.textContent(`${tid('trial-repeat')} option`), 'repeat 0');
  await close(d);
});

test('a viewer sees what the operator runs, and its disabled controls say why', { timeout: 60000 }, async () => {
  await ensureIdle();
  const viewer = await page({}, { operator: false });
  const p = viewer.page;
  const why = (await p.textContent(tid('readonly-notice'))).trim();
  assert.match(why, /read-only/i);
  assert.equal(await p.getAttribute(tid('run-start'), 'title'), why, 'the disabled Run says why');
  assert.ok(await p.isDisabled(tid('run-start')));
  const started = await rest('POST', '/api/run', { trajectory: 'sine:axis=pitch_deg,amplitude=2,freq_hz=0.5,cycles=3' });
  assert.equal(started.status, 202, started.text);
  await p.waitForFunction((sel) => /sine:axis=pitch_deg/.test(document.querySelector(sel).textContent), tid('run-now'), { timeout: 10000 });
  assert.match(await p.textContent(tid('run-now')), new RegExp(`run ${started.json.run_id}`));
  // An e-stop says to a viewer that it is one and who resets it, not to press a disabled Reset.
  await rest('POST', '/api/estop');
  await p.waitForFunction((sel) => /^E-STOP latched/.test(document.querySelector(sel).textContent), tid('fault'), { timeout: 10000 });
  assert.match(await p.textContent(tid('fault')), /The operator resets it once the cause is cleared\.$/);
  await ensureIdle();
  await p.waitForFunction((sel) => document.querySelector(sel).hidden, tid('run-now'), { timeout: 10000 });
  await close(viewer);
});

test('on a phone (390×844) the header is one row with the E-STOP in reach, and tables scroll in their box', { timeout: 60000 }, async () => {
  await ensureIdle();
  const d = await page({ width: 390, height: 844 });
  const p = d.page;
  const bar = await p.locator('header.topbar').boundingBox();
  assert.ok(bar.height <= 64, `the header is ${bar.height} px tall`);
  const estop = await p.locator(tid('estop')).boundingBox();
  assert.ok(estop.x >= 0 && estop.x + estop.width <= 390 && estop.y + estop.height <= bar.y + bar.height, `E-STOP at ${JSON.stringify(estop)}`);
  // It stays in reach when the page is scrolled.
  await p.evaluate(() => window.scrollTo(0, document.body.scrollHeight));
  const after = await p.locator(tid('estop')).boundingBox();
  assert.ok(after.y >= 0 && after.y + after.height <= 844, `E-STOP after scrolling at ${JSON.stringify(after)}`);
  // The page itself never scrolls sideways; a wide table scrolls in its own box.
  const wide = await p.evaluate(() => document.documentElement.scrollWidth);
  assert.ok(wide <= 391, `the page is ${wide} px wide`);
  for (const box of ['trial-results', 'step-metrics']) {
    const ox = await p.$eval(tid(box), (el) => getComputedStyle(el).overflowX);
    assert.equal(ox, 'auto', `${box} scrolls sideways`);
  }
  await close(d);
});

test('a frequency response from the tuning dock draws its Bode view and says its margins', { timeout: 90000 }, async () => {
  await ensureIdle();
  const d = await page();
  const p = d.page;
  await p.click(`${tid('bode')} summary`);
  await p.selectOption(tid('bode-joint'), '2');
  await p.click(tid('bode-start'));
  await p.waitForFunction((sel) => document.querySelector(sel).dataset.jobId, tid('bode-plot'), { timeout: 60000 });
  const id = Number(await p.getAttribute(tid('bode-plot'), 'data-job-id'));
  const job = (await rest('GET', `/api/identify/frequency/${id}`)).json;
  assert.equal(job.state, 'done');
  assert.equal(job.result.joint, 2);
  assert.ok(await p.isVisible(tid('bode-magnitude')) && await p.isVisible(tid('bode-phase')));
  assert.match(await p.textContent(tid('margins')), /PM .* GM .* bandwidth/);
  assert.ok((await p.textContent(tid('suggested-gains'))).trim().length > 10);
  await close(d);
});
