// The dashboard on the 3-RRR (run by tests/tools.rs against a second server, `--rig rrr3`):
// what differs from MaPaMan-I in what the page shows. The 3-RRR has no link-side encoders, so
// the backlash line carries the server's sentence instead of numbers.
//
// Same environment as dashboard.test.mjs (LABCONSOLE_URL, LABCONSOLE_TOKEN, CHROMIUM).

import { test, before, after } from 'node:test';
import assert from 'node:assert/strict';
import { chromium } from 'playwright-core';
import { rest, waitText, launchArgs, openPage, tid } from './helpers.mjs';
// The frames the dashboard reads against this server's Frame schema (its own test, run with
// this file's: tests/tools.rs runs the files it names).
import './frames.test.mjs';

let browser;

before(async () => {
  browser = await chromium.launch(launchArgs());
});

after(async () => {
  if (browser) await browser.close();
});

test('on the 3-RRR the backlash line says why there is no estimate, in the server’s words', { timeout: 60000 }, async () => {
  const rig = (await rest('GET', '/api/rig')).json;
  assert.equal(rig.rig, 'rrr3', 'this file runs against a 3-RRR server');
  const refusal = await rest('GET', '/api/identify/backlash');
  assert.equal(refusal.status, 409, refusal.text);
  assert.equal(refusal.json.error.code, 'no_link_encoders');
  const { page, context, errors } = await openPage(browser);
  await waitText(page, 'backlash-estimate', `Backlash: ${refusal.json.error.message}`);
  assert.equal(await page.getAttribute(tid('backlash-estimate'), 'data-state'), 'unsupported');
  assert.equal(await page.locator(`${tid('backlash-estimate')} li`).count(), 0, 'no joint values');
  await context.close();
  assert.deepEqual(errors, [], 'the page threw');
});

test('on the 3-RRR the XY view shows the run whole, and a trial view draws the path figure', { timeout: 120000 }, async () => {
  const { page, context, errors } = await openPage(browser);
  await page.locator(tid('plot-xy')).scrollIntoViewIfNeeded();
  const started = await rest('POST', '/api/run', { trajectory: 'circle:radius_mm=40,speed_mm_s=42' });
  assert.equal(started.status, 202, started.text);
  await page.waitForFunction((sel) => document.querySelector(sel).dataset.span === 'run', tid('plot-xy'), { timeout: 20000 });
  await rest('POST', '/api/run/stop');
  const q = await rest('POST', '/api/trials', { trajectory: 'circle:radius_mm=40,speed_mm_s=42', strategies: ['single'], repeats: 1 });
  assert.equal(q.status, 202, q.text);
  await page.goto(`${process.env.LABCONSOLE_URL.replace(/\/+$/, '')}/#trial=${q.json.id}`);
  for (let k = 0; k < 150; k++) {
    const doc = (await rest('GET', `/api/trials/${q.json.id}`)).json;
    if (doc.state === 'done') break;
    await new Promise((r) => setTimeout(r, 400));
  }
  await page.reload();
  const img = `${tid('trial-path-figure')}`;
  await page.waitForSelector(img, { timeout: 20000 });
  await page.waitForFunction((sel) => document.querySelector(sel).complete && document.querySelector(sel).naturalWidth > 0, img, { timeout: 20000 });
  await context.close();
  assert.deepEqual(errors, [], 'the page threw');
});
