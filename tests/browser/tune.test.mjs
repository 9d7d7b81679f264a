// Real-browser test of the tuning dock's "Tune" action (issue 13): a tuning of the active
// strategy started from the page, its queued/running state, the objective before and after and
// the held-out check as the server computed them, a refused request's sentence, "Apply tuned gains" onto the live rig, and a
// viewer without the token who sees the result with apply disabled.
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
});

async function open(token) {
  const { page, context, errors } = await openPage(browser);
  await page.waitForFunction(() => window.labconsole && window.labconsole.S.gains, null, { timeout: 10000 });
  if (token) {
    await page.fill(tid('token-input'), token);
    await page.click(tid('token-save'));
    await waitText(page, 'auth-status', 'operator');
  }
  return { page, context, errors };
}

/** The number a result cell shows ("–" is null). */
async function shown(page, sel) {
  const t = (await page.textContent(sel)).trim();
  return t === '–' ? null : Number(t.replace('−', '-'));
}

const near = (a, b) => (a == null || b == null ? a === b : Math.abs(a - b) <= 0.006 * Math.abs(b) + 1e-6);

test('a refused tuning shows the server’s sentence and queues nothing', { timeout: 60000 }, async () => {
  const d = await open(TOKEN);
  const { page } = d;
  try {
    const n = (await rest('GET', '/api/tunes')).json.tunes.length;
    await page.fill(tid('tune-robust'), 'backlash=1..2');
    await page.click(tid('tune-start'));
    await waitText(page, 'tune-msg', /^robust: ‘backlash’ is not a plant parameter/);
    assert.equal((await rest('GET', '/api/tunes')).json.tunes.length, n, 'nothing queued');
    await page.fill(tid('tune-iterations'), '51');
    await page.fill(tid('tune-robust'), 'backlash_deg=0.5..2');
    await page.click(tid('tune-start'));
    await waitText(page, 'tune-msg', /iterations must be between 1 and 50/);
    assert.equal((await rest('GET', '/api/tunes')).json.tunes.length, n, 'nothing queued');
  } finally {
    await d.context.close();
  }
  assert.deepEqual(d.errors, [], 'the page threw');
});

test('tune from the page, see the objective and the held-out check, apply; a viewer cannot apply', { timeout: 180000 }, async () => {
  await ensureIdle();
  const g0 = (await rest('GET', '/api/gains')).json;
  const s = g0.active;
  const op = await open(TOKEN);
  const { page } = op;
  try {
    // Every state the result box passes through, from the click on.
    await page.evaluate((sel) => {
      const box = document.querySelector(sel);
      window.tuneStates = [];
      new MutationObserver(() => window.tuneStates.push(box.dataset.state)).observe(box, { attributes: true, attributeFilter: ['data-state'] });
    }, tid('tune-result'));
    if (!(await rest('GET', '/api/tunes')).json.tunes.length) {
      assert.ok(await page.isDisabled(tid('tune-apply')), 'nothing to apply before a tuning');
    }
    await page.click(tid('tune-start'));
    await page.waitForFunction((sel) => document.querySelector(sel).dataset.state === 'done', tid('tune-result'), { timeout: 150000 });
    const states = await page.evaluate(() => window.tuneStates);
    assert.equal(states[0], 'queued', `the page said queued first: ${states}`);
    const id = Number(await page.getAttribute(tid('tune-result'), 'data-tune-id'));
    const doc = (await rest('GET', `/api/tunes/${id}`)).json;
    assert.equal(doc.state, 'done', JSON.stringify(doc));
    const r = doc.result;
    assert.equal(r.strategy, s);
    assert.match(r.trajectory, /^step/);
    // Before and after, over the search's variants and the held-out ones, as the server says.
    const box = tid('tune-result');
    for (const [stat, before, after] of [
      ['objective', r.before, r.after],
      ['held_out', r.held_out.before, r.held_out.after],
    ]) {
      const b = await shown(page, `${box} tr[data-stat="${stat}"] td[data-v="before"]`);
      const a = await shown(page, `${box} tr[data-stat="${stat}"] td[data-v="after"]`);
      assert.ok(near(b, before) && near(a, after), `${stat}: shown ${b} → ${a}, REST ${before} → ${after}`);
    }
    const tuned = Object.fromEntries(Object.entries(r.gains).map(([k, g]) => [k, g.tuned]));
    assert.ok(
      Object.entries(r.gains).some(([, g]) => Math.abs(g.tuned - g.start) > 1e-9 * Math.abs(g.start)),
      `the search moved a gain (else applying proves nothing): ${JSON.stringify(r.gains)}`,
    );
    for (const [k, v] of Object.entries(tuned)) {
      const cell = await shown(page, `${box} tr[data-gain="${k}"] td[data-v="tuned"]`);
      assert.ok(near(cell, v), `${k} shown ${cell}, tuned ${v}`);
    }
    // Apply: the live gains are the tuned gains, and the gains panel shows them.
    await page.click(tid('tune-apply'));
    await waitText(page, 'tune-msg', /^Applied/);
    // GET /api/gains gives each gain to 6 decimals (server/src/wire/mod.rs).
    const live = (await rest('GET', '/api/gains')).json.gains[s];
    for (const [k, v] of Object.entries(tuned)) {
      assert.ok(Math.abs(live[k] - v) <= 5e-7 + 1e-12, `live ${s}.${k} ${live[k]}, tuned ${v}`);
      await until(async () => Number(await page.inputValue(tid(`gain-${s}-${k}`))) === live[k], 5000, `the gains panel to show ${k} ${live[k]}`);
    }

    // A viewer without the token sees the newest tuning, and cannot tune or apply.
    const viewer = await open('');
    try {
      await viewer.page.waitForFunction(([sel, want]) => document.querySelector(sel).dataset.tuneId === want, [box, String(id)], { timeout: 10000 });
      assert.equal(await viewer.page.getAttribute(box, 'data-state'), 'done');
      assert.ok(await viewer.page.isDisabled(tid('tune-apply')), 'apply is disabled without the token');
      assert.ok(await viewer.page.isDisabled(tid('tune-start')), 'tune is disabled without the token');
    } finally {
      await viewer.context.close();
    }
    assert.deepEqual(viewer.errors, [], 'the viewer page threw');
  } finally {
    // The other browser tests start from the rig's gains.
    await rest('PUT', '/api/gains', { [s]: g0.gains[s] });
    await op.context.close();
  }
  assert.deepEqual(op.errors, [], 'the page threw');
});
