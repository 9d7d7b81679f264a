// The other plots of the dashboard: the XY path plot of a planar rig (plain canvas, equal
// aspect) and the static uPlot charts of previews and stored trials.

import { axisOpts, el, fmt, theme, tick, INCRS } from './scope.js';

const uPlot = window.uPlot;

// ---------------------------------------------------------------------------------------
// XY path plot (3-RRR): equal aspect, on a plain canvas

/** A "nice" grid step (1, 2 or 5 times a power of ten) giving about `count` lines. */
function niceStep(span, count) {
  const raw = span / Math.max(1, count);
  return INCRS.find((s) => s >= raw) || raw;
}

/**
 * The path in the plane over the last window: `pairs` [{x, y (ring channels), label,
 * color}], e.g. desired (x_d, y_d) and measured (x_tab, y_tab). A reference is drawn dashed
 * and faded on the same axes.
 */
/** The smallest extent of the XY view, mm. */
const MIN_XY_SPAN_MM = 10;

export class XYPlot {
  constructor(parent, { title, pairs, size = 320, testid }) {
    this.pairs = pairs;
    this.keys = pairs.flatMap((p) => [p.x, p.y]);
    this.root = el('div', 'scope xy');
    if (testid) this.root.dataset.testid = testid;
    const head = el('div', 'scope-head');
    head.append(el('span', 'scope-title', title));
    this.noteEl = el('span', 'scope-note', '');
    head.append(this.noteEl);
    this.canvas = el('canvas', 'xy-canvas');
    this.legend = el('div', 'xy-legend');
    for (const p of pairs) {
      const item = el('span', 'xy-key', p.label);
      item.style.setProperty('--key', p.color);
      this.legend.append(item);
    }
    this.root.append(head, this.canvas, this.legend);
    parent.append(this.root);
    this.size = size;
    this.scratch = { x: new Float64Array(0), ys: [] };
    this.live = null;
    this.frozen = null;
  }

  setNote(text) {
    this.noteEl.textContent = text;
  }

  /**
   * The path over the current run whole, not the time window: from `view.runFrom` (ring time
   * of the run's start) to the newest sample, as far as the ring reaches back (its ~60 s);
   * the window [t0, t1] when there is no run.
   */
  update(ring, t0, t1, view = {}) {
    const from = Number.isFinite(view.runFrom) && view.runFrom <= t1 ? view.runFrom : null;
    this.wholeRun = from != null;
    if (from != null) t0 = from;
    const n = ring.copyWindow(this.keys, t0, t1, this.scratch);
    this.live = { n, ys: this.scratch.ys };
    this.root.dataset.points = String(n);
    this.root.dataset.span = this.wholeRun ? 'run' : 'window';
    this.draw();
  }

  /** Draws `ref` ({label, t, cols}) dashed and faded under the live path; null clears it. */
  setReference(ref) {
    const cols = ref ? this.keys.map((k) => ref.cols[k]) : [];
    this.frozen = ref && cols.every(Boolean) ? { n: ref.t.length, ys: cols, label: ref.label } : null;
    this.setNote(this.frozen ? `dashed: ${ref.label}` : '');
    this.draw();
  }

  resize() {
    const w = Math.max(200, Math.floor(this.root.clientWidth || this.size));
    if (w === this.size) return false;
    this.size = Math.min(w, 520);
    return true;
  }

  draw() {
    const th = theme();
    const dpr = window.devicePixelRatio || 1;
    const W = this.size;
    const H = this.size;
    const c = this.canvas;
    if (c.width !== Math.round(W * dpr)) {
      c.width = Math.round(W * dpr);
      c.height = Math.round(H * dpr);
      c.style.width = `${W}px`;
      c.style.height = `${H}px`;
    }
    const g = c.getContext('2d');
    g.setTransform(dpr, 0, 0, dpr, 0, 0);
    g.clearRect(0, 0, W, H);
    // Bounds over everything drawn.
    let x0 = Infinity;
    let x1 = -Infinity;
    let y0 = Infinity;
    let y1 = -Infinity;
    const sets = [this.live, this.frozen].filter((s) => s && s.n);
    for (const s of sets) {
      for (let j = 0; j < this.pairs.length; j++) {
        const xs = s.ys[2 * j];
        const ys = s.ys[2 * j + 1];
        for (let i = 0; i < s.n; i++) {
          const a = xs[i];
          const b = ys[i];
          if (a !== a || b !== b) continue;
          if (a < x0) x0 = a;
          if (a > x1) x1 = a;
          if (b < y0) y0 = b;
          if (b > y1) y1 = b;
        }
      }
    }
    if (!(x0 <= x1)) {
      g.fillStyle = th.axis;
      g.font = th.font;
      g.fillText('no samples yet', 12, 20);
      return;
    }
    // Equal aspect: one mm is the same length along x and y; at least MIN_XY_SPAN_MM across,
    // so a rig at rest shows a point, not its encoders' noise blown up.
    const m = 34;
    const span = Math.max(x1 - x0, y1 - y0, MIN_XY_SPAN_MM) * 1.1;
    const cx = (x0 + x1) / 2;
    const cy = (y0 + y1) / 2;
    const k = (Math.min(W, H) - 2 * m) / span;
    const px = (x) => m + (x - (cx - span / 2)) * k;
    const py = (y) => H - m - (y - (cy - span / 2)) * k;
    // Grid with labels.
    const step = niceStep(span, 5);
    g.strokeStyle = th.grid;
    g.fillStyle = th.axis;
    g.font = th.font;
    g.lineWidth = 1;
    g.beginPath();
    for (let v = Math.ceil((cx - span / 2) / step) * step; v <= cx + span / 2; v += step) {
      g.moveTo(px(v), m);
      g.lineTo(px(v), H - m);
      g.fillText(tick(v, step), px(v) - 10, H - m + 14);
    }
    for (let v = Math.ceil((cy - span / 2) / step) * step; v <= cy + span / 2; v += step) {
      g.moveTo(m, py(v));
      g.lineTo(W - m, py(v));
      g.fillText(tick(v, step), 2, py(v) + 4);
    }
    g.stroke();
    g.fillText('x mm →', W - m - 40, H - 4);
    g.fillText('↑ y mm', 2, 12);
    // Paths: frozen first (dashed, faded), then live.
    // The measured path first, then the desired one on top (thin, dashed): it never hides
    // under the measured path that follows it closely.
    const order = this.pairs.map((_, j) => j).sort((a, b) => Number(Boolean(this.pairs[a].desired)) - Number(Boolean(this.pairs[b].desired)));
    const stroke = (s, dashed) => {
      const stride = Math.max(1, Math.floor(s.n / 4000));
      for (const j of order) {
        const xs = s.ys[2 * j];
        const ys = s.ys[2 * j + 1];
        const desired = Boolean(this.pairs[j].desired);
        g.strokeStyle = this.pairs[j].color;
        g.globalAlpha = dashed ? 0.55 : 1;
        g.setLineDash(dashed ? [5, 3] : desired ? [4, 3] : []);
        g.lineWidth = desired ? 1.1 : 1.8;
        g.beginPath();
        let pen = false;
        for (let i = 0; i < s.n; i += stride) {
          const a = xs[i];
          const b = ys[i];
          if (a !== a || b !== b) {
            pen = false;
            continue;
          }
          if (pen) g.lineTo(px(a), py(b));
          else g.moveTo(px(a), py(b));
          pen = true;
        }
        g.stroke();
        // The newest point as a dot.
        if (!dashed) {
          for (let i = s.n - 1; i >= 0; i--) {
            if (xs[i] === xs[i] && ys[i] === ys[i]) {
              g.fillStyle = this.pairs[j].color;
              g.beginPath();
              g.arc(px(xs[i]), py(ys[i]), 3, 0, 2 * Math.PI);
              g.fill();
              break;
            }
          }
        }
      }
      g.globalAlpha = 1;
      g.setLineDash([]);
    };
    if (this.frozen && this.frozen.n) stroke(this.frozen, true);
    if (this.live && this.live.n) stroke(this.live, false);
  }

  destroy() {
    this.root.remove();
  }
}

// ---------------------------------------------------------------------------------------
// Static plot (trajectory preview, stored trial samples)

/**
 * A uPlot chart of fixed data. `series`: [{label, color, scale?}]; `scales`: names of the y
 * scales (e.g. ['deg', 'mm']): the first gets the left axis, the second the right one.
 */
export class StaticPlot {
  constructor(parent, { series, scales = ['y'], height = 140, testid, live = true }) {
    this.root = el('div', 'static-plot');
    if (testid) this.root.dataset.testid = testid;
    parent.append(this.root);
    const th = theme();
    this.height = height;
    this.width = Math.max(200, parent.clientWidth || 300);
    const yScales = {};
    for (const s of scales) yScales[s] = { auto: true };
    const axes = [axisOpts(th, 24)];
    scales.slice(0, 2).forEach((s, i) => {
      axes.push({ ...axisOpts(th, 50), scale: s, side: i === 0 ? 3 : 1, grid: { show: i === 0, stroke: th.grid, width: 1 }, label: s === 'y' ? undefined : s, labelSize: 14, labelFont: th.font });
    });
    this.u = new uPlot(
      {
        width: this.width,
        height,
        scales: { x: { time: false }, ...yScales },
        axes,
        series: [
          { label: 't s', value: (u, v) => (v == null ? '–' : v.toFixed(2)) },
          ...series.map((s) => ({
            label: s.label,
            stroke: s.color,
            width: 1.25,
            scale: s.scale || scales[0],
            spanGaps: false,
            points: { show: false },
            value: (u, v) => fmt(v),
          })),
        ],
        cursor: { drag: { x: true, y: false } },
        legend: { show: true, live },
      },
      [[], ...series.map(() => [])],
      this.root,
    );
  }

  set(x, ys) {
    this.u.setData([x, ...ys]);
  }

  resize() {
    const w = Math.max(200, Math.floor(this.root.parentElement ? this.root.parentElement.clientWidth : this.width));
    if (Math.abs(w - this.width) < 2) return;
    this.width = w;
    this.u.setSize({ width: w, height: this.height });
  }

  destroy() {
    this.u.destroy();
    this.root.remove();
  }
}
