// The tune action of the tuning dock: a robust search of the active strategy's outer-loop gains
// on the simulated twin (`POST /api/tunes`, the step trajectory, a small robustness set), its
// queued/running progress (`GET /api/tunes/{id}`), the objective before and after and the
// held-out check, and "Apply tuned gains" (`PUT /api/gains`, operator only). On load the page
// shows the server's newest tuning (`GET /api/tunes`, again for each new rig document), so a
// viewer sees it too. Tune and apply are enabled from `operable` and the tuning shown.

import { api } from '../api.js';
import { fmt } from '../scope.js';
import { store, operable, activeStrategy } from '../store.js';
import { putGains } from '../actions.js';
import { $, h, setMsg, errorText } from '../dom.js';

/** The trajectory every tuning from the page runs: the rig's short default step. */
const TRAJECTORY = 'step';
/** Held-out variants: enough for a check, few enough to finish in seconds. */
const HELD_OUT = 2;
const POLL_MS = 500;

/** A number, or `–` when the server says `null` (the start gains fault). */
const num = (v) => (v == null ? '–' : fmt(v));

export function init() {
  /** The tuning shown: the newest one the server has, or the one we started. */
  let doc = null;
  let polling = false;

  const done = () => !!(doc && doc.state === 'done' && doc.result);
  const running = () => !!(doc && (doc.state === 'queued' || doc.state === 'running'));

  /** No second tuning while one runs; apply only a finished result. */
  function enable() {
    const ok = operable(store.get());
    $('tune-start').disabled = !(ok && !running());
    $('tune-apply').disabled = !(ok && done());
  }
  store.subscribe(operable, enable, { now: true });

  function render() {
    const box = $('tune-result');
    box.dataset.state = doc ? doc.state : '';
    box.dataset.tuneId = doc ? String(doc.id) : '';
    if (!doc) {
      box.replaceChildren();
    } else if (running()) {
      const what = doc.state === 'queued' ? 'queued' : `running · ${doc.evaluations} evaluations`;
      box.replaceChildren(h('p', { class: 'hint', dataset: { progress: String(doc.evaluations) }, text: `Tuning ${doc.id}: ${what} (${doc.iterations} iterations)` }));
    } else if (doc.state === 'failed') {
      box.replaceChildren(h('p', { class: 'msg', dataset: { kind: 'error' }, text: `Tuning ${doc.id} failed: ${doc.error || 'no reason given'}` }));
    } else {
      box.replaceChildren(result(doc));
    }
    const apply = $('tune-apply');
    apply.title = done() ? `PUT tuning ${doc.id}'s gains onto the live ${doc.result.strategy} gains (operator only)` : 'No finished tuning to apply';
    enable();
  }

  /** The result: gains start → tuned, the objective before → after, the held-out check. */
  function result(d) {
    const r = d.result;
    const row = (label, stat, before, after) =>
      h('tr', { dataset: { stat } }, h('th', { text: label }), h('td', { dataset: { v: 'before' }, text: num(before) }), h('td', { dataset: { v: 'after' }, text: num(after) }));
    const gains = Object.entries(r.gains).map(([name, g]) =>
      h('tr', { dataset: { gain: name } }, h('th', { text: name }), h('td', { dataset: { v: 'start' }, text: fmt(g.start) }), h('td', { dataset: { v: 'tuned' }, text: fmt(g.tuned) })),
    );
    return h(
      'div',
      {},
      h(
        'table',
        { class: 'results-table tune-table' },
        h('caption', { text: `tuning ${d.id} · ${r.strategy} · ${r.trajectory} · ${r.objective.aggregate} ${r.objective.of}` }),
        h('thead', {}, h('tr', {}, h('th', {}), h('th', { text: 'before' }), h('th', { text: 'after' }))),
        h(
          'tbody',
          {},
          row(`search (${r.training.length} variants)`, 'objective', r.before, r.after),
          row(`held out (${r.held_out.variants.length})`, 'held_out', r.held_out.before, r.held_out.after),
        ),
      ),
      h(
        'table',
        { class: 'results-table tune-table' },
        h('thead', {}, h('tr', {}, h('th', { text: 'gain' }), h('th', { text: 'start' }), h('th', { text: 'tuned' }))),
        h('tbody', {}, ...gains),
      ),
    );
  }

  /** Polls the shown tuning until it is done or failed. */
  async function poll() {
    if (polling) return;
    polling = true;
    try {
      while (running()) {
        await new Promise((r) => setTimeout(r, POLL_MS));
        try {
          doc = await api('GET', `/api/tunes/${doc.id}`);
        } catch (e) {
          setMsg('tune-msg', errorText(e));
          if (e && e.status === 404) doc = null; // the server restarted
          continue;
        }
        render();
      }
    } finally {
      polling = false;
      render();
    }
  }

  $('tune-start').addEventListener('click', async () => {
    if (running()) return;
    const strategy = activeStrategy(store.get());
    if (!strategy) return setMsg('tune-msg', 'No active strategy yet.');
    const iterations = Number($('tune-iterations').value);
    const body = { strategy, trajectory: TRAJECTORY, robust: $('tune-robust').value.trim(), iterations, held_out: HELD_OUT };
    setMsg('tune-msg', `queuing a tuning of ${strategy}…`, 'info');
    try {
      doc = await api('POST', '/api/tunes', body);
      setMsg('tune-msg', '');
    } catch (e) {
      // Refused (a bad robustness set, too many iterations, a full queue): nothing was queued.
      return setMsg('tune-msg', errorText(e));
    }
    render();
    poll();
  });

  $('tune-apply').addEventListener('click', async () => {
    if (!done()) return;
    const r = doc.result;
    const gains = Object.fromEntries(Object.entries(r.gains).map(([name, g]) => [name, g.tuned]));
    try {
      await putGains({ [r.strategy]: gains });
      setMsg('tune-msg', `Applied tuning ${doc.id}'s gains to ${r.strategy}.`, 'ok');
    } catch (e) {
      setMsg('tune-msg', errorText(e));
    }
  });

  /** The server's newest tuning (one running on, or a result to apply). */
  async function load() {
    try {
      const list = await api('GET', '/api/tunes');
      const newest = (list.tunes || [])[0];
      if (newest && (!doc || newest.id >= doc.id)) doc = newest;
    } catch (e) {
      return setMsg('tune-msg', `Tunings: ${errorText(e)}`);
    }
    render();
    poll();
  }

  store.subscribe('rig', load);
}
