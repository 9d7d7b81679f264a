// Status, in the top bar and the control-loop card: the rig and plant, the state badge, the fault
// sentence, the drive, the active strategy, the run badge and the loop's statistics; the page's
// `data-state` and `data-server`. All from the store (`status`, `serverUp`), which
// actions.applyStatus fills from GET /api/status, the `status` frames and the state events.

import { store, activeStrategy, canMutate } from '../store.js';
import { $, setText, setData, setProp, plain } from '../dom.js';

export function init() {
  let lastOverruns = null;

  store.subscribe(
    (s) => (s.status && s.status.rig) || (s.hello && s.hello.rig) || (s.rig && (s.rig.rig || '?')) || null,
    (rig) => {
      if (rig) $('rig').textContent = rig;
    },
  );

  store.subscribe(activeStrategy, (name) => {
    if (name) $('status-strategy').textContent = name;
  });

  store.subscribe(
    'serverUp',
    (up) => {
      document.body.dataset.server = up ? 'up' : 'down';
    },
    { now: true },
  );

  store.subscribe('status', (st) => {
    if (!st) return;
    // Ten times a second: only what differs is written.
    const state = st.state || 'unknown';
    const stateEl = $('state');
    setText(stateEl, state);
    setData(stateEl, 'state', state);
    setData(document.body, 'state', state);
    const fault = $('fault');
    setProp(fault, 'hidden', !st.fault);
    // An e-stop says it is one, who pressed it and who clears it (the page's operator, or
    // the operator for a viewer, whose Reset is disabled); the fault's sentence otherwise.
    let text = st.fault ? plain(st.fault) : '';
    if (st.state === 'estop') {
      const who = st.estop_by ? `, pressed by ${st.estop_by}` : '';
      const next = canMutate(store.get()) ? 'Clear the cause, then Reset.' : 'The operator resets it once the cause is cleared.';
      text = `E-STOP latched${who}. ${next}`;
    }
    setText(fault, text);
    const drive = $('drive');
    if (drive && st.drive) {
      setText(drive, st.drive.replaceAll('_', ' '));
      setData(drive, 'drive', st.drive);
    }
    if (st.plant) {
      // Who closes the motor loop, where it is not the console's voltages (an EtherCAT chain).
      const mode = st.drive_mode && st.drive_mode !== 'voltage' ? ` · ${st.drive_mode}` : '';
      setText($('plant'), st.plant + mode);
      setData($('plant'), 'driveMode', st.drive_mode ?? 'voltage');
    }
    const active = st.state === 'running' || st.state === 'paused';
    setText(
      $('run-info'),
      active ? `run ${st.run_id ?? '?'} · ${st.trajectory ?? ''} · ${Number(st.t_s ?? 0).toFixed(1)} s` : st.trajectory ? `last: ${st.trajectory}` : 'no run',
    );
    setProp($('run-progress'), 'value', Number.isFinite(st.progress) ? st.progress : 0);
    const loop = st.loop;
    if (loop) {
      const p = (o, k) => (o && Number.isFinite(o[k]) ? o[k].toFixed(1) : '–');
      setText($('loop-rate'), loop.rate_hz ?? '–');
      setText($('loop-ticks'), loop.ticks ?? '–');
      for (const k of ['p50', 'p99', 'max']) {
        setText($(`loop-period-${k}`), p(loop.period_us, k));
        setText($(`loop-exec-${k}`), p(loop.exec_us, k));
      }
      const ov = $('loop-overruns');
      setText(ov, loop.overruns ?? '–');
      setData(ov, 'kind', lastOverruns != null && loop.overruns > lastOverruns ? 'error' : '');
      lastOverruns = loop.overruns;
    }
  });
}
