// The WebSocket frames the dashboard reads against the server's types: the table of frame types
// and fields in web/frames.js (`FRAME_FIELDS`, as the running server serves it to the page)
// against the `Frame` schema of the server's OpenAPI document (GET /api/openapi.json,
// server/src/wire/frames.rs). Fails if the dashboard reads a frame type or a field (at any
// depth: `hello.status.loop.period_us.p50`) that the schema does not have, or reads an array or
// an object where the schema has something else.
//
// Same environment as dashboard.test.mjs (LABCONSOLE_URL, LABCONSOLE_TOKEN, CHROMIUM). Needs no
// idle rig and changes nothing, so dashboard.test.mjs and rrr3.test.mjs import it and it runs
// against both of tests/tools.rs's servers.

import { test } from 'node:test';
import assert from 'node:assert/strict';
import { chromium } from 'playwright-core';
import { rest, launchArgs, openPage } from './helpers.mjs';

/** The schema `s` with its `$ref` followed (components.schemas only). */
function deref(doc, s) {
  for (let n = 0; s && s.$ref; n++) {
    const m = /^#\/components\/schemas\/(.+)$/.exec(s.$ref);
    assert.ok(m && n < 20, `a reference the test can follow: ${s.$ref}`);
    s = doc.components.schemas[decodeURIComponent(m[1])];
    assert.ok(s, `the schema ${m[1]} is in the document`);
  }
  return s;
}

/** Every alternative a value of `s` may take, `null` aside: allOf parts merged, oneOf/anyOf split. */
function alternatives(doc, s) {
  s = deref(doc, s);
  if (!s) return [];
  const split = s.oneOf || s.anyOf;
  if (split) return split.flatMap((x) => alternatives(doc, x));
  if (s.type === 'null') return [];
  if (!s.allOf) return [s];
  // allOf: one object with every part's properties (a tagged variant: the payload and its tag).
  const merged = { type: 'object', properties: {} };
  for (const part of s.allOf) {
    for (const alt of alternatives(doc, part)) {
      Object.assign(merged.properties, alt.properties || {});
      if (alt.additionalProperties) merged.additionalProperties = alt.additionalProperties;
    }
  }
  return [merged];
}

const types = (s) => (Array.isArray(s.type) ? s.type : s.type ? [s.type] : []);
const isArray = (s) => types(s).includes('array') || !!s.items;
const isObject = (s) => types(s).includes('object') || !!s.properties || !!s.additionalProperties;

/** The frame types of the `Frame` schema → the schema of each (its `type` tag read from it). */
function frameVariants(doc) {
  const frame = doc.components && doc.components.schemas && doc.components.schemas.Frame;
  assert.ok(frame, 'the OpenAPI document has the Frame schema');
  const out = {};
  for (const v of alternatives(doc, frame)) {
    const tag = v.properties && deref(doc, v.properties.type);
    const name = tag && (tag.const ?? (tag.enum && tag.enum.length === 1 ? tag.enum[0] : undefined));
    assert.ok(typeof name === 'string', `a Frame variant without a one-value \`type\` tag: ${JSON.stringify(v).slice(0, 200)}`);
    out[name] = v;
  }
  return out;
}

/**
 * What `shape` (web/frames.js: `true`, `{field: shape}` or `[shape]`) reads that schema `s`
 * does not have: one line per field, with its path.
 */
function missing(doc, shape, s, path) {
  if (shape === true) return [];
  const alts = alternatives(doc, s);
  if (Array.isArray(shape)) {
    const arrays = alts.filter(isArray);
    if (!arrays.length) return [`${path}: read as an array, the schema has ${JSON.stringify(alts.map(types))}`];
    return arrays.flatMap((a) => missing(doc, shape[0], a.items || {}, `${path}[]`));
  }
  const objects = alts.filter(isObject);
  if (!objects.length) return [`${path}: read as an object, the schema has ${JSON.stringify(alts.map(types))}`];
  const out = [];
  for (const [k, sub] of Object.entries(shape)) {
    // The field is there if any alternative declares it (a map's values have any name).
    const has = objects.filter((o) => (o.properties && k in o.properties) || (o.additionalProperties && typeof o.additionalProperties === 'object'));
    if (!has.length) {
      out.push(`${path}.${k}: no such field`);
      continue;
    }
    const inner = has.map((o) => (o.properties && k in o.properties ? o.properties[k] : o.additionalProperties));
    const problems = inner.map((x) => missing(doc, sub, x, `${path}.${k}`));
    // Fine if one alternative has all of it.
    if (!problems.some((p) => !p.length)) out.push(...problems[0]);
  }
  return out;
}

/** Every problem of a table of frames against the schema's variants. */
function check(doc, variants, table) {
  const out = [];
  for (const [type, shape] of Object.entries(table)) {
    if (!variants[type]) out.push(`${type}: no such frame type`);
    else out.push(...missing(doc, shape, variants[type], type));
  }
  return out;
}

test('every frame type and field the dashboard reads is in the server’s Frame schema', { timeout: 60000 }, async () => {
  const res = await rest('GET', '/api/openapi.json');
  assert.equal(res.status, 200, res.text);
  const doc = res.json;
  const variants = frameVariants(doc);

  // The table as the server serves it to the page, and how the dispatcher cuts a frame with it.
  const browser = await chromium.launch(launchArgs());
  let seen;
  try {
    const { page, context, errors } = await openPage(browser);
    seen = await readPage(page);
    await context.close();
    assert.deepEqual(errors, [], 'the page threw');
  } finally {
    await browser.close();
  }
  const { fields, frameTypes, cut } = seen;

  // The walk sees through references, nullable members, arrays and nesting (a hello's status's
  // loop statistics), and catches what it should.
  assert.deepEqual(check(doc, variants, { hello: { status: { loop: { period_us: { p50: true } } }, channels: [{ name: true }] } }), []);
  assert.deepEqual(check(doc, variants, { hello: { status: { loop: { no_such_field: true } } } }), ['hello.status.loop.no_such_field: no such field']);
  assert.deepEqual(check(doc, variants, { hello: { rig: [true] } }).length, 1, 'a string read as an array is caught');
  assert.deepEqual(check(doc, variants, { no_such_type: {} }), ['no_such_type: no such frame type']);

  assert.deepEqual(check(doc, variants, fields), [], 'web/frames.js reads what the server’s Frame schema does not have');
  // Every frame the socket takes (web/api.js FRAME_TYPES) has its row in the table.
  assert.deepEqual(Object.keys(fields).sort(), [...frameTypes].sort(), 'FRAME_FIELDS has one row per FRAME_TYPES entry');
  for (const t of frameTypes) assert.ok(variants[t], `FRAME_TYPES names \`${t}\`, which the server does not send`);
  // The dispatcher gets only the declared fields, and nothing for a type it does not read.
  assert.deepEqual(cut.lagged, { type: 'lagged', missed: 3 });
  assert.deepEqual(cut.hello.channels, [{ name: 'x_mm', unit: 'mm' }]);
  assert.equal(cut.unknown, null);
});

/** What the test reads in the page: the served modules' table and a few cut frames. */
function readPage(page) {
  return page.evaluate(async () => {
    const frames = await import('/frames.js');
    const api = await import('/api.js');
    return {
      fields: frames.FRAME_FIELDS,
      frameTypes: api.FRAME_TYPES,
      cut: {
        lagged: frames.readFrame({ type: 'lagged', missed: 3, extra: 1 }),
        hello: frames.readFrame({ type: 'hello', channels: [{ name: 'x_mm', unit: 'mm', extra: 1 }] }),
        unknown: frames.readFrame({ type: 'not_a_frame', missed: 1 }),
      },
    };
  });
}
