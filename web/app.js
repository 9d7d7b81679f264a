// The labconsole dashboard: controls, live scopes, the tuning dock and trials, built from what
// the server says (GET /api/rig, the WebSocket hello) rather than from per-rig code.
//
// This file builds the shared context (context.js), starts each panel (panels/*.js: auth,
// status, gains, trajectories, run, scopes, tuning, tune, trials, backlash), routes the WebSocket frames to them
// and boots. scope.js and plots.js are the plotting library.

import { api, Telemetry } from './api.js';
import { createContext } from './context.js';
import { axisList } from './channels.js';
import * as authPanel from './panels/auth.js';
import * as statusPanel from './panels/status.js';
import * as gainsPanel from './panels/gains.js';
import * as trajectoriesPanel from './panels/trajectories.js';
import * as runPanel from './panels/run.js';
import * as scopesPanel from './panels/scopes.js';
import * as tuningPanel from './panels/tuning.js';
import * as tunePanel from './panels/tune.js';
import * as trialsPanel from './panels/trials.js';
import * as backlashPanel from './panels/backlash.js';

const ctx = createContext();
ctx.api = api;
const { S, $, banner, errorText } = ctx;
ctx.axisList = () => axisList(S);

function onFrame(m) {
  switch (m.type) {
    case 'hello':
      S.hello = m;
      if (m.rig) $('rig').textContent = m.rig;
      if (m.status) ctx.status.render(m.status);
      ctx.status.setServerUp(true);
      if (!S.rig || (m.rig && S.rig.rig !== m.rig)) loadAll();
      else {
        // Reconnected: the server may have restarted; resynchronise what it owns.
        ctx.status.load();
        ctx.gains.load();
      }
      ctx.scopes.build();
      break;
    case 'telemetry':
      ctx.scopes.ingest(m);
      break;
    case 'status':
      ctx.status.render(m);
      break;
    case 'state':
      S.stateEvents++;
      ctx.status.render({ state: m.state, fault: m.fault ?? null });
      if (m.state === 'estop') ctx.emit('marker', 'estop', 'e-stop');
      if (m.state === 'fault') ctx.emit('marker', 'fault', 'fault');
      break;
    case 'fault':
      // After its `state` frame: the state (`fault` or `estop`) and the sentence saying why.
      S.stateEvents++;
      ctx.status.render({ state: m.state, fault: m.fault });
      break;
    case 'strategy':
      ctx.gains.clearStrategyHold(); // the server's own word
      ctx.status.render({ strategy: m.strategy });
      ctx.emit('marker', 'strategy', `→ ${m.strategy}`);
      break;
    case 'gains':
      ctx.gains.load();
      ctx.emit('marker', 'gains', `${m.strategy} gains`);
      break;
    case 'run':
      if (m.event === 'completed' || m.event === 'stopped' || m.event === 'fault') {
        banner(`Run ${m.run_id} ${m.event}.`, m.event === 'fault' ? 'error' : 'info');
      }
      if (m.event === 'started') ctx.emit('marker', 'run', `run ${m.run_id}`);
      ctx.backlash.onRun(m);
      ctx.status.load();
      break;
    case 'trial':
      ctx.trials.onEvent(m);
      break;
    case 'lagged':
      ctx.scopes.lagged(m.missed || 0);
      break;
    case 'subscribed':
      ctx.scopes.subscribed(m.rate_hz);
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

ctx.telemetry = new Telemetry({
  onFrame,
  onStatus(state, retryMs) {
    const el = $('connection');
    el.dataset.state = state;
    el.textContent =
      state === 'connected' ? 'connected' : state === 'connecting' ? 'connecting…' : `disconnected · retry in ${Math.max(1, Math.round(retryMs / 1000))} s`;
    if (state === 'disconnected') ctx.status.load(); // is the console down, or only the socket?
  },
});

for (const panel of [authPanel, statusPanel, gainsPanel, trajectoriesPanel, runPanel, scopesPanel, tuningPanel, tunePanel, trialsPanel, backlashPanel]) panel.init(ctx);
$('connection').addEventListener('click', () => ctx.telemetry.retryNow());

async function loadRig() {
  try {
    const rig = await api('GET', '/api/rig');
    S.rig = rig;
    if (rig.auth_required === false) S.authRequired = false;
    $('rig').textContent = rig.rig || '?';
    ctx.gains.fillStrategies(rig.strategies || []);
    $('upload-hint').querySelector('code').textContent = ['t_s', ...ctx.axisList().map((a) => a.name)].join(',');
    ctx.scopes.build();
  } catch (e) {
    banner(`Cannot read the rig: ${errorText(e)}`);
  }
}

let loading = null;
function loadAll() {
  if (loading) return loading;
  loading = (async () => {
    await loadRig();
    await Promise.allSettled([ctx.status.load(), ctx.gains.load(), ctx.trajectories.load(), ctx.trials.load(), ctx.tune.load()]);
  })().finally(() => (loading = null));
  return loading;
}

// Status by polling when the WebSocket is down or its status frames stop.
setInterval(() => {
  if (!ctx.telemetry.connected || performance.now() - S.statusAt > 3000) ctx.status.load();
}, 2000);

ctx.auth.refresh();
ctx.auth.recheck();
loadAll();
ctx.telemetry.start();

// For automation and debugging (the browser tests read the charts through this).
window.labconsole = { S, ctx, get scope() { return ctx.scopes.scope; }, get trial() { return ctx.trials.trial; }, telemetry: ctx.telemetry };
