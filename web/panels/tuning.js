// The step run of the tuning dock: the rig's default step (`step` trajectory) as a one-repeat
// trial of the active strategy with the current gains, on the simulated plant; its rise time,
// overshoot and settling time per axis (`step-metrics`) as the server computed them from the
// run's samples (controller::step). The trials panel shows the trial's progress as for any
// trial this page queues (the `trial-queued` event), without opening it.

import { api } from '../api.js';
import { fmt } from '../scope.js';
import { sourceLabel } from '../channels.js';
import { store, events, operable, activeStrategy } from '../store.js';
import { $, h, setMsg, errorText, plain } from '../dom.js';

const FINISHED = new Set(['done', 'failed', 'aborted', 'cancelled']);

/** Polls a trial until it has finished; its document then. */
async function finished(id) {
  for (;;) {
    await new Promise((r) => setTimeout(r, 700));
    try {
      const doc = await api('GET', `/api/trials/${id}`);
      if (FINISHED.has(doc.state)) return doc;
    } catch (e) {
      if (e.status === 404) throw e; // deleted, or the server's store was replaced
    }
  }
}

/**
 * The step-metrics table (`step-metrics`): per source and axis, the step, rise, overshoot,
 * settling, final value and steady-state error; when 90 % is never reached, the server's
 * sentence of how far it got, on a row of its own. `what` names the run (a trial on the twin,
 * or a live run on the rig); `data` goes on the box (`trialId` or `runId`).
 */
export function showStep(step, what, data) {
  const box = $('step-metrics');
  delete box.dataset.trialId;
  delete box.dataset.runId;
  Object.assign(box.dataset, data);
  if (!step || !Object.keys(step).length) {
    box.replaceChildren(h('p', { class: 'hint', text: `${what}: no step response in its samples.` }));
    return;
  }
  const rows = [];
  for (const [src, axes] of Object.entries(step)) {
    for (const [axis, m] of Object.entries(axes)) {
      const unit = axis.split('_').pop();
      const v = (x, u) => (x == null ? '–' : `${fmt(x)} ${u}`);
      rows.push(
        h(
          'tr',
          { dataset: { source: src, axis } },
          h('th', { text: `${axis.replace(/_[^_]+$/, '')} · ${sourceLabel(src)}` }),
          h('td', { dataset: { stat: 'amplitude' }, text: v(m.amplitude, unit) }),
          h('td', { dataset: { stat: 'rise_s' }, text: m.rise_s == null ? 'not reached' : v(m.rise_s, 's') }),
          h('td', { dataset: { stat: 'overshoot_pct' }, text: v(m.overshoot_pct, '%') }),
          h('td', { dataset: { stat: 'settling_s' }, text: m.settling_s == null ? 'not settled' : v(m.settling_s, 's') }),
          h('td', { dataset: { stat: 'final_value' }, text: v(m.final_value, unit) }),
          h('td', { dataset: { stat: 'steady_state_error' }, text: v(m.steady_state_error, unit) }),
        ),
      );
      if (m.reason) rows.push(h('tr', { class: 'step-reason', dataset: { reason: `${src}:${axis}` } }, h('td', { colspan: '7', text: plain(m.reason) })));
    }
  }
  box.replaceChildren(
    h(
      'table',
      { class: 'results-table step-table' },
      h('caption', { text: `step response · ${what} (10–90 % rise, settling within 2 %, error = desired − measured)` }),
      h(
        'thead',
        {},
        h('tr', {}, ...['axis', 'step', 'rise', 'overshoot', 'settling', 'final', 'error'].map((t) => h('th', { text: t }))),
      ),
      h('tbody', {}, ...rows),
    ),
  );
}

export function init() {
  let busy = false;
  store.subscribe(operable, (ok) => ($('step-run').disabled = !ok), { now: true });

  /** The step metrics of a trial document: per source, per axis (from `runs[0].step`). */
  function render(doc) {
    const run = (doc.runs || [])[0];
    const st = doc.request && (doc.request.strategies || [])[0];
    showStep(run && run.step, `${st || ''} · trial ${doc.id} on the twin`, { trialId: String(doc.id) });
  }

  $('step-run').addEventListener('click', async () => {
    if (busy) return;
    const strategy = activeStrategy(store.get());
    if (!strategy) return setMsg('step-msg', 'No active strategy yet.');
    busy = true;
    setMsg('step-msg', `step run of ${strategy} with the current gains…`, 'info');
    try {
      const q = await api('POST', '/api/trials', { trajectory: 'step', strategy, repeats: 1, seed: 1, on: 'sim', gains: 'live' });
      events.emit('trial-queued', { id: q.id, open: false });
      const doc = await finished(q.id);
      const full = doc.runs ? doc : await api('GET', `/api/trials/${q.id}`);
      if (full.state !== 'done') throw new Error(`The step run ended ${full.state}: ${full.error || ''}`);
      render(full);
      setMsg('step-msg', '');
    } catch (e) {
      setMsg('step-msg', errorText(e));
    } finally {
      busy = false;
    }
  });
}
