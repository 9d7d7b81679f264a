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
