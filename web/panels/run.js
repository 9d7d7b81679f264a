// Run controls (run, pause, resume, stop, reset) and the e-stop: their commands, and when each is
// enabled (from the token, the link and the loop's state in the store). The trajectory a run
// starts is the Run card's choice (`chosenTrajectory`, panels/trajectories.js).

import { api } from '../api.js';
import { store, events, operable, canMutate, loopState } from '../store.js';
import { applyStatus, loadStatus } from '../actions.js';
import { $, h, setMsg, setText, banner, errorText, plain } from '../dom.js';
import { sourceLabel, axisList } from '../channels.js';
import { showStep } from './tuning.js';

/** Each control and the loop states it is offered in. */
const ALLOWED = {
  'run-start': (st) => !st || st === 'idle',
  'run-pause': (st) => st === 'running',
  'run-resume': (st) => st === 'paused',
  'run-stop': (st) => st === 'running' || st === 'paused',
  reset: () => true,
};

/**
 * The last live run's numbers (`last-run`), from the `run` frame that ended it or a stored
 * run (`GET /api/runs/{id}`, `#run=ID`): per source and axis, RMS and max (edge units), in the
 * server's order (the rig's axes); links to its figures and samples; a step run's response in
 * the tuning dock's `step-metrics`.
 */
function showLastRun(m) {
  if (!m.metrics) return;
  const id = m.run_id ?? m.id;
  const event = m.event || m.outcome;
  const how = { completed: 'completed', stopped: 'stopped', fault: `ended in a fault: ${plain(m.fault || '')}` }[event] || event;
  const axes = axisList(store.get()).map((a) => a.name.replace(/_[^_]+$/, ''));
  const base = `/api/runs/${id}`;
  setText($('last-run-head'), `Last run ${id} ${how}`);
  const rows = [];
  for (const [src, axes] of Object.entries(m.metrics)) {
    for (const [axis, st] of Object.entries(axes)) {
      const f = (v) => (v == null ? '–' : Number(v).toFixed(3));
      rows.push(h('tr', {}, ...[sourceLabel(src), axis, f(st.rms), f(st.max)].map((t) => h('td', { text: t }))));
    }
  }
  $('last-run-table').tBodies[0].replaceChildren(...rows);
  $('last-run-links').replaceChildren(
    h('a', { href: `#run=${id}`, text: '#', title: 'A link to this run' }),
    ' · ',
    h('a', { href: `${base}/samples.csv`, download: `run-${id}-samples.csv`, text: 'samples.csv', testid: 'last-run-csv' }),
    ' · ',
    h('a', { href: `${base}/samples.parquet`, download: `run-${id}-samples.parquet`, text: 'parquet' }),
    ' · figures: ',
    ...axes.flatMap((a, k) => [k ? ', ' : '', h('a', { href: `${base}/plot.svg?axis=${a}`, text: a, testid: `last-run-svg-${a}` })]),
    // Backlash from the run's kept samples, where the rig has link-side encoders.
    ...(store.get().rig?.rig === 'mapaman'
      ? [' · ', h('a', { href: `/api/identify/backlash?run=${id}`, text: 'backlash', title: 'Each joint’s backlash from this run’s motor and rocker encoders (JSON)', testid: 'last-run-backlash' })]
      : []),
  );
  $('last-run').hidden = false;
  $('last-run').dataset.runId = String(id);
  if (m.step) showStep(m.step, `live run ${id} on the rig`, { runId: String(id) });
}

/** `#run=ID`: the stored run's card. */
async function runFromHash() {
  const m = /^#run=(\d{1,15})$/.exec(location.hash);
  if (!m) return;
  try {
    showLastRun(await api('GET', `/api/runs/${m[1]}`));
  } catch (e) {
    setMsg('run-msg', errorText(e));
  }
}

export function init() {
  events.on('run', (m) => {
    if (m.event === 'completed' || m.event === 'stopped' || m.event === 'fault') showLastRun(m);
  });
  // What the rig runs now, whoever started it: a viewer sees the operator's run here, not
  // the choice in this page's own select.
  store.subscribe(
    (s) => {
      const st = s.status;
      return st && (st.state === 'running' || st.state === 'paused') && st.trajectory ? `Now on the rig: run ${st.run_id ?? '?'} · ${st.trajectory} · ${st.strategy || ''}${st.state === 'paused' ? ' · paused' : ''}` : '';
    },
    (text) => {
      const el = $('run-now');
      el.textContent = text;
      el.hidden = !text;
    },
    { now: true },
  );
  window.addEventListener('hashchange', runFromHash);
  runFromHash();

  store.subscribe(
    (s) => [operable(s), loopState(s)],
    ([ok, st]) => {
      for (const [id, allowed] of Object.entries(ALLOWED)) $(id).disabled = !(ok && allowed(st));
    },
    { now: true },
  );

  // Open to everyone; unavailable only while the console cannot be reached at all.
  store.subscribe(
    'serverUp',
    (up) => {
      const estop = $('estop');
      estop.disabled = !up;
      estop.title = up
        ? 'Emergency stop: latches until reset. Open to everyone.'
        : 'The console cannot be reached: this button cannot stop anything. Use the rig’s hardware stop.';
    },
    { now: true },
  );

  /**
   * A POST that answers with the status document. The command acts on the next control tick,
   * so the reply may still show the state before it: a state event or a status read shortly
   * after has the last word.
   */
  async function command(path, body, msgId = 'run-msg') {
    const mark = store.get().stateEvents;
    try {
      const doc = await api('POST', path, body);
      if (doc && doc.state) applyStatus(doc, mark);
      setTimeout(loadStatus, 250);
      setMsg(msgId, '');
      return doc;
    } catch (e) {
      setMsg(msgId, errorText(e));
      loadStatus();
      return null;
    }
  }

  $('run-start').addEventListener('click', async () => {
    const spec = store.get().chosenTrajectory;
    if (!spec) return setMsg('run-msg', 'Choose a trajectory first.');
    const doc = await command('/api/run', { trajectory: spec });
    if (doc && doc.run_id != null) setMsg('run-msg', `run ${doc.run_id} started: ${spec}`, 'ok');
  });
  $('run-stop').addEventListener('click', () => command('/api/run/stop'));
  $('run-pause').addEventListener('click', () => command('/api/run/pause'));
  $('run-resume').addEventListener('click', () => command('/api/run/resume'));
  // A reset clears only the e-stops the operator has seen: those of the status on the page.
  $('reset').addEventListener('click', () => {
    const st = store.get().status;
    const seq = st && Number.isInteger(st.estop_seq) ? st.estop_seq : null;
    return command('/api/reset', seq == null ? undefined : { estop_seq: seq });
  });

  $('estop').addEventListener('click', async () => {
    const mark = store.get().stateEvents;
    try {
      applyStatus(await api('POST', '/api/estop'), mark);
      setTimeout(loadStatus, 250);
      banner(
        canMutate(store.get())
          ? 'E-STOP latched. Clear the cause, then Reset.'
          : 'E-STOP latched. The operator resets it once the cause is cleared.',
        'warn',
      );
    } catch (e) {
      banner(`E-STOP REQUEST FAILED: ${errorText(e)}`);
    }
  });
}
