// The store writes that several modules share: a status document merged in (from REST, a frame
// or a command's reply: the one writer of `status`), the status, rig and gains read from the
// server, and whether the console answers. No DOM here but the page's banner.

import { api } from './api.js';
import { store } from './store.js';
import { banner, errorText } from './dom.js';

/**
 * Merges a status document (or part of one). With `mark` (`stateEvents` when the request was
 * sent), a reply overtaken by a state event keeps that event's state and fault; just after our
 * own strategy switch (`strategyHold`), an older reply keeps the new strategy.
 */
export function applyStatus(doc, mark) {
  const S = store.get();
  let s = doc;
  if (mark != null && mark !== S.stateEvents) {
    s = { ...s };
    delete s.state;
    delete s.fault;
  }
  const patch = {};
  const hold = S.strategyHold;
  if (hold && s.strategy && s.strategy !== hold.name) {
    if (performance.now() < hold.until) s = { ...s, strategy: hold.name };
    else patch.strategyHold = null;
  }
  const st = { ...(S.status || {}), ...s };
  Object.assign(patch, { status: st, statusAt: performance.now() });
  if (st.auth_required === false) patch.authRequired = false;
  // Run time: the rig time at the run's t = 0 (negative t_s during the approach move).
  if ((st.state === 'running' || st.state === 'paused') && Number.isFinite(s.rig_time_s) && Number.isFinite(s.t_s)) {
    patch.runStartRigS = s.rig_time_s - s.t_s;
    patch.runId = st.run_id;
  }
  store.set(patch);
}

/** A `state` or `fault` frame's part of the status: counted (older replies are stale), merged. */
export function applyStateEvent(part) {
  store.set({ stateEvents: store.get().stateEvents + 1 });
  applyStatus(part);
}

/** GET /api/status into the store; whether the console answers at all. */
export async function loadStatus() {
  const mark = store.get().stateEvents;
  try {
    applyStatus(await api('GET', '/api/status'), mark);
    store.set({ serverUp: true });
  } catch (e) {
    if (e.status === 0) {
      store.set({ serverUp: false });
      banner(errorText(e));
    }
  }
}

/** GET /api/rig into the store (the panels reload their lists on a new one). */
export async function loadRig() {
  try {
    const rig = await api('GET', '/api/rig');
    store.set({ rig, ...(rig.auth_required === false ? { authRequired: false } : {}) });
  } catch (e) {
    banner(`Cannot read the rig: ${errorText(e)}`);
  }
}

/** A gains document (GET or PUT /api/gains) into the store, with its active strategy. */
export function setGains(doc) {
  store.set({ gains: doc });
  if (doc.active) applyStatus({ strategy: doc.active });
}

/** GET /api/gains into the store; rejects with the ApiError. */
export async function loadGains() {
  setGains(await api('GET', '/api/gains'));
}

/** PUT /api/gains (`{STRATEGY: {NAME: value}}`); the answer into the store, and returned. */
export async function putGains(body) {
  const doc = await api('PUT', '/api/gains', body);
  setGains(doc);
  return doc;
}
