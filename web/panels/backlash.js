// The backlash estimate of the last live run (`backlash-estimate` in the tuning dock): per joint
// "1.49° ± 0.08°" or "not observable", from GET /api/identify/backlash, fetched when the page
// loads and again each time a live run ends (its `run` frame). On a rig without link-side
// encoders (the 3-RRR) the server's 409 sentence is shown instead.

import { api } from '../api.js';
import { events } from '../store.js';
import { $, h, errorText } from '../dom.js';

export function init() {
  let seq = 0; // a reply older than the newest request is dropped

  const box = () => $('backlash-estimate');

  function say(text, state) {
    const el = box();
    el.dataset.state = state;
    delete el.dataset.source;
    el.replaceChildren(h('p', { class: 'hint', text }));
  }

  /** Shows a backlash report (`{source, samples, joints: [...]}`). */
  function render(doc) {
    const el = box();
    el.dataset.state = 'estimate';
    el.dataset.source = doc.source || '';
    const deg = (x) => `${x.toFixed(2)}°`;
    const rows = (doc.joints || []).map((j) =>
      h(
        'li',
        {
          dataset: {
            joint: String(j.joint),
            observable: String(!!j.observable),
            backlashDeg: j.observable ? String(j.backlash_deg) : '',
            uncertaintyDeg: j.observable ? String(j.uncertainty_deg) : '',
          },
        },
        h('span', { class: 'bl-joint', text: `joint ${j.joint}` }),
        ' ',
        j.observable
          ? h('span', { class: 'bl-value', text: `${deg(j.backlash_deg)} ± ${deg(j.uncertainty_deg)}`, title: `${j.reversals} load reversals; lost motion ${deg(j.lost_motion_deg)} with the gear's windup` })
          : h('span', { class: 'bl-value bl-none', text: 'not observable (load never reversed)' }),
      ),
    );
    el.replaceChildren(h('p', { class: 'bl-caption', text: `backlash · ${doc.source}` }), h('ul', { class: 'bl-joints' }, ...rows));
  }

  async function load() {
    const mine = ++seq;
    try {
      const doc = await api('GET', '/api/identify/backlash');
      if (mine === seq) render(doc);
    } catch (e) {
      if (mine !== seq) return;
      if (e.status === 404) say('Backlash: shown after a live run ends.', 'none');
      else if (e.status === 409) say(`Backlash: ${e.message}`, 'unsupported');
      else say(`Backlash: ${errorText(e)}`, 'error');
    }
  }

  // A `run` frame: an ended run has a new estimate.
  events.on('run', (m) => {
    if (m.event === 'completed' || m.event === 'stopped' || m.event === 'fault') load();
  });
  load();
}
