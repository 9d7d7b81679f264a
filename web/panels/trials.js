// Trials: launch (with the current gains by default), progress, the paper-style results
// table, the gains a stored trial used (`trial-gains`), the stored list, and a plot of one
// repeat's errors fetched per strategy, already decimated by the server.
//
// The stored list is the store's `trials` (reloaded for each new rig document and when a trial
// ends); the progress bar follows this page's trials (its own and the `trial-queued` events) and
// the `trial` frames.

import { api } from '../api.js';
import { StaticPlot } from '../plots.js';
import { mapChannels, sourceLabel, SOURCE_ORDER, axisList } from '../channels.js';
import { fmt } from '../scope.js';
import { store, events, operable } from '../store.js';
import { $, h, setMsg, errorText, onLayoutResize, strategyColor } from '../dom.js';
import { specOf, fillSelect, paramsFollow } from './trajectories.js';

const FINISHED = new Set(['done', 'failed', 'aborted', 'cancelled']);

/** `backlash_deg=1.2, dual.kpo=0.8` → {backlash_deg: 1.2, "dual.kpo": 0.8}. */
export function parseOverrides(text) {
  const out = {};
  for (const part of text.split(/[,;\s]+/).filter(Boolean)) {
    const m = /^([A-Za-z0-9_.-]+)=(.+)$/.exec(part);
    if (!m) throw new Error(`Overrides: \`${part}\` is not KEY=VALUE.`);
    const v = Number(m[2]);
    if (!Number.isFinite(v)) throw new Error(`Overrides: \`${m[1]}\` needs a number, not \`${m[2]}\`.`);
    out[m[1]] = v;
  }
  return out;
}

function requestSummary(r, all) {
  if (!r) return { strategies: 'all', list: all || [], trajectory: '?', repeats: '?', on: '?' };
  const list = r.strategies && r.strategies.length ? r.strategies : r.strategy ? [r.strategy] : all || [];
  return { strategies: list.join(', '), list, trajectory: r.trajectory ?? '?', repeats: r.repeats ?? '', on: r.on ?? 'sim' };
}

/** Builds the trials card; returns its model (`trial`), for automation only. */
export function init() {
  const trial = {
    watching: null, // id whose progress the bar shows
    watchedDone: false, // ...and it has finished
    open: null, // id shown in the results
    doc: null, // its document
    pollTimer: null,
    plots: [],
    listTimer: null,
    seq: 0,
    quiet: new Set(), // ids followed but not opened when done (the step run shows its own)
  };
  const rigStrategies = () => {
    const rig = store.get().rig;
    return (rig && rig.strategies) || [];
  };

  store.subscribe(operable, (ok) => ($('trial-start').disabled = !ok), { now: true });

  // Its own trajectory select, from the store's list; an upload from this page is chosen.
  const trajSelect = $('trial-trajectory');
  store.subscribe('trajectories', () => fillSelect(trajSelect));
  events.on('trajectory-uploaded', (name) => fillSelect(trajSelect, name));
  paramsFollow(trajSelect, $('trial-trajectory-params'));

  // A new rig: one checkbox per strategy, all checked; the stored list.
  store.subscribe('rig', (rig) => {
    if (!rig) return;
    const list = rig.strategies || [];
    const box = $('trial-strategies');
    const checked = new Set([...box.querySelectorAll('input:checked')].map((i) => i.value));
    const first = !box.children.length;
    box.replaceChildren(
      ...list.map((s) =>
        h('label', { class: 'check' }, h('input', { type: 'checkbox', value: s, testid: `trial-strategy-${s}`, checked: first || checked.has(s) }), s),
      ),
    );
    load();
  });

  /** Queues a trial; resolves to its queued document (or throws an ApiError). */
  async function start(req) {
    const doc = await api('POST', '/api/trials', req);
    watch(doc.id);
    load();
    return doc;
  }

  // Another part of the page queued one (the step run): followed, opened when done unless not.
  events.on('trial-queued', ({ id, open }) => {
    if (open === false) trial.quiet.add(id);
    watch(id);
    load();
  });

  $('trial-form').addEventListener('submit', async (ev) => {
    ev.preventDefault();
    const all = [...$('trial-strategies').querySelectorAll('input')].map((i) => i.value);
    const chosen = [...$('trial-strategies').querySelectorAll('input:checked')].map((i) => i.value);
    if (!chosen.length) return setMsg('trial-msg', 'Choose at least one strategy.');
    const req = {
      trajectory: specOf($('trial-trajectory').value, $('trial-trajectory-params').value),
      repeats: Math.max(1, Math.round(Number($('trial-repeats').value) || 1)),
      seed: Math.max(0, Math.round(Number($('trial-seed').value) || 0)),
      on: $('trial-on').value,
      gains: $('trial-gains-from').value,
    };
    if (chosen.length === 1) req.strategy = chosen[0];
    else if (chosen.length < all.length) req.strategies = chosen;
    try {
      const ov = parseOverrides($('trial-overrides').value);
      if (Object.keys(ov).length) req.overrides = ov;
    } catch (e) {
      return setMsg('trial-msg', e.message);
    }
    try {
      const doc = await start(req);
      setMsg('trial-msg', `Trial ${doc.id} ${doc.state || 'queued'}.`, 'ok');
    } catch (e) {
      setMsg('trial-msg', errorText(e));
    }
  });

  function showProgress(id, state, progress) {
    if (id !== trial.watching) return;
    const p = Number.isFinite(progress) ? progress : state === 'done' ? 1 : 0;
    $('trial-progress').value = p;
    $('trial-progress-text').textContent = `trial ${id}: ${state} ${Math.round(p * 100)} %`;
    $('trial-progress').dataset.state = state;
  }

  /** Follows one trial's progress (polling, plus WebSocket events) and opens it when done. */
  function watch(id) {
    trial.watching = id;
    trial.watchedDone = false;
    clearTimeout(trial.pollTimer);
    showProgress(id, 'queued', 0);
    const poll = async () => {
      if (trial.watching !== id) return;
      try {
        const doc = await api('GET', `/api/trials/${id}`);
        showProgress(id, doc.state, doc.progress);
        if (FINISHED.has(doc.state)) {
          trial.watchedDone = true;
          load();
          if (!trial.quiet.delete(id)) open(id, doc);
          return;
        }
      } catch (e) {
        setMsg('trial-msg', errorText(e));
      }
      trial.pollTimer = setTimeout(poll, 700);
    };
    trial.pollTimer = setTimeout(poll, 300);
  }

  events.on('trial', (m) => {
    // A trial started elsewhere (another screen, a script) is followed when ours is finished,
    // so a projector's window shows the comparison the lab is running.
    const idle = trial.watching == null || trial.watchedDone;
    if (idle && m.id !== trial.watching && (m.state === 'queued' || m.state === 'running')) watch(m.id);
    showProgress(m.id, m.state, m.progress);
    if (FINISHED.has(m.state)) {
      clearTimeout(trial.listTimer);
      trial.listTimer = setTimeout(load, 200);
    }
  });

  /** GET /api/trials into the store, newest first. */
  async function load() {
    try {
      const doc = await api('GET', '/api/trials');
      store.set({ trials: (doc.trials || []).slice().sort((a, b) => b.id - a.id) });
    } catch (e) {
      setMsg('trial-msg', `Trials: ${errorText(e)}`);
    }
  }

  /** The stored list; one still queued or running is followed when ours is finished. */
  store.subscribe('trials', (rows) => {
    const active = rows.filter((t) => t.state === 'queued' || t.state === 'running').pop();
    if (active && (trial.watching == null || trial.watchedDone) && active.id !== trial.watching) watch(active.id);
    const tbody = $('trial-list').querySelector('tbody');
    tbody.replaceChildren(
      ...rows.slice(0, 100).map((t) => {
        const r = requestSummary(t.request, rigStrategies());
        const created = t.created ? new Date(t.created) : null;
        const stateText = t.state === 'running' ? `running ${Math.round((t.progress || 0) * 100)} %` : t.state;
        return h(
          'tr',
          { testid: `trial-row-${t.id}`, dataset: { state: t.state }, class: t.id === trial.open ? 'open' : '' },
          h('td', { text: t.id }),
          h('td', { text: created && !isNaN(created) ? created.toLocaleString() : t.created || '', title: t.created || '' }),
          h('td', { text: t.rig || '' }),
          h('td', { text: r.trajectory }),
          h('td', { text: r.strategies }),
          h('td', { text: r.repeats }),
          h('td', { text: r.on }),
          h('td', { text: stateText, class: `st-${t.state}` }),
          h(
            'td',
            { class: 'actions' },
            h('button', { type: 'button', class: 'small', testid: `trial-open-${t.id}`, text: 'open', onclick: () => open(t.id) }),
            t.state === 'done' ? h('a', { href: `/api/trials/${t.id}/samples.csv`, download: `trial-${t.id}-samples.csv`, testid: `trial-csv-${t.id}`, text: 'csv' }) : null,
          ),
        );
      }),
    );
  });

  $('trial-refresh').addEventListener('click', load);

  /** The gains the trial used, per strategy run (and where they came from). */
  function gainsTable(req) {
    const box = $('trial-gains');
    const gains = req && req.gains;
    if (!gains || !Object.keys(gains).length) {
      box.replaceChildren(h('p', { class: 'hint', text: 'This trial did not record its gains.' }));
      return;
    }
    const from = req.gains_from;
    const fromText = typeof from === 'string' ? (from === 'live' ? 'the console’s gains when it was queued' : 'the rig’s defaults') : from ? 'values asked for, over the defaults' : 'unknown';
    const gains0 = store.get().gains;
    const defaults = (gains0 && gains0.schema) || {};
    const rows = Object.entries(gains).map(([s, g]) =>
      h(
        'tr',
        { dataset: { strategy: s } },
        h('th', { text: s }),
        h(
          'td',
          {},
          ...Object.entries(g).map(([name, v]) => {
            const def = ((defaults[s] || {})[name] || {}).default;
            const changed = Number.isFinite(def) && Number.isFinite(v) && Math.abs(v - def) > 1e-9 * Math.max(1, Math.abs(def));
            return h('span', { class: `tg${changed ? ' changed' : ''}`, dataset: { gain: name, value: String(v) }, title: changed ? `default ${def}` : 'default', text: `${name} ${fmt(v)}` });
          }),
        ),
      ),
    );
    box.replaceChildren(h('table', { class: 'results-table gains-used' }, h('caption', { text: `gains used: ${fromText}` }), h('tbody', {}, ...rows)));
  }

  /** Shows one stored trial: header, its gains, paper-style results table, samples plot. */
  async function open(id, doc) {
    trial.open = id;
    for (const tr of $('trial-list').querySelectorAll('tr.open')) tr.classList.remove('open');
    const row = $(`trial-row-${id}`);
    if (row) row.classList.add('open');
    if (!doc || !doc.runs) {
      try {
        doc = await api('GET', `/api/trials/${id}`);
      } catch (e) {
        setMsg('trial-msg', errorText(e));
        return;
      }
    }
    if (trial.open !== id) return;
    trial.doc = doc;
    const r = requestSummary(doc.request, rigStrategies());
    const head = $('trial-head');
    head.replaceChildren(
      h('b', { text: `Trial ${id}` }),
      ` · ${r.trajectory} · ${r.strategies} · ${r.repeats} repeats · seed ${doc.request?.seed ?? '–'} · on ${r.on} · ${doc.state}`,
      h('a', { href: `#trial=${id}`, class: 'permalink', title: 'A link to this trial', text: ' #' }),
    );
    downloads(id, doc);
    if (location.hash !== `#trial=${id}` && /^#(trial|run)=/.test(location.hash || '#trial=')) history.replaceState(null, '', `#trial=${id}`);
    head.dataset.trialId = String(id);
    gainsTable(doc.request);
    const results = $('trial-results');
    results.dataset.trialId = String(id);
    if (doc.state === 'failed') {
      const err = doc.error && typeof doc.error === 'object' ? doc.error.message || JSON.stringify(doc.error) : doc.error;
      results.replaceChildren(h('p', { class: 'msg', dataset: { kind: 'error' }, text: `Failed: ${err || 'no reason given'}` }));
    } else if (doc.result) {
      results.replaceChildren(...resultTables(doc.result));
    } else {
      results.replaceChildren(h('p', { class: 'hint', text: `No result yet (${doc.state}).` }));
    }
    clearPlot();
    if (doc.state === 'done') setupPlot(doc);
  }

  /**
   * Links to every figure and download of a done trial (`trial-downloads`): the figures of
   * each axis (SVG, PNG), the samples (CSV, Parquet) and the MCAP recording; on the 3-RRR, the
   * path figure drawn in the view.
   */
  function downloads(id, doc) {
    const box = $('trial-downloads');
    const fig = $('trial-figure');
    fig.replaceChildren();
    if (doc.state !== 'done') {
      box.replaceChildren();
      return;
    }
    const base = `/api/trials/${id}`;
    const link = (href, text, testid, file) => h('a', { href, text, testid, download: file || '' });
    const axes = axisList(store.get()).map((a) => a.name.replace(/_[^_]+$/, ''));
    const rrr = store.get().rig && store.get().rig.rig === 'rrr3';
    const figures = [...(rrr ? ['path'] : []), ...axes];
    box.replaceChildren(
      'Downloads: ',
      link(`${base}/samples.csv`, 'samples.csv', 'trial-csv', `trial-${id}-samples.csv`),
      ' · ',
      link(`${base}/samples.parquet`, 'samples.parquet', 'trial-parquet', `trial-${id}-samples.parquet`),
      ' · ',
      link(`${base}/recording.mcap`, 'recording.mcap', 'trial-mcap', `trial-${id}.mcap`),
      h('br'),
      'Figures: ',
      ...figures.flatMap((a, k) => [
        k ? ' · ' : '',
        `${a} `,
        link(`${base}/plot.svg?axis=${a}`, 'SVG', `trial-svg-${a}`, `trial-${id}-${a}.svg`),
        '/',
        link(`${base}/plot.png?axis=${a}`, 'PNG', `trial-png-${a}`, `trial-${id}-${a}.png`),
        ...(a === 'path' ? [] : [' (error ', link(`${base}/plot.svg?axis=${a}&kind=error`, 'SVG', `trial-svg-${a}-error`, `trial-${id}-${a}-error.svg`), ')']),
      ]),
    );
    if (rrr) fig.replaceChildren(h('img', { src: `${base}/plot.svg?axis=path`, alt: `trial ${id}: the path, desired and measured`, class: 'trial-path', testid: 'trial-path-figure' }));
  }

  /** Axis names in the rig's order, then the rest (path_mm). */
  function orderAxes(names) {
    const order = axisList(store.get()).map((a) => a.name);
    return [...order.filter((n) => names.has(n)), ...[...names].filter((n) => !order.includes(n)).sort()];
  }

  /**
   * The papers' tables, one per error source: max and RMS per axis for each strategy, each
   * non-single strategy followed by its improvement over single in %.
   */
  function resultTables(result) {
    const strategies = Object.keys(result.strategies || {});
    const order = rigStrategies();
    strategies.sort((a, b) => (order.indexOf(a) + 1 || 99) - (order.indexOf(b) + 1 || 99));
    const srcSet = new Set();
    for (const s of strategies) for (const src of Object.keys(result.strategies[s].metrics || {})) srcSet.add(src);
    const sources = [...SOURCE_ORDER.filter((s) => srcSet.has(s)), ...[...srcSet].filter((s) => !SOURCE_ORDER.includes(s))];
    const unit = (axis) => axis.split('_').pop();
    const base = (axis) => axis.replace(/_[^_]+$/, '');
    const num = (v, d = 2) => (Number.isFinite(v) ? v.toFixed(d) : '–');
    const out = [];
    let anyPaper = false;
    for (const src of sources) {
      const axisSet = new Set();
      for (const s of strategies) for (const a of Object.keys((result.strategies[s].metrics || {})[src] || {})) axisSet.add(a);
      const axes = orderAxes(axisSet);
      const table = h('table', { class: 'results-table', dataset: { source: src } });
      table.append(
        h('caption', {}, `${sourceLabel(src)} error · ${result.trajectory ?? ''} · mean of ${result.repeats ?? '?'} repeat${result.repeats === 1 ? '' : 's'}, seed ${result.seed ?? '?'}`),
        h(
          'thead',
          {},
          h('tr', {}, h('th', { text: 'strategy' }), ...axes.map((a) => h('th', { text: `max ${base(a)} ${unit(a)}` })), ...axes.map((a) => h('th', { text: `RMS ${base(a)} ${unit(a)}` }))),
        ),
      );
      const tbody = h('tbody');
      for (const s of strategies) {
        const m = (result.strategies[s].metrics || {})[src] || {};
        const paper = ((result.strategies[s].paper || {})[src]) || {};
        // Our value, and the paper's in brackets where the paper has one.
        const cell = (a, stat) => {
          const ours = m[a] && m[a][stat];
          const theirs = paper[a] && paper[a][stat];
          if (Number.isFinite(theirs)) anyPaper = true;
          return h(
            'td',
            { dataset: { axis: a, stat }, title: String(ours) },
            num(ours),
            Number.isFinite(theirs) ? h('span', { class: 'paper-value', dataset: { paper: String(theirs) }, text: ` [${num(theirs)}]` }) : null,
          );
        };
        tbody.append(
          h(
            'tr',
            { dataset: { strategy: s, source: src, kind: 'metrics' } },
            h('th', { text: s }),
            ...axes.map((a) => cell(a, 'max')),
            ...axes.map((a) => cell(a, 'rms')),
          ),
        );
        const imp = (result.strategies[s].improvement_pct || {})[src] || null;
        if (imp && s !== 'single') {
          const pct = (v) => (Number.isFinite(v) ? `${v >= 0 ? '' : '−'}${Math.abs(v).toFixed(0)} %` : '–');
          const cls = (v) => (Number.isFinite(v) ? (v > 0 ? 'better' : v < 0 ? 'worse' : '') : '');
          tbody.append(
            h(
              'tr',
              { class: 'improvement', dataset: { strategy: s, source: src, kind: 'improvement' } },
              h('th', { text: `${s} vs single` }),
              ...axes.map((a) => h('td', { class: cls(imp[a] && imp[a].max), dataset: { axis: a, stat: 'max_pct' }, text: pct(imp[a] && imp[a].max) })),
              ...axes.map((a) => h('td', { class: cls(imp[a] && imp[a].rms), dataset: { axis: a, stat: 'rms_pct' }, text: pct(imp[a] && imp[a].rms) })),
            ),
          );
        }
      }
      table.append(tbody);
      out.push(table);
    }
    const timing = h('table', { class: 'results-table timing' });
    timing.append(
      h('caption', { text: 'run time' }),
      h('thead', {}, h('tr', {}, h('th', { text: 'strategy' }), h('th', { text: 'simulated s' }), h('th', { text: 'wall s' }), h('th', { text: '× real time' }))),
      h(
        'tbody',
        {},
        ...strategies.map((s) => {
          const r = result.strategies[s];
          return h('tr', { dataset: { strategy: s } }, h('th', { text: s }), h('td', { text: num(r.simulated_s, 1) }), h('td', { text: num(r.wall_s, 3) }), h('td', { text: num(r.realtime_factor, 0) }));
        }),
      ),
    );
    out.push(timing);
    if (anyPaper) {
      const which = store.get().rig && store.get().rig.rig === 'rrr3' ? 'the 3-RRR paper, Table 1 (single = no correction)' : 'the MaPaMan-I paper, Tables III–V';
      out.unshift(h('p', { class: 'hint', testid: 'paper-values', text: `[ ] the paper's value: ${which}, measured on its rig.` }));
    }
    if (!sources.length) out.unshift(h('p', { class: 'hint', text: 'The result has no metrics.' }));
    return out;
  }

  function clearPlot() {
    for (const p of trial.plots) p.destroy();
    trial.plots = [];
    $('trial-plot-tools').hidden = true;
    $('trial-plot-note').textContent = '';
  }

  /** The source and repeat selects of a done trial (repeats counted from 0, as in the API). */
  function setupPlot(doc) {
    const S = store.get();
    const channels = new Set((S.hello && S.hello.channels ? S.hello.channels.map((c) => (typeof c === 'string' ? c : c.name)) : []));
    const map = mapChannels(S, channels);
    trial.map = map;
    const srcSel = $('trial-source');
    const prev = srcSel.value;
    srcSel.replaceChildren(...map.sources.map((s) => h('option', { value: s, text: sourceLabel(s) })));
    if (map.sources.includes(prev)) srcSel.value = prev;
    const n = Math.max(1, Number(doc.request && doc.request.repeats) || 1);
    $('trial-repeat').replaceChildren(...Array.from({ length: n }, (_, k) => h('option', { value: String(k), text: `repeat ${k}` })));
    $('trial-plot-tools').hidden = false;
    drawPlot();
  }

  /** Per axis, the tracking error of each strategy over the run (one repeat, one source). */
  async function drawPlot() {
    const doc = trial.doc;
    const map = trial.map;
    if (!doc || !map) return;
    const seq = ++trial.seq;
    const src = $('trial-source').value;
    const rep = Number($('trial-repeat').value) || 0;
    const strategies = requestSummary(doc.request, rigStrategies()).list;
    const axes = map.axes.filter((a) => a.d && a.measured[src]);
    const box = $('trial-plot');
    if (!axes.length || !strategies.length) {
      clearPlot();
      $('trial-plot-note').textContent = 'this trial has no error channels to plot.';
      return;
    }
    $('trial-plot-note').textContent = 'loading samples…';
    const names = axes.flatMap((a) => [a.d, a.measured[src]]).join(',');
    const width = Math.max(300, box.clientWidth || 600);
    let docs;
    try {
      docs = await Promise.all(
        strategies.map((s) => api('GET', `/api/trials/${doc.id}/samples?${new URLSearchParams({ strategy: s, repeat: String(rep), channels: names, max_points: String(Math.round(width)) })}`)),
      );
    } catch (e) {
      if (seq === trial.seq) $('trial-plot-note').textContent = `samples: ${errorText(e)}`;
      return;
    }
    if (seq !== trial.seq) return;
    for (const p of trial.plots) p.destroy();
    trial.plots = [];
    // Strategies may differ in length: plot each on the first's times where they overlap.
    const n = Math.min(...docs.map((d) => d.t_s.length));
    const x = docs[0].t_s.slice(0, n);
    for (const a of axes) {
      const ys = docs.map((d) => {
        const dd = d.channels[a.d] || [];
        const mm = d.channels[a.measured[src]] || [];
        return Array.from({ length: n }, (_, i) => (dd[i] == null || mm[i] == null ? null : dd[i] - mm[i]));
      });
      const wrap = h('div', { class: 'scope' }, h('div', { class: 'scope-head' }, h('span', { class: 'scope-title', text: `${a.base} error (${a.unit}), ${src}` })));
      box.append(wrap);
      const p = new StaticPlot(wrap, { series: strategies.map((s) => ({ label: s, color: strategyColor(s) })), height: 150, testid: `trial-plot-${a.name}` });
      p.set(x, ys);
      const destroy = p.destroy.bind(p);
      p.destroy = () => {
        destroy();
        wrap.remove();
      };
      trial.plots.push(p);
    }
    const decimated = docs.some((d) => d.decimated);
    $('trial-plot-note').textContent = `${strategies.length} strategies · repeat ${rep} · ${docs[0].samples} samples each${decimated ? `, ${n} points drawn` : ''} · error = desired − measured`;
  }

  // `#trial=ID` opens that trial: a link one can share (once the rig is known: the view's
  // axes and figures are the rig's).
  const fromHash = () => {
    const m = /^#trial=(\d{1,15})$/.exec(location.hash);
    if (m && store.get().rig && Number(m[1]) !== trial.open) open(Number(m[1]));
  };
  window.addEventListener('hashchange', fromHash);
  store.subscribe('rig', fromHash, { now: true });

  $('trial-source').addEventListener('change', drawPlot);
  $('trial-repeat').addEventListener('change', drawPlot);
  onLayoutResize(() => {
    for (const p of trial.plots) p.resize();
  });
  return trial;
}
