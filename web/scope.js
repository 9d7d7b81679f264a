// The oscilloscope side of the dashboard: ring buffers of samples, min/max decimation, and
// the charts (uPlot time-series scopes with a frozen reference copy, an XY path plot on a
// plain canvas, and static plots for previews and stored trials).
//
// uPlot is loaded as a classic script (window.uPlot) before the modules.

const uPlot = window.uPlot;

// ---------------------------------------------------------------------------------------
// Ring buffer

/**
 * Column-oriented ring buffer: one Float64Array for time and one per channel, all with the
 * same capacity. Absent values are stored as NaN. Time must not decrease (the caller clears
 * the ring when the server's time base restarts).
 */
export class Ring {
  constructor(capacity) {
    this.cap = capacity;
    this.t = new Float64Array(capacity);
    this.cols = new Map();
    this.start = 0; // physical index of the oldest sample
    this.n = 0; // number of samples held
    this.idx = new Int32Array(64); // scratch: physical slots of the batch being pushed
  }

  clear() {
    this.start = 0;
    this.n = 0;
  }

  /** The column of `name`, created (all NaN) on first use. */
  col(name) {
    let c = this.cols.get(name);
    if (!c) {
      c = new Float64Array(this.cap).fill(NaN);
      this.cols.set(name, c);
    }
    return c;
  }

  /** Appends a batch: `ts` times and `channels` {name: array of numbers or null}. */
  push(ts, channels) {
    const m = ts.length;
    if (this.idx.length < m) this.idx = new Int32Array(m * 2);
    const idx = this.idx;
    const cap = this.cap;
    for (let i = 0; i < m; i++) {
      let p = this.start + this.n;
      if (p >= cap) p -= cap;
      if (this.n === cap) this.start = this.start + 1 === cap ? 0 : this.start + 1;
      else this.n++;
      this.t[p] = ts[i];
      idx[i] = p;
    }
    for (const name of Object.keys(channels)) this.col(name);
    for (const [name, dst] of this.cols) {
      const src = channels[name];
      if (!src) {
        for (let i = 0; i < m; i++) dst[idx[i]] = NaN;
      } else {
        for (let i = 0; i < m; i++) {
          const v = src[i];
          dst[idx[i]] = v == null ? NaN : v;
        }
      }
    }
  }

  get lastT() {
    if (!this.n) return null;
    let p = this.start + this.n - 1;
    if (p >= this.cap) p -= this.cap;
    return this.t[p];
  }

  /** The first logical index whose time is >= t (n if none). */
  lowerBound(t) {
    let lo = 0;
    let hi = this.n;
    while (lo < hi) {
      const mid = (lo + hi) >> 1;
      let p = this.start + mid;
      if (p >= this.cap) p -= this.cap;
      if (this.t[p] < t) lo = mid + 1;
      else hi = mid;
    }
    return lo;
  }

  /**
   * Copies the samples with t0 <= t <= t1 of `names` into `scratch` ({x, ys}, grown as
   * needed, contiguous). Returns the number of samples copied.
   */
  copyWindow(names, t0, t1, scratch) {
    const k0 = this.lowerBound(t0);
    const k1 = this.lowerBound(t1 + 1e-9);
    const n = k1 - k0;
    if (scratch.x.length < n) {
      const size = Math.max(n, 1024);
      scratch.x = new Float64Array(size);
      scratch.ys = names.map(() => new Float64Array(size));
    }
    while (scratch.ys.length < names.length) scratch.ys.push(new Float64Array(scratch.x.length));
    const cols = names.map((nm) => this.cols.get(nm));
    let p = this.start + k0;
    if (p >= this.cap) p -= this.cap;
    for (let i = 0; i < n; i++) {
      scratch.x[i] = this.t[p];
      for (let j = 0; j < cols.length; j++) scratch.ys[j][i] = cols[j] ? cols[j][p] : NaN;
      if (++p === this.cap) p = 0;
    }
    return n;
  }
}

// ---------------------------------------------------------------------------------------
// Decimation

/**
 * Min/max decimation of the contiguous samples [0, n) of `x` and `ys` into at most
 * `buckets` buckets of two points each: every series keeps its minimum and its maximum of
 * the bucket, in time order, so peaks survive any zoom level. Below 2 * buckets samples the
 * data is copied as is. NaN becomes null (a gap in uPlot). Writes plain arrays into `out`
 * ({x: [], ys: [[]...]}, reused between frames) and returns {lo, hi} over all series (null
 * if there is no finite value).
 */
export function decimate(x, ys, n, buckets, out) {
  let lo = Infinity;
  let hi = -Infinity;
  const ns = ys.length;
  while (out.ys.length < ns) out.ys.push([]);
  out.ys.length = ns;
  if (n <= 2 * buckets) {
    out.x.length = n;
    for (let i = 0; i < n; i++) out.x[i] = x[i];
    for (let j = 0; j < ns; j++) {
      const y = ys[j];
      const o = out.ys[j];
      o.length = n;
      for (let i = 0; i < n; i++) {
        const v = y[i];
        if (v === v) {
          o[i] = v;
          if (v < lo) lo = v;
          if (v > hi) hi = v;
        } else o[i] = null;
      }
    }
  } else {
    const m = 2 * buckets;
    out.x.length = m;
    for (let j = 0; j < ns; j++) out.ys[j].length = m;
    for (let b = 0; b < buckets; b++) {
      const i0 = Math.floor((b * n) / buckets);
      const i1 = Math.floor(((b + 1) * n) / buckets);
      const w = i1 - i0;
      out.x[2 * b] = x[i0 + (w >> 2)];
      out.x[2 * b + 1] = x[i0 + ((3 * w) >> 2)];
      for (let j = 0; j < ns; j++) {
        const y = ys[j];
        let mn = Infinity;
        let mx = -Infinity;
        let imn = -1;
        let imx = -1;
        for (let i = i0; i < i1; i++) {
          const v = y[i];
          if (v < mn) {
            mn = v;
            imn = i;
          }
          if (v > mx) {
            mx = v;
            imx = i;
          }
        }
        const o = out.ys[j];
        if (imn < 0) {
          o[2 * b] = null;
          o[2 * b + 1] = null;
          continue;
        }
        if (mn < lo) lo = mn;
        if (mx > hi) hi = mx;
        if (imn <= imx) {
          o[2 * b] = mn;
          o[2 * b + 1] = mx;
        } else {
          o[2 * b] = mx;
          o[2 * b + 1] = mn;
        }
      }
    }
  }
  return lo <= hi ? { lo, hi } : null;
}

// ---------------------------------------------------------------------------------------
// Shared chart helpers

/** Colours and fonts from the CSS custom properties (dark or light theme). */
export function theme() {
  const cs = getComputedStyle(document.documentElement);
  const v = (name, dflt) => cs.getPropertyValue(name).trim() || dflt;
  return {
    fg: v('--fg', '#ddd'),
    axis: v('--axis', '#aaa'),
    grid: v('--grid', 'rgba(128,128,128,0.2)'),
    font: '11px system-ui, sans-serif',
  };
}

/** A number for a legend or a tick: about four significant digits. */
export function fmt(v) {
  if (v == null || !Number.isFinite(v)) return '–';
  const a = Math.abs(v);
  if (a === 0) return '0';
  if (a >= 1000) return v.toFixed(0);
  if (a >= 100) return v.toFixed(1);
  if (a >= 10) return v.toFixed(2);
  if (a >= 0.01) return v.toFixed(3);
  return v.toExponential(2);
}

/** A tick label with as many decimals as the tick spacing `incr` needs. */
export function tick(v, incr) {
  if (v == null || !Number.isFinite(v)) return '';
  if (!(incr > 0)) return fmt(v);
  if (incr < 1e-4 || Math.abs(v) >= 1e6) return v.toExponential(1);
  const d = Math.max(0, Math.ceil(-Math.log10(incr) - 1e-9));
  return v.toFixed(Math.min(d, 6));
}

/** The y range for extents `ext` ({lo, hi} or null), padded 8 %. */
function padded(ext) {
  if (!ext) return [-1, 1];
  let { lo, hi } = ext;
  if (hi - lo < 1e-9) {
    const d = Math.max(Math.abs(lo) * 0.05, 0.01);
    return [lo - d, hi + d];
  }
  const pad = (hi - lo) * 0.08;
  return [lo - pad, hi + pad];
}

function union(a, b) {
  if (!a) return b;
  if (!b) return a;
  return { lo: Math.min(a.lo, b.lo), hi: Math.max(a.hi, b.hi) };
}

/**
 * Y-range hysteresis: grow at once when the data leaves the range, shrink only when the data
 * uses less than 60 % of it, so a live trace does not make the axis twitch every frame.
 */
function steadyRange(cur, target) {
  if (!cur) return target;
  const inside = target[0] >= cur[0] && target[1] <= cur[1];
  const span = cur[1] - cur[0];
  const need = target[1] - target[0];
  if (inside && need > 0.6 * span) return cur;
  return target;
}

/** `#rrggbb` at 60 % opacity. */
function fade(color) {
  return /^#[0-9a-f]{6}$/i.test(color) ? `${color}99` : color;
}

function axisOpts(th, size) {
  return {
    stroke: th.axis,
    font: th.font,
    size,
    grid: { stroke: th.grid, width: 1 },
    ticks: { stroke: th.grid, width: 1, size: 4 },
    values: (u, vals, axisIdx, space, incr) => vals.map((v) => tick(v, incr)),
  };
}

function el(tag, cls, text) {
  const e = document.createElement(tag);
  if (cls) e.className = cls;
  if (text != null) e.textContent = text;
  return e;
}

// ---------------------------------------------------------------------------------------
// Live time-series scope

/**
 * One live chart: the last window of some ring channels, decimated, redrawn on demand, plus
 * an optional frozen copy drawn under it on the same y scale for before/after comparison.
 *
 * `series`: [{key (ring channel), label, color, dash?, width?}]. The scope's root element
 * carries `data-points` (points drawn) and `data-t-end` (time of the newest sample drawn)
 * for automation.
 */
export class Scope {
  constructor(parent, { title, note = '', series, height = 150, testid }) {
    this.series = series;
    this.keys = series.map((s) => s.key);
    this.height = height;
    this.root = el('div', 'scope');
    if (testid) this.root.dataset.testid = testid;
    const head = el('div', 'scope-head');
    head.append(el('span', 'scope-title', title));
    this.noteEl = el('span', 'scope-note', note);
    head.append(this.noteEl);
    this.liveEl = el('div', 'scope-live');
    this.frozenBox = el('div', 'scope-frozen');
    this.frozenBox.hidden = true;
    this.frozenLabel = el('div', 'scope-frozen-label');
    this.frozenEl = el('div', 'scope-frozen-chart');
    this.frozenBox.append(this.frozenLabel, this.frozenEl);
    this.root.append(head, this.liveEl, this.frozenBox);
    parent.append(this.root);

    this.scratch = { x: new Float64Array(0), ys: [] };
    this.out = { x: [], ys: [] };
    this.xRange = [0, 10];
    this.yRange = null;
    this.liveExt = null;
    this.frozen = null; // {x, ys, n, out, ext, xRange}
    this.width = Math.max(200, this.liveEl.clientWidth || 400);
    this.u = new uPlot(this.opts(false, this.width, height), this.emptyData(), this.liveEl);
    this.fu = null;
  }

  emptyData() {
    return [[], ...this.series.map(() => [])];
  }

  opts(frozen, width, height) {
    const th = theme();
    return {
      width,
      height,
      scales: {
        x: { time: false, range: () => (frozen ? this.frozen.xRange : this.xRange) },
        y: { range: () => this.yRange || [-1, 1] },
      },
      axes: [axisOpts(th, 26), axisOpts(th, 54)],
      series: [
        { label: 't s', value: (u, v) => (v == null ? '–' : v.toFixed(3)) },
        ...this.series.map((s) => ({
          label: s.label,
          // The frozen copy: the same colours, fainter (dashes turn noisy traces to mush).
          stroke: frozen ? fade(s.color) : s.color,
          width: s.width || 1.25,
          dash: s.dash,
          spanGaps: false,
          points: { show: false },
          value: (u, v) => fmt(v),
        })),
      ],
      legend: { show: !frozen, live: true },
      cursor: { drag: { x: false, y: false, setScale: false }, points: { show: false } },
    };
  }

  setNote(text) {
    this.noteEl.textContent = text;
  }

  /** Decimation buckets: one per ~1.5 px, two points each, so lines stay crisp but cheap. */
  buckets() {
    return Math.max(50, Math.round(this.width / 1.5));
  }

  /** Redraws the live chart with the samples of `ring` in [t0, t1]. */
  update(ring, t0, t1) {
    const n = ring.copyWindow(this.keys, t0, t1, this.scratch);
    this.liveExt = decimate(this.scratch.x, this.scratch.ys, n, this.buckets(), this.out);
    this.xRange = [t0, t1];
    const before = this.yRange;
    this.yRange = steadyRange(this.yRange, padded(union(this.liveExt, this.frozen && this.frozen.ext)));
    this.u.setData([this.out.x, ...this.out.ys]);
    this.root.dataset.points = String(this.out.x.length);
    this.root.dataset.tEnd = n ? String(this.scratch.x[n - 1]) : '';
    if (this.fu && before !== this.yRange) this.fu.setData(this.fu.data);
  }

  /** The newest drawn value of each series (null where absent), for automation. */
  lastValues() {
    return this.out.ys.map((y) => {
      for (let i = y.length - 1; i >= 0; i--) if (y[i] != null) return y[i];
      return null;
    });
  }

  /** Keeps a copy of the current window of `ring`, drawn under the live chart. */
  freeze(ring, t0, t1, label) {
    const scratch = { x: new Float64Array(0), ys: [] };
    const n = ring.copyWindow(this.keys, t0, t1, scratch);
    this.frozen = {
      x: scratch.x.slice(0, n),
      ys: scratch.ys.map((y) => y.slice(0, n)),
      n,
      out: { x: [], ys: [] },
      xRange: [t0, t1],
      ext: null,
    };
    this.frozenLabel.textContent = label;
    this.frozenBox.hidden = false;
    this.drawFrozen();
  }

  drawFrozen() {
    const f = this.frozen;
    if (!f) return;
    f.ext = decimate(f.x, f.ys, f.n, this.buckets(), f.out);
    this.yRange = padded(union(this.liveExt, f.ext));
    const h = Math.round(this.height * 0.7);
    if (!this.fu) this.fu = new uPlot(this.opts(true, this.width, h), this.emptyData(), this.frozenEl);
    this.fu.setData([f.out.x, ...f.out.ys]);
    this.u.setData(this.u.data);
  }

  clearFrozen() {
    this.frozen = null;
    this.frozenBox.hidden = true;
    if (this.fu) {
      this.fu.destroy();
      this.fu = null;
    }
    this.yRange = null;
  }

  /** Follows the container's width. Returns true if it changed. */
  resize() {
    const w = Math.max(200, Math.floor(this.liveEl.clientWidth || this.width));
    if (Math.abs(w - this.width) < 2) return false;
    this.width = w;
    this.u.setSize({ width: w, height: this.height });
    if (this.fu) {
      this.fu.setSize({ width: w, height: Math.round(this.height * 0.7) });
      this.drawFrozen();
    }
    return true;
  }

  destroy() {
    this.u.destroy();
    if (this.fu) this.fu.destroy();
    this.root.remove();
  }
}

/**
 * Stands in for a chart that has nothing to draw (an axis the chosen error source does not
 * measure): a title and a sentence, with the chart interface as no-ops.
 */
export class Placeholder {
  constructor(parent, { title, note, testid }) {
    this.root = el('div', 'scope placeholder');
    if (testid) this.root.dataset.testid = testid;
    const head = el('div', 'scope-head');
    head.append(el('span', 'scope-title', title), el('span', 'scope-note', note));
    this.root.append(head);
    parent.append(this.root);
  }
  update() {}
  freeze() {}
  clearFrozen() {}
  resize() {
    return false;
  }
  lastValues() {
    return [];
  }
  destroy() {
    this.root.remove();
  }
}

// ---------------------------------------------------------------------------------------
// XY path plot (3-RRR): equal aspect, on a plain canvas

/** A "nice" grid step (1, 2 or 5 times a power of ten) giving about `count` lines. */
function niceStep(span, count) {
  const raw = span / Math.max(1, count);
  const p = Math.pow(10, Math.floor(Math.log10(raw)));
  const m = raw / p;
  return (m < 1.5 ? 1 : m < 3.5 ? 2 : m < 7.5 ? 5 : 10) * p;
}

/**
 * The path in the plane over the last window: `pairs` [{x, y (ring channels), label,
 * color}], e.g. desired (x_d, y_d) and measured (x_tab, y_tab). The frozen copy is drawn
 * dashed and faded on the same axes.
 */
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

  grab(ring, t0, t1) {
    const s = { x: new Float64Array(0), ys: [] };
    const n = ring.copyWindow(this.keys, t0, t1, s);
    return { n, ys: s.ys.map((y) => y.slice(0, n)) };
  }

  update(ring, t0, t1) {
    const n = ring.copyWindow(this.keys, t0, t1, this.scratch);
    this.live = { n, ys: this.scratch.ys };
    this.root.dataset.points = String(n);
    this.draw();
  }

  freeze(ring, t0, t1, label) {
    this.frozen = this.grab(ring, t0, t1);
    this.frozen.label = label;
    this.setNote(label);
    this.draw();
  }

  clearFrozen() {
    this.frozen = null;
    this.setNote('');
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
    // Equal aspect: one mm is the same length along x and y.
    const m = 34;
    const span = Math.max(x1 - x0, y1 - y0, 1) * 1.1;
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
    const stroke = (s, dashed) => {
      const stride = Math.max(1, Math.floor(s.n / 4000));
      for (let j = 0; j < this.pairs.length; j++) {
        const xs = s.ys[2 * j];
        const ys = s.ys[2 * j + 1];
        g.strokeStyle = this.pairs[j].color;
        g.globalAlpha = dashed ? 0.55 : 1;
        g.setLineDash(dashed ? [5, 3] : []);
        g.lineWidth = 1.4;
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
