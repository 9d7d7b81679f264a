// Status: the state badge, the fault sentence, the run badge and the control loop's statistics,
// from GET /api/status, the `status` frames and the state/fault events.

import { api } from '../api.js';

export function init(ctx) {
  const { S, $, banner, errorText } = ctx;
  let lastOverruns = null;

  /**
   * Shows a status document (or part of one). With `mark` (S.stateEvents when the request was
   * sent), a reply overtaken by a state event keeps that event's state and fault.
   */
  function render(s, mark) {
    if (mark != null && mark !== S.stateEvents) {
      s = { ...s };
      delete s.state;
      delete s.fault;
    }
    s = ctx.gains ? ctx.gains.holdStrategy(s) : s;
    const prevState = S.status && S.status.state;
    S.status = { ...(S.status || {}), ...s };
    S.statusAt = performance.now();
    const st = S.status;
    if (st.auth_required === false || (st.auth && st.auth.required === false)) S.authRequired = false;
    // Run time: the rig time at the run's t = 0 (negative t_s during the approach move).
    if ((st.state === 'running' || st.state === 'paused') && Number.isFinite(s.rig_time_s) && Number.isFinite(s.t_s)) {
      S.runStartRigS = s.rig_time_s - s.t_s;
      S.runId = st.run_id;
    }
    const stateEl = $('state');
    stateEl.textContent = st.state || 'unknown';
    stateEl.dataset.state = st.state || 'unknown';
    document.body.dataset.state = st.state || 'unknown';
    const fault = $('fault');
    fault.hidden = !st.fault;
    fault.textContent = st.fault || '';
    const drive = $('drive');
    if (drive && st.drive) {
      drive.textContent = st.drive.replaceAll('_', ' ');
      drive.dataset.drive = st.drive;
    }
    if (st.rig) $('rig').textContent = st.rig;
    if (st.plant) $('plant').textContent = st.plant;
    if (st.strategy && ctx.gains) ctx.gains.showStrategy(st.strategy);
    const active = st.state === 'running' || st.state === 'paused';
    const run = $('run-info');
    if (active) {
      run.textContent = `run ${st.run_id ?? '?'} · ${st.trajectory ?? ''} · ${Number(st.t_s ?? 0).toFixed(1)} s`;
    } else {
      run.textContent = st.trajectory ? `last: ${st.trajectory}` : 'no run';
    }
    $('run-progress').value = Number.isFinite(st.progress) ? st.progress : 0;
    const loop = st.loop;
    if (loop) {
      const p = (o, k) => (o && Number.isFinite(o[k]) ? o[k].toFixed(1) : '–');
      $('loop-rate').textContent = loop.rate_hz ?? '–';
      $('loop-ticks').textContent = loop.ticks ?? '–';
      for (const k of ['p50', 'p99', 'max']) {
        $(`loop-period-${k}`).textContent = p(loop.period_us, k);
        $(`loop-exec-${k}`).textContent = p(loop.exec_us, k);
      }
      const ov = $('loop-overruns');
      ov.textContent = loop.overruns ?? '–';
      ov.dataset.kind = lastOverruns != null && loop.overruns > lastOverruns ? 'error' : '';
      lastOverruns = loop.overruns;
    }
    if (st.state && st.state !== prevState) ctx.emit('state', st.state, prevState);
    ctx.auth.refresh();
  }

  /** The console answered (or did not): Run and E-STOP follow. */
  function setServerUp(up) {
    if (S.serverUp === up) return;
    S.serverUp = up;
    ctx.auth.applyEnabled();
  }

  async function load() {
    const mark = S.stateEvents;
    try {
      render(await api('GET', '/api/status'), mark);
      setServerUp(true);
    } catch (e) {
      if (e.status === 0) {
        setServerUp(false);
        banner(errorText(e));
      }
    }
  }

  ctx.status = { render, load, setServerUp };
}
