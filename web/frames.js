// The WebSocket frames the dashboard reads, and which fields of each: one declared table.
//
// `readFrame` gives the dispatcher (`onFrame` in app.js) a copy of a frame with only the fields
// declared here, so a field the dashboard reads must be in this table or it reads `undefined`;
// tests/browser/frames.test.mjs checks the table against the server's `Frame` schema
// (GET /api/openapi.json, server/src/wire/frames.rs): every type and every field here must be
// the server's.
//
// A shape: `true` (the value as sent: a scalar, or a map taken whole), `{field: shape, ...}` (an
// object, of which only these fields are read), or `[shape]` (an array of such).

/** Tick statistics (µs): the status panel's loop table. */
const PERCENTILES = { p50: true, p99: true, max: true };

/** A status document as the status panel, the run panel and the plots read it. */
const STATUS = {
  rig: true,
  plant: true,
  strategy: true,
  state: true,
  fault: true,
  drive: true,
  estop_seq: true,
  estop_by: true,
  trajectory: true,
  run_id: true,
  t_s: true,
  progress: true,
  rig_time_s: true,
  auth_required: true,
  loop: { rate_hz: true, ticks: true, overruns: true, period_us: PERCENTILES, exec_us: PERCENTILES },
};

/** The lease as the lease panel reads it (GET /api/lease and the `lease` frame). */
export const LEASE = {
  holder: { name: true, role: true, since: true, expires_in_s: true, idle_in_s: true },
  queue: [{ name: true, since: true }],
  length_s: true,
  idle_s: true,
  required: true,
};

/** Frame type → the fields the dashboard reads (its `type` aside). */
export const FRAME_FIELDS = {
  hello: { rig: true, rate_hz: true, channels: [{ name: true, unit: true }], axes: [{ name: true, unit: true }], status: STATUS },
  telemetry: { seq: true, t_s: true, channels: true },
  lagged: { missed: true },
  status: STATUS,
  state: { state: true, fault: true },
  fault: { state: true, fault: true },
  strategy: { strategy: true },
  gains: { strategy: true },
  run: { run_id: true, event: true, fault: true, metrics: true, step: true },
  rejected: { run_id: true, message: true },
  trial: { id: true, state: true, progress: true },
  subscribed: { rate_hz: true },
  lease: LEASE,
  lease_warning: { name: true, left_s: true },
  error: { message: true },
};

/** `value` cut to `shape`: only the declared fields of objects (absent ones stay absent). */
function pick(value, shape) {
  if (shape === true || value == null || typeof value !== 'object') return value;
  if (Array.isArray(shape)) return Array.isArray(value) ? value.map((v) => pick(v, shape[0])) : value;
  if (Array.isArray(value)) return value;
  const out = {};
  for (const k of Object.keys(shape)) if (Object.hasOwn(value, k)) out[k] = pick(value[k], shape[k]);
  return out;
}

/** A parsed frame with only its declared fields, or null for a type the dashboard does not read. */
export function readFrame(m) {
  const shape = m && Object.hasOwn(FRAME_FIELDS, m.type) ? FRAME_FIELDS[m.type] : null;
  if (!shape) return null;
  return { type: m.type, ...pick(m, shape) };
}
