// The frequency response of one joint (POST /api/identify/frequency, on the twin with the
// active strategy's live gains): a Bode view (`bode-plot`: magnitude and phase of the plant
// seen by the motor encoder and by the link side, and of the open loop; x is log10 of the
// frequency), the margins with their uncertainties (`margins`), and the gains for the margin
// target beside the current ones with their predicted margins (`suggested-gains`), applied
// through the normal gains path (PUT /api/gains).

import { api } from '../api.js';
import { StaticPlot } from '../plots.js';
import { store, operable, activeStrategy } from '../store.js';
import { $, h, setMsg, errorText, plain } from '../dom.js';

const FINISHED = new Set(['done', 'failed', 'cancelled', 'aborted']);
const COLORS = { motor: '#4c9be8', link: '#e8a94c', loop: '#9be84c' };

export function init() {
  let plots = [];
  let busy = false;
  store.subscribe(operable, (ok) => ($('bode-start').disabled = !ok || busy), { now: true });

  function draw(doc) {
    for (const p of plots) p.destroy();
    plots = [];
    const box = $('bode-plot');
    box.replaceChildren();
    const x = doc.points.map((p) => Math.log10(p.f_hz));
    const col = (k, f) => doc.points.map((p) => (p[k] && Number.isFinite(p[k][f]) ? p[k][f] : null));
    const series = [
      { label: 'motor', color: COLORS.motor },
      { label: 'link', color: COLORS.link },
      { label: 'open loop', color: COLORS.loop },
    ];
    const mag = new StaticPlot(box, { series, height: 140, testid: 'bode-magnitude' });
    mag.set(x, [col('motor', 'mag_db'), col('link', 'mag_db'), col('open_loop', 'mag_db')]);
    const ph = new StaticPlot(box, { series, height: 140, testid: 'bode-phase' });
    ph.set(x, [col('motor', 'phase_deg'), col('link', 'phase_deg'), col('open_loop', 'phase_deg')]);
    plots = [mag, ph];
    const low = doc.points.filter((p) => p.coherence != null && p.coherence < 0.8).length;
    box.append(h('p', { class: 'hint', text: `x: log10 of the frequency (Hz); magnitudes in dB (plants rad/V), phases in degrees. ${low} of ${doc.points.length} lines have a coherence below 0.8.` }));
  }

  function margins(doc) {
    const u = doc.uncertainty || {};
    const v = (x, s, unit) => (x == null ? '–' : `${x.toFixed(1)}${s != null ? ` ± ${s.toFixed(1)}` : ''} ${unit}`);
    $('margins').replaceChildren(
      h('span', { dataset: { stat: 'phase_margin_deg' }, text: `PM ${v(doc.phase_margin_deg, u.phase_margin_deg, '°')}` }),
      ' · ',
      h('span', { dataset: { stat: 'gain_margin_db' }, text: `GM ${v(doc.gain_margin_db, u.gain_margin_db, 'dB')}` }),
      ' · ',
      h('span', { dataset: { stat: 'bandwidth_hz' }, text: `bandwidth ${v(doc.bandwidth_hz, u.bandwidth_hz, 'Hz')}` }),
      ' · ',
      h('span', { dataset: { stat: 'peak_sensitivity_db' }, text: `Ms ${v(doc.peak_sensitivity_db, u.peak_sensitivity_db, 'dB')}` }),
    );
  }

  function suggested(doc) {
    const box = $('suggested-gains');
    const s = doc.suggested_gains;
    if (!s) {
      box.replaceChildren(h('p', { class: 'hint', text: `No suggested gains: ${plain(doc.no_suggestion || 'none keep the margin target')}.` }));
      return;
    }
    const rows = Object.entries(s.gains).map(([k, v]) => h('tr', { dataset: { gain: k } }, h('th', { text: k }), h('td', { text: String(doc.gains[k]) }), h('td', { text: v.toPrecision(4) })));
    const p = s.predicted;
    const apply = h('button', { type: 'button', testid: 'suggested-apply', 'data-mutating': true, text: 'Apply' });
    apply.disabled = !operable(store.get());
    apply.addEventListener('click', async () => {
      try {
        await api('PUT', '/api/gains', { [doc.strategy]: s.gains });
        setMsg('bode-msg', `${doc.strategy} gains applied.`, 'ok');
      } catch (e) {
        setMsg('bode-msg', errorText(e));
      }
    });
    box.replaceChildren(
      h('table', { class: 'results-table' }, h('caption', { text: `${s.target} (PM ≥ ${s.target_phase_margin_deg}°, GM ≥ ${s.target_gain_margin_db} dB): predicted PM ${p.phase_margin_deg?.toFixed(1) ?? '–'}°, GM ${p.gain_margin_db?.toFixed(1) ?? '–'} dB, bandwidth ${p.bandwidth_hz?.toFixed(1) ?? '–'} Hz` }), h('thead', {}, h('tr', {}, h('th', { text: 'gain' }), h('th', { text: 'now' }), h('th', { text: 'suggested' }))), h('tbody', {}, ...rows)),
      apply,
    );
  }

  $('bode-start').addEventListener('click', async () => {
    if (busy) return;
    const strategy = activeStrategy(store.get());
    const joint = Number($('bode-joint').value) || 1;
    busy = true;
    $('bode-start').disabled = true;
    setMsg('bode-msg', `measuring joint ${joint} under ${strategy} on the twin…`, 'info');
    try {
      const q = await api('POST', '/api/identify/frequency', { joint, strategy, amplitude_deg: Number($('bode-amplitude').value) || 1 });
      let job = q;
      while (!FINISHED.has(job.state)) {
        await new Promise((r) => setTimeout(r, 500));
        job = await api('GET', `/api/identify/frequency/${q.id}`);
        $('bode-plot').dataset.progress = String(job.progress);
      }
      if (job.state !== 'done') throw new Error(`The measurement ended ${job.state}: ${plain(job.error || '')}`);
      $('bode-plot').dataset.jobId = String(job.id);
      draw(job.result);
      margins(job.result);
      suggested(job.result);
      setMsg('bode-msg', '');
    } catch (e) {
      setMsg('bode-msg', errorText(e));
    } finally {
      busy = false;
      $('bode-start').disabled = !operable(store.get());
    }
  });
}
