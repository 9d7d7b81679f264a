// Live scopes: one chart per task axis (tracking and error), the XY path, the drive voltages
// and the joints, fed from the /ws telemetry subscribed to what is shown. Time is run time
// (s). A shared cursor with a read-out of every trace, markers of strategy and gain changes,
// e-stops and faults, a reference overlay (a frozen run or a stored trial's repeat), and
// drag-to-zoom with a way back to live.
//
// Rebuilt for each hello and rig document in the store; fed by the `telemetry` events; asks for
// its channels through the store's `subscription` (app.js sends it); marks the `marker` events.

import { api } from '../api.js';
import { Ring, Scope, Placeholder, fmt } from '../scope.js';
import { XYPlot } from '../plots.js';
import { mapChannels, derivedChannels, addDerived, sourceLabel } from '../channels.js';
import { store, events, loopState } from '../store.js';
import { $, h, setMsg, errorText, onLayoutResize, PALETTE, DESIRED } from '../dom.js';

/** The narrowest y range per unit: a still rig's noise stays a thin line. */
const MIN_SPAN = { deg: 0.05, mm: 0.05, V: 0.5 };

const JOINT_STYLE = {
  d_deg: { label: 'θ_d desired', color: DESIRED, dash: [6, 3] },
  cmd_deg: { label: 'command', color: PALETTE[1] },
  motor_deg: { label: 'motor', color: PALETTE[0] },
  rocker_deg: { label: 'rocker', color: PALETTE[2] },
};

/** Builds the live scopes; returns their model (`scope`), for automation only. */
export function init() {
  const scope = {
    ring: null,
    channelKey: '', // the hello's channel list, to know when to rebuild
    map: null,
    derived: [],
    source: null,
    windowS: 10,
    view: { mode: 'live', t0: null, t1: null }, // 'live' | 'paused' | 'zoom' (ring times)
    frozen: null, // {label, t (run s), cols}: a snapshot of the window, for the overlay
    reference: null, // what the overlay draws now
    markers: [], // [{t (ring time), kind, label}]
    charts: { tracking: [], error: [], joints: [], volts: [], xy: null },
    rateHz: null, // samples per second per channel of the subscription
    all: [],
    dirty: false,
    lastDraw: 0,
    maxFps: 15,
    drawMs: 0,
    frames: 0,
    seq: null,
    batches: 0,
    samples: 0,
    lagged: 0,
    missing: 0,
  };

  /** Ring time of run time 0: the current or last run's start; 0 before any run. */
  const offset = () => {
    const t = store.get().runStartRigS;
    return Number.isFinite(t) ? t : 0;
  };

  const hooks = {
    cursor: (chart, x) => showReadout(x),
    select: (x0, x1) => zoomTo(x0 + offset(), x1 + offset()),
  };

  /** (Re)builds every live chart for the hello's channels, the rig's axes and the source. */
  function build() {
    const S = store.get();
    if (!S.hello || !(S.rig || S.hello.axes)) return;
    const names = (S.hello.channels || []).map((c) => (typeof c === 'string' ? c : c.name));
    const units = Object.fromEntries((S.hello.channels || []).map((c) => (typeof c === 'string' ? [c, ''] : [c.name, c.unit])));
    const channels = new Set(names);
    const key = names.join(',');
    const rate = S.hello.rate_hz || (S.rig && S.rig.rate_hz) || 1000;
    if (!scope.ring || scope.channelKey !== key) {
      scope.ring = new Ring(Math.min(1 << 18, Math.ceil(rate * 62)));
      scope.channelKey = key;
      scope.seq = null;
    }
    scope.map = mapChannels(S, channels);
    scope.derived = derivedChannels(scope.map);

    const srcSel = $('error-source');
    if (!scope.map.sources.includes(scope.source)) scope.source = scope.map.sources[0] || null;
    srcSel.replaceChildren(...scope.map.sources.map((s) => h('option', { value: s, text: sourceLabel(s) })));
    if (scope.source) srcSel.value = scope.source;

    for (const c of scope.all) {
      visibility.unobserve(c.root);
      c.destroy();
    }
    scope.all = [];
    const src = scope.source;
    const tr = $('plot-tracking');
    const er = $('plot-error');
    const charts = { tracking: [], error: [], joints: [], volts: [], xy: null };

    scope.map.axes.forEach((a, i) => {
      const color = PALETTE[i % PALETTE.length];
      const series = [];
      if (a.d) series.push({ key: a.d, label: 'desired', color: DESIRED, dash: [6, 3] });
      if (a.measured[src]) series.push({ key: a.measured[src], label: src, color });
      const t = new Scope(tr, { title: `${a.base} (${a.unit})`, unit: a.unit, minSpan: MIN_SPAN[a.unit] || 0, series, testid: `plot-tracking-${a.name}`, hooks });
      if (!a.measured[src]) t.setNote(`no ${src} measurement of ${a.base}`);
      charts.tracking.push(t);
      const ek = `err:${src}:${a.name}`;
      const title = `${a.base} error (${a.unit})`;
      const testid = `plot-error-${a.name}`;
      charts.error.push(
        scope.derived.some((d) => d.key === ek)
          ? new Scope(er, { title, unit: a.unit, minSpan: (MIN_SPAN[a.unit] || 0) / 5, series: [{ key: ek, label: `${src} error`, color }], testid, hooks })
          : new Placeholder(er, { title, note: `no ${src} measurement of ${a.base}: choose another error source`, testid }),
      );
    });
    const pk = `err:${src}:path_mm`;
    if (scope.derived.some((d) => d.key === pk)) {
      charts.error.push(new Scope(er, { title: 'path error (mm)', unit: 'mm', minSpan: 0.01, series: [{ key: pk, label: `${src} |e|`, color: PALETTE[4] }], testid: 'plot-error-path_mm', hooks }));
    }

    // XY path: planar rigs (x_mm and y_mm axes).
    const ax = scope.map.axes.find((a) => a.name === 'x_mm');
    const ay = scope.map.axes.find((a) => a.name === 'y_mm');
    const xyWrap = $('plot-xy-wrap');
    xyWrap.hidden = !(ax && ay && ax.d && ay.d);
    if (!xyWrap.hidden) {
      const pairs = [{ x: ax.d, y: ay.d, label: 'desired', color: DESIRED, desired: true }];
      if (ax.measured[src] && ay.measured[src]) pairs.push({ x: ax.measured[src], y: ay.measured[src], label: src, color: PALETTE[0] });
      charts.xy = new XYPlot($('plot-xy-box'), { title: 'x–y (mm), equal scale, the whole run', pairs, testid: 'plot-xy' });
    }

    // Joint space: one chart per joint (desired θ_d, corrected command, motor, rocker).
    const joints = new Map();
    for (const n of names) {
      const m = /^j(\d+)_(.+)$/.exec(n);
      if (!m) continue;
      if (!joints.has(m[1])) joints.set(m[1], []);
      joints.get(m[1]).push({ name: n, kind: m[2] });
    }
    const jbox = $('plot-joints');
    for (const [j, list] of joints) {
      const series = list.map((c, k) => ({ key: c.name, ...(JOINT_STYLE[c.kind] || { label: c.kind, color: PALETTE[(k + 3) % PALETTE.length] }) }));
      charts.joints.push(new Scope(jbox, { title: `joint ${j} (${units[list[0].name] || 'deg'})`, unit: 'deg', minSpan: 0.05, series, height: 130, testid: `plot-joint-${j}`, hooks }));
    }
    const volts = names.filter((n) => /^u\d+_v$/.test(n));
    if (volts.length) {
      charts.volts.push(
        new Scope($('plot-volts'), { title: 'drive voltage (V)', unit: 'V', minSpan: 0.5, series: volts.map((n, k) => ({ key: n, label: n, color: PALETTE[k % PALETTE.length] })), height: 130, testid: 'plot-voltage', hooks }),
      );
    }

    scope.charts = charts;
    scope.all = [...charts.tracking, ...charts.error, ...(charts.xy ? [charts.xy] : []), ...charts.volts, ...charts.joints];
    subscribeShown();
    for (const c of scope.all) visibility.observe(c.root);
    for (const c of scope.all) c.resize();
    applyReference();
    redrawNow();
  }

  /** The channel keys a chart draws. */
  function chartKeys(c) {
    if (c.series) return c.series.map((x) => x.key);
    if (c.pairs) return c.pairs.flatMap((p) => [p.x, p.y]);
    return [];
  }

  /** The telemetry channels a key needs: itself, or what a derived channel is computed from. */
  function needs(key) {
    const d = scope.derived.find((x) => x.key === key);
    if (!d) return [key];
    return d.path ? d.path.flatMap(needs) : [d.d, d.m];
  }

  /**
   * Subscribes /ws to the channels the charts draw (the joint charts' only while their panel
   * is open) at two samples per pixel of a 10 s window 1000 px wide, half that when the joints
   * are shown too, so that the page's stream stays under 64 KiB/s (benches/load.rs measures the
   * same subscription with the joints closed).
   */
  function subscribeShown() {
    const open = $('joints-panel').open;
    const shown = scope.all.filter((c) => open || !scope.charts.joints.includes(c));
    const all = new Set(scope.channelKey.split(','));
    const names = [...new Set(shown.flatMap(chartKeys).flatMap(needs))].filter((n) => all.has(n)).sort();
    if (names.length) store.set({ subscription: { channels: names, maxRateHz: open ? 100 : 200 } });
  }

  /** One telemetry batch into the ring, with the derived error channels. */
  function ingest(m) {
    const ts = m.t_s;
    if (!scope.ring || !ts || !ts.length || ts.some((t) => t == null)) return;
    const ring = scope.ring;
    const last = ring.lastT;
    if (last != null && ts[0] < last - 0.01) {
      ring.clear(); // the server's clock restarted
      scope.markers = [];
    } else if (scope.seq != null && m.seq > scope.seq + 1 && last != null) {
      scope.missing += m.seq - scope.seq - 1;
      ring.push([(last + ts[0]) / 2], {}); // a NaN row: the lines break over the lost batches
    }
    scope.seq = m.seq;
    const ch = addDerived(scope.derived, m.channels || {}, ts.length);
    ring.push(ts, ch);
    scope.batches++;
    scope.samples += ts.length;
    if (scope.view.mode === 'live') invalidate();
  }

  /** An event marker at the newest sample's time (the event's frame follows its samples). */
  function mark(kind, label) {
    const t = scope.ring && scope.ring.lastT;
    if (t == null) return;
    scope.markers.push({ t, kind, label });
    if (scope.markers.length > 200) scope.markers.splice(0, scope.markers.length - 200);
    invalidate();
  }

  /** The window on screen, in ring time. */
  function viewWindow() {
    const v = scope.view;
    if (v.mode !== 'live') return [v.t0, v.t1];
    const t1 = scope.ring && scope.ring.lastT;
    if (t1 == null) return null;
    return [t1 - scope.windowS, t1];
  }

  /** Charts on screen (the others are redrawn when they scroll into view). */
  const onScreen = new WeakSet();
  const visibility = new IntersectionObserver((entries) => {
    for (const e of entries) {
      if (e.isIntersecting) onScreen.add(e.target);
      else onScreen.delete(e.target);
    }
    invalidate();
  });

  function drawAll() {
    const w = viewWindow();
    if (!w) return;
    const t = performance.now();
    const runFrom = store.get().runStartRigS;
    const view = { offset: offset(), markers: scope.markers, runFrom: Number.isFinite(runFrom) ? runFrom : null };
    for (const c of scope.all) if (onScreen.has(c.root)) c.update(scope.ring, w[0], w[1], view);
    // uPlot paints in a microtask queued by each update: measure after those.
    queueMicrotask(() => {
      scope.drawMs = 0.8 * scope.drawMs + 0.2 * (performance.now() - t);
    });
    scope.frames++;
    const S = store.get();
    const axisNote = Number.isFinite(S.runStartRigS) ? `run time, s (run ${S.runId ?? '?'})` : 'console time, s (no run yet)';
    const el = $('scope-time');
    if (el.textContent !== axisNote) el.textContent = axisNote;
  }

  function redrawNow() {
    scope.dirty = false;
    drawAll();
  }

  /**
   * The render loop: only when new data arrived (or the view changed), at most `maxFps` frames
   * a second, and slower when drawing is slow, so the page's main thread stays mostly idle. A
   * frame is asked for only when there is something to draw, and a timer waits out the rest of
   * the interval: no animation frame runs (with its style and layout pass, ~4 % of the main
   * thread) on the vsyncs in between.
   */
  let pending = false; // an animation frame or its timer is scheduled
  function invalidate() {
    scope.dirty = true;
    if (pending) return;
    pending = true;
    requestAnimationFrame(frame);
  }
  function frame(now) {
    pending = false;
    if (!scope.dirty) return;
    const interval = Math.max(1000 / scope.maxFps, 4 * scope.drawMs);
    const wait = interval - (now - scope.lastDraw);
    if (wait > 1) {
      pending = true;
      setTimeout(() => requestAnimationFrame(frame), wait);
      return;
    }
    scope.lastDraw = now;
    scope.dirty = false;
    drawAll();
  }

  // --- Cursor read-out ----------------------------------------------------------------

  /** Every trace's value at run time `x` (null: the cursor left the charts). */
  function showReadout(x) {
    const box = $('cursor-readout');
    if (x == null) {
      box.dataset.active = 'false';
      box.replaceChildren(h('span', { class: 'hint', text: 'Point at a plot: every trace’s value at that time shows here. Drag across a plot to zoom.' }));
      return;
    }
    box.dataset.active = 'true';
    box.dataset.t = String(x);
    const items = [h('b', { class: 'ro-t', text: `t = ${x.toFixed(3)} s` })];
    for (const c of scope.all) {
      if (!(c instanceof Scope)) continue;
      const parts = c.series.map((s, j) => {
        const v = c.valueAt(j, x);
        const r = c.ref ? c.refValueAt(j, x) : null;
        return h('span', { class: 'ro-v', dataset: { key: s.key }, text: `${s.label} ${fmt(v)}${r != null ? ` (ref ${fmt(r)})` : ''}` });
      });
      items.push(h('span', { class: 'ro-chart', dataset: { chart: c.root.dataset.testid || '' } }, h('span', { class: 'ro-title', text: `${c.title}:` }), ...parts));
    }
    box.replaceChildren(...items);
  }

  // --- View: live, paused, zoomed ------------------------------------------------------

  function setView(mode, t0, t1) {
    scope.view = { mode, t0, t1 };
    const live = mode === 'live';
    $('scope-live').hidden = live;
    const b = $('scope-pause');
    b.setAttribute('aria-pressed', String(!live));
    b.textContent = live ? 'Pause plots' : 'Plots paused';
    b.disabled = !live;
    $('scope-note').textContent = live ? '' : mode === 'zoom' ? `zoomed: ${fmt(t0 - offset())} … ${fmt(t1 - offset())} s` : `paused at t = ${fmt(t1 - offset())} s`;
    redrawNow();
  }

  function zoomTo(t0, t1) {
    if (!(t1 > t0)) return;
    setView('zoom', t0, t1);
  }

  $('scope-pause').addEventListener('click', () => {
    const w = viewWindow();
    if (w) setView('paused', w[0], w[1]);
  });
  $('scope-live').addEventListener('click', () => setView('live'));

  // Wheel over a chart: zoom about the cursor (shift: pan).
  $('plot-tracking').closest('.scopes').addEventListener(
    'wheel',
    (ev) => {
      const chart = scope.all.find((c) => c instanceof Scope && c.u.over.contains(ev.target));
      if (!chart) return;
      ev.preventDefault();
      const w = viewWindow();
      if (!w) return;
      const span = w[1] - w[0];
      const at = chart.u.posToVal(ev.offsetX, 'x') + offset();
      if (ev.shiftKey) {
        const d = (Math.sign(ev.deltaY || ev.deltaX) * span) / 10;
        zoomTo(w[0] + d, w[1] + d);
      } else {
        const k = ev.deltaY > 0 ? 1.25 : 0.8;
        zoomTo(at - (at - w[0]) * k, at + (w[1] - at) * k);
      }
    },
    { passive: false },
  );

  // --- Reference overlay -------------------------------------------------------------

  function applyReference() {
    for (const c of scope.all) c.setReference(scope.reference);
    $('overlay-select').dataset.loaded = scope.reference ? scope.reference.label : '';
  }

  /** The overlay choices: none, the frozen run, each stored trial's strategy and repeat. */
  function fillOverlay(trials) {
    const S = store.get();
    if (trials) scope.trials = trials;
    const sel = $('overlay-select');
    const cur = sel.value;
    const opts = [h('option', { value: '', text: 'no reference' })];
    if (scope.frozen) opts.push(h('option', { value: 'frozen', text: scope.frozen.label }));
    for (const t of scope.trials || []) {
      if (t.state !== 'done' || !t.request) continue;
      const strategies = t.request.strategies || (t.request.strategy ? [t.request.strategy] : (S.rig && S.rig.strategies) || []);
      const group = h('optgroup', { label: `trial ${t.id} · ${t.request.trajectory}` });
      for (const s of strategies) for (let r = 0; r < (t.request.repeats || 1); r++) group.append(h('option', { value: `trial:${t.id}:${s}:${r}`, text: `trial ${t.id} · ${s} · repeat ${r + 1}` }));
      opts.push(group);
    }
    sel.replaceChildren(...opts);
    if ([...sel.options].some((o) => o.value === cur)) sel.value = cur;
  }

  /** Fetches a stored trial's repeat, decimated by the server, with the channels drawn. */
  async function loadTrialReference(id, strategy, repeat) {
    const all = new Set(scope.channelKey.split(','));
    const names = [...new Set(scope.all.flatMap(chartKeys).flatMap(needs))].filter((n) => all.has(n));
    const q = new URLSearchParams({ strategy, repeat: String(repeat), channels: names.join(','), max_points: '2000' });
    const doc = await api('GET', `/api/trials/${id}/samples?${q}`);
    const n = doc.t_s.length;
    const cols = {};
    for (const [k, v] of Object.entries(doc.channels)) cols[k] = Float64Array.from(v, (x) => (x == null ? NaN : x));
    addDerived(scope.derived, cols, n);
    return { label: `trial ${id} · ${strategy} · repeat ${repeat + 1}`, t: Float64Array.from(doc.t_s, (x) => (x == null ? NaN : x)), cols };
  }

  $('overlay-select').addEventListener('change', async (ev) => {
    const v = ev.target.value;
    const note = $('overlay-msg');
    setMsg(note, '');
    if (!v) scope.reference = null;
    else if (v === 'frozen') scope.reference = scope.frozen;
    else {
      const [, id, strategy, repeat] = v.split(':');
      setMsg(note, 'loading…', 'info');
      try {
        scope.reference = await loadTrialReference(Number(id), strategy, Number(repeat));
        setMsg(note, '');
      } catch (e) {
        scope.reference = null;
        setMsg(note, errorText(e));
      }
      if (ev.target.value !== v) return; // chosen again meanwhile
    }
    applyReference();
    redrawNow();
  });

  $('freeze-trace').addEventListener('click', () => {
    const w = viewWindow();
    if (!w) return;
    // A snapshot of every channel in the window (run time), so a source switch redraws it.
    const names = [...scope.ring.cols.keys()];
    const s = { x: new Float64Array(0), ys: [] };
    const n = scope.ring.copyWindow(names, w[0], w[1], s);
    const off = offset();
    const t = Float64Array.from(s.x.subarray(0, n), (x) => x - off);
    const cols = {};
    names.forEach((nm, j) => (cols[nm] = s.ys[j].slice(0, n)));
    const st = store.get().status || {};
    const when = new Date().toLocaleTimeString();
    const label = `frozen ${when} · ${st.strategy || '?'} · ${st.trajectory || 'no run'} · t ${fmt(t[0])}–${fmt(t[n - 1])} s`;
    scope.frozen = { label, t, cols };
    scope.reference = scope.frozen;
    fillOverlay();
    $('overlay-select').value = 'frozen';
    applyReference();
    $('freeze-clear').disabled = false;
    redrawNow();
  });

  $('freeze-clear').addEventListener('click', () => {
    if (scope.reference === scope.frozen) scope.reference = null;
    scope.frozen = null;
    fillOverlay();
    applyReference();
    $('freeze-clear').disabled = true;
    redrawNow();
  });

  // --- Toolbar and size ----------------------------------------------------------------

  $('joints-panel').addEventListener('toggle', () => {
    for (const c of scope.charts.joints) c.resize();
    subscribeShown();
    redrawNow();
  });

  $('scope-window').addEventListener('change', (ev) => {
    scope.windowS = Number(ev.target.value) || 10;
    redrawNow();
  });

  $('error-source').addEventListener('change', (ev) => {
    scope.source = ev.target.value;
    build();
  });

  onLayoutResize(() => {
    let changed = false;
    for (const c of scope.all) changed = c.resize() || changed;
    if (changed) redrawNow();
  });

  // Telemetry rate, once a second.
  let statBase = { t: performance.now(), batches: 0, samples: 0 };
  setInterval(() => {
    const now = performance.now();
    const dt = (now - statBase.t) / 1000;
    const bps = (scope.batches - statBase.batches) / dt;
    const sps = (scope.samples - statBase.samples) / dt;
    statBase = { t: now, batches: scope.batches, samples: scope.samples };
    $('telemetry-stats').textContent =
      `${bps.toFixed(0)} batches/s · ${sps.toFixed(0)} samples/s · ${scope.drawMs.toFixed(1)} ms/draw` +
      (scope.lagged || scope.missing ? ` · lost ${scope.lagged || scope.missing} batches` : '');
  }, 1000);

  // The store and the frames' events.
  store.subscribe(['hello', 'rig'], build);
  events.on('telemetry', ingest);
  events.on('lagged', (m) => (scope.lagged += m.missed || 0));
  events.on('subscribed', (m) => (scope.rateHz = m.rate_hz));
  events.on('marker', ({ kind, label }) => mark(kind, label));
  // The voltage plot says what a stop means for the drives.
  store.subscribe(loopState, (st) => {
    const v = scope.charts.volts[0];
    if (v) v.setNote(st === 'estop' || st === 'fault' ? 'stopped: the drive’s quick stop, then its torque off and its brake holding (the console computes no voltage)' : '');
  });
  store.subscribe('trials', (list) => fillOverlay(list));
  showReadout(null);
  return scope;
}
