// The step run of the tuning dock: the rig's default step (`step` trajectory) as a one-repeat
// trial of the active strategy with the current gains, on the simulated plant; its rise time,
// overshoot and settling time per axis (`step-metrics`) as the server computed them from the
// run's samples (controller::step). The trials panel shows the trial's progress as for any
// trial this page queues (the `trial-queued` event), without opening it.

import { api } from '../api.js';
import { fmt } from '../scope.js';
import { sourceLabel } from '../channels.js';
import { store, events, operable, activeStrategy } from '../store.js';
import { $, h, setMsg, errorText } from '../dom.js';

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

export function init() {
  let busy = false;
  store.subscribe(operable, (ok) => ($('step-run').disabled = !ok), { now: true });

  /** The step metrics of a trial document: per source, per axis (from `runs[0].step`). */
  function render(doc) {
    const box = $('step-metrics');
    const run = (doc.runs || [])[0];
    const step = run && run.step;
    box.dataset.trialId = String(doc.id);
    if (!step || !Object.keys(step).length) {
      box.replaceChildren(h('p', { class: 'hint', text: `Trial ${doc.id}: no step response in its samples.` }));
      return;
    }
    const rows = [];
    for (const [src, axes] of Object.entries(step)) {
      for (const [axis, m] of Object.entries(axes)) {
        const unit = axis.split('_').pop();
        rows.push(
          h(
            'tr',
            { dataset: { source: src, axis } },
            h('th', { text: `${axis.replace(/_[^_]+$/, '')} · ${sourceLabel(src)}` }),
            h('td', { dataset: { stat: 'amplitude' }, text: `${fmt(m.amplitude)} ${unit}` }),
            // No rise time: the response never reached 90 % of the step (a PD loop held short
            // of the target by friction, say).
            h('td', { dataset: { stat: 'rise_s' }, text: m.rise_s == null ? 'not reached' : `${fmt(m.rise_s)} s` }),
            h('td', { dataset: { stat: 'overshoot_pct' }, text: m.overshoot_pct == null ? '–' : `${fmt(m.overshoot_pct)} %` }),
            h('td', { dataset: { stat: 'settling_s' }, text: m.settling_s == null ? 'not settled' : `${fmt(m.settling_s)} s` }),
          ),
        );
      }
    }
    const st = doc.request && (doc.request.strategies || [])[0];
    box.replaceChildren(
      h(
        'table',
        { class: 'results-table step-table' },
        h('caption', { text: `step response · ${st || ''} · trial ${doc.id} (10–90 % rise, settling within 2 %)` }),
        h('thead', {}, h('tr', {}, h('th', { text: 'axis' }), h('th', { text: 'step' }), h('th', { text: 'rise' }), h('th', { text: 'overshoot' }), h('th', { text: 'settling' }))),
        h('tbody', {}, ...rows),
      ),
    );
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
