// The labconsole dashboard: controls, live scopes, the tuning dock and trials, built from what
// the server says (GET /api/rig, the WebSocket hello) rather than from per-rig code.
//
// This file starts each panel (panels/*.js: auth, lease, status, gains, trajectories, run,
// scopes, tuning, tune, trials, backlash), owns the telemetry WebSocket and its `connection` badge,
// dispatches its frames (cut to their declared fields by frames.js) into the store and the
// event bus (store.js), and boots. Panels share nothing but the store and its events.

import { Telemetry } from './api.js';
import { readFrame } from './frames.js';
import { store, events } from './store.js';
import { applyStatus, applyStateEvent, loadRig, loadStatus } from './actions.js';
import { $, banner } from './dom.js';
import * as authPanel from './panels/auth.js';
import * as statusPanel from './panels/status.js';
import * as gainsPanel from './panels/gains.js';
import * as trajectoriesPanel from './panels/trajectories.js';
import * as runPanel from './panels/run.js';
import * as scopesPanel from './panels/scopes.js';
import * as tuningPanel from './panels/tuning.js';
import * as tunePanel from './panels/tune.js';
import * as bodePanel from './panels/bode.js';
import * as trialsPanel from './panels/trials.js';
import * as backlashPanel from './panels/backlash.js';
import * as leasePanel from './panels/lease.js';

const marker = (kind, label) => events.emit('marker', { kind, label });

function onFrame(frame) {
  const m = readFrame(frame);
  if (!m) return; // not a frame the dashboard reads
  switch (m.type) {
    case 'hello': {
      const known = store.get().rig;
      store.set({ hello: m, serverUp: true });
      if (m.status) applyStatus(m.status);
      // A new console (or none known yet): read its rig; else it may have restarted.
      if (!known || (m.rig && known.rig !== m.rig)) loadAll();
      else loadStatus();
      break;
    }
    case 'telemetry':
      events.emit('telemetry', m);
      break;
    case 'status':
      applyStatus(m);
      break;
    case 'state':
      applyStateEvent({ state: m.state, fault: m.fault ?? null });
      if (m.state === 'estop') marker('estop', 'e-stop');
      // The e-stop's banner goes with the e-stop: a reset clears it.
      if (m.state !== 'estop' && /^E-STOP/.test($('message').textContent)) banner('');
      if (m.state === 'fault') marker('fault', 'fault');
      break;
    case 'fault':
      // After its `state` frame: the state (`fault` or `estop`) and the sentence saying why.
      applyStateEvent({ state: m.state, fault: m.fault });
      break;
    case 'strategy':
      store.set({ strategyHold: null }); // the server's own word
      applyStatus({ strategy: m.strategy });
      marker('strategy', `→ ${m.strategy}`);
      break;
    case 'gains':
      events.emit('gains', m);
      marker('gains', `${m.strategy} gains`);
      break;
    case 'run':
      if (m.event === 'completed' || m.event === 'stopped' || m.event === 'fault') {
        // A run ended by an e-stop says so (the status is in `estop`), not "fault".
        const estop = store.get().status && store.get().status.state === 'estop';
        const how = estop ? 'stopped by the E-STOP' : m.event === 'fault' ? `ended in a fault${m.fault ? `: ${m.fault}` : ''}` : m.event;
        banner(`Run ${m.run_id} ${how}.`, m.event === 'fault' && !estop ? 'error' : 'info');
      }
      if (m.event === 'started') marker('run', `run ${m.run_id}`);
      events.emit('run', m);
      loadStatus();
      break;
    case 'trial':
      events.emit('trial', m);
      break;
    case 'lagged':
      events.emit('lagged', m);
      break;
    case 'subscribed':
      events.emit('subscribed', m);
      break;
    case 'lease':
      events.emit('lease', m);
      break;
    case 'lease_warning':
      events.emit('lease-warning', m);
      break;
    case 'error':
      // A refused `subscribe`: the server keeps sending what it sent before.
      banner(`The server refused the plots' subscription: ${m.message}`, 'error');
      break;
    case 'rejected':
      // The control thread refused a command (a run start carries its run_id).
      banner(m.run_id != null ? `Run ${m.run_id} refused: ${m.message}` : `Refused: ${m.message}`, 'error');
      break;
    default:
      break;
  }
}

const telemetry = new Telemetry({
  onFrame,
  onStatus(state, retryMs) {
    const el = $('connection');
    el.dataset.state = state;
    el.textContent =
      state === 'connected' ? 'connected' : state === 'connecting' ? 'connecting…' : `disconnected · retry in ${Math.max(1, Math.round(retryMs / 1000))} s`;
    if (state === 'disconnected') loadStatus(); // is the console down, or only the socket?
  },
});
$('connection').addEventListener('click', () => telemetry.retryNow());
// The live plots' channels (panels/scopes.js writes them).
store.subscribe('subscription', (sub) => {
  if (sub) telemetry.subscribe(sub.channels, sub.maxRateHz);
});

authPanel.init();
leasePanel.init();
statusPanel.init();
gainsPanel.init();
trajectoriesPanel.init();
runPanel.init();
const scope = scopesPanel.init();
tuningPanel.init();
tunePanel.init();
bodePanel.init();
const trial = trialsPanel.init();
backlashPanel.init();

let loading = null;
/** The rig (each panel reloads its lists for a new one), then the status. */
function loadAll() {
  if (loading) return loading;
  loading = (async () => {
    await loadRig();
    await loadStatus();
  })().finally(() => (loading = null));
  return loading;
}

// Status by polling when the WebSocket is down or its status frames stop.
setInterval(() => {
  if (!telemetry.connected || performance.now() - store.get().statusAt > 3000) loadStatus();
}, 2000);

loadAll();
telemetry.start();

// For automation and debugging (the browser tests read the state and the charts through this).
window.labconsole = {
  get S() {
    return store.get();
  },
  store,
  events,
  scope,
  trial,
  telemetry,
};
