// The oscilloscope side of the dashboard: ring buffers of samples, min/max decimation, tick
// steps and labels, and the live time-series scope (uPlot) with a reference overlay on its own
// axes, event markers, a shared cursor and drag-to-zoom. The XY path plot and the static plots
// are in plots.js.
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

/**
 * Tick steps: 1, 2 and 5 times a power of ten, from 1e-9 to 1e9 (no 2.5: its labels need one
 * more decimal than its neighbours and read as rounded).
 */
export const INCRS = (() => {
  const out = [];
  for (let e = -9; e <= 9; e++) for (const m of [1, 2, 5]) out.push(Number((m * 10 ** e).toPrecision(1)));
  return out;
})();

/** The decimals a tick spacing `incr` needs: 0 for 1, 2, 5, 10...; 1 for 0.1, 0.2, 0.5... */
export function tickDecimals(incr) {
  if (!(incr > 0)) return 0;
  return Math.max(0, -Math.floor(Math.log10(incr) + 1e-9));
}

/** A tick label with as many decimals as the tick spacing `incr` needs. */
export function tick(v, incr) {
  if (v == null || !Number.isFinite(v)) return '';
  if (!(incr > 0)) return fmt(v);
  const d = tickDecimals(incr);
  if (d > 6 || Math.abs(v) >= 1e6) {
    // Enough significant digits that neighbouring ticks read differently.
    const digits = Math.min(12, Math.max(1, Math.ceil(Math.log10(Math.max(Math.abs(v), incr) / incr) + 1e-9) + 1));
    return v.toExponential(digits - 1);
  }
  // −0.0 reads as a different tick from 0.0.
  const s = v.toFixed(Math.min(d, 6));
  return /^-0(\.0*)?$/.test(s) ? s.slice(1) : s;
}

/**
 * The y range for extents `ext` ({lo, hi} or null), padded 8 %, and at least `minSpan` wide
 * (so that a still rig's sensor noise draws as a thin line, not as a block filling the chart).
 */
export function padded(ext, minSpan = 0) {
  if (!ext) return [-1, 1];
  const { lo, hi } = ext;
  const span = Math.max((hi - lo) * 1.16, minSpan, 1e-9);
  const mid = (lo + hi) / 2;
  return [mid - span / 2, mid + span / 2];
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
export function fade(color) {
  return /^#[0-9a-f]{6}$/i.test(color) ? `${color}99` : color;
}

export function axisOpts(th, size) {
  return {
    stroke: th.axis,
    font: th.font,
    size,
    incrs: INCRS,
    grid: { stroke: th.grid, width: 1 },
    ticks: { stroke: th.grid, width: 1, size: 4 },
    values: (u, vals, axisIdx, space, incr) => vals.map((v) => tick(v, incr)),
  };
}

export function el(tag, cls, text) {
  const e = document.createElement(tag);
  if (cls) e.className = cls;
  if (text != null) e.textContent = text;
  return e;
}

// ---------------------------------------------------------------------------------------
// Live time-series scope

/** Marker colours by kind (strategy or gain change, e-stop, fault, run start and end). */
export const MARKER_COLORS = { strategy: '#4ea1ff', gains: '#2ed573', estop: '#ff4d4f', fault: '#ffb02e', run: '#9aa4b2' };

/** The index of the last x in `xs` (sorted) at or before `x`, -1 if none. */
export function indexAt(xs, x) {
  let lo = 0;
  let hi = xs.length;
  while (lo < hi) {
    const mid = (lo + hi) >> 1;
    if (xs[mid] <= x) lo = mid + 1;
    else hi = mid;
  }
  return lo - 1;
}

/**
 * Linear interpolation of the reference (`rx` sorted, `ry`) at the sorted times `xs` into
 * `out` (null outside the reference or across a gap).
 */
function resample(rx, ry, xs, out) {
  out.length = xs.length;
  let j = 0;
  const m = rx.length;
  for (let i = 0; i < xs.length; i++) {
    const x = xs[i];
    while (j + 1 < m && rx[j + 1] < x) j++;
    if (!m || x < rx[0] || x > rx[m - 1] || j + 1 >= m) {
      out[i] = m && x === rx[m - 1] ? ry[m - 1] : null;
      continue;
    }
    const a = ry[j];
    const b = ry[j + 1];
    if (a !== a || b !== b) {
      out[i] = null;
      continue;
    }
    const f = (x - rx[j]) / (rx[j + 1] - rx[j] || 1);
    out[i] = a + f * (b - a);
  }
}

/**
 * One live chart: a window of some ring channels, decimated, redrawn on demand; a reference
 * (a frozen run, a stored trial's repeat) drawn faded on the same axes; event markers; a
 * legend with the newest values (the values under the cursor while it is over a chart).
 *
 * `series`: [{key (ring channel), label, color, dash?, width?}]. The x axis is run time: ring
 * time minus `view.offset`. The root element carries `data-points` (points drawn) and
 * `data-t-end` (ring time of the newest sample drawn) for automation. `hooks`: {cursor(scope,
 * x | null), select(x0, x1)} in run seconds.
 */
export class Scope {
  constructor(parent, { title, note = '', series, height = 150, testid, hooks = {}, unit = '', minSpan = 0 }) {
    this.minSpan = minSpan;
    this.series = series;
    this.keys = series.map((s) => s.key);
    this.height = height;
    this.hooks = hooks;
    this.title = title;
    this.unit = unit;
    this.root = el('div', 'scope');
    if (testid) this.root.dataset.testid = testid;
    const head = el('div', 'scope-head');
    head.append(el('span', 'scope-title', title));
    this.noteEl = el('span', 'scope-note', note);
    head.append(this.noteEl);
    this.legendEl = el('div', 'scope-legend');
    this.valueEls = series.map((s) => {
      const item = el('span', 'scope-key');
      item.style.setProperty('--key', s.color);
      if (s.dash) item.dataset.dash = 'true';
      const v = el('b', 'scope-val', '–');
      item.append(el('span', 'scope-swatch'), `${s.label} `, v);
      this.legendEl.append(item);
      return v;
    });
    this.refKeyEl = el('span', 'scope-key ref');
    this.refKeyEl.hidden = true;
    this.legendEl.append(this.refKeyEl);
    this.liveEl = el('div', 'scope-live');
    this.root.append(head, this.liveEl, this.legendEl);
    parent.append(this.root);

    this.scratch = { x: new Float64Array(0), ys: [] };
    this.out = { x: [], ys: [] };
    this.refOut = series.map(() => []);
    this.xRange = [0, 10];
    this.yRange = null;
    this.ref = null; // {label, t, cols, ext}
    this.markers = [];
    this.cursorX = null;
    this.width = Math.max(200, this.liveEl.clientWidth || 400);
    this.u = new uPlot(this.opts(this.width, height), this.emptyData(), this.liveEl);
  }

  emptyData() {
    return [[], ...this.series.map(() => []), ...this.series.map(() => [])];
  }

  opts(width, height) {
    const th = theme();
    const self = this;
    return {
      width,
      height,
      scales: {
        x: { time: false, range: () => this.xRange },
        y: { range: () => this.yRange || [-1, 1] },
      },
      axes: [{ ...axisOpts(th, 26), space: 60 }, { ...axisOpts(th, 54), space: 24 }],
      series: [
        {},
        ...this.series.map((s) => ({
          label: s.label,
          stroke: s.color,
          width: s.width || 1,
          dash: s.dash,
          spanGaps: false,
          points: { show: false },
        })),
        // The reference: the same colours, fainter and thicker, under the live traces.
        ...this.series.map((s) => ({
          label: `${s.label} (ref)`,
          stroke: fade(s.color),
          width: 2,
          dash: s.dash,
          spanGaps: false,
          points: { show: false },
        })),
      ],
      legend: { show: false },
      cursor: {
        sync: { key: 'labconsole-scopes', setSeries: false },
        drag: { x: true, y: false, setScale: false },
        points: { show: false },
      },
      hooks: {
        setCursor: [
          (u) => {
            const left = u.cursor.left;
            self.cursorX = left == null || left < 0 ? null : u.posToVal(left, 'x');
            self.showLegend();
            if (self.hooks.cursor) self.hooks.cursor(self, self.cursorX);
          },
        ],
        setSelect: [
          (u) => {
            if (u.select.width < 4) return;
            const x0 = u.posToVal(u.select.left, 'x');
            const x1 = u.posToVal(u.select.left + u.select.width, 'x');
            u.setSelect({ left: 0, width: 0, top: 0, height: 0 }, false);
            if (self.hooks.select) self.hooks.select(x0, x1);
          },
        ],
        draw: [(u) => self.drawMarkers(u)],
      },
    };
  }

  setNote(text) {
    this.noteEl.textContent = text;
  }

  /** Decimation buckets: one per ~2 px, two points each, so lines stay crisp but cheap. */
  buckets() {
    return Math.max(50, Math.round(this.width / (this.pxPerBucket || 2)));
  }

  /** The value of series `j` at run time `x` (the newest drawn at or before it), or null. */
  valueAt(j, x) {
    const xs = this.out.x;
    let i = indexAt(xs, x);
    if (i < 0) return null;
    const y = this.out.ys[j];
    for (; i >= 0 && y[i] == null; i--);
    return i < 0 || x - xs[i] > 0.05 * (this.xRange[1] - this.xRange[0]) ? null : y[i];
  }

  /** The reference's value of series `j` at run time `x`, or null. */
  refValueAt(j, x) {
    const r = this.ref;
    const col = r && r.cols[this.keys[j]];
    if (!col) return null;
    const i = indexAt(r.t, x);
    return i < 0 || !Number.isFinite(col[i]) ? null : col[i];
  }

  /** Legend values: under the cursor while it is over a chart, else the newest. */
  showLegend() {
    const last = this.cursorX == null;
    this.series.forEach((s, j) => {
      const v = last ? this.lastValues()[j] : this.valueAt(j, this.cursorX);
      const t = fmt(v);
      if (this.valueEls[j].textContent !== t) this.valueEls[j].textContent = t;
    });
  }

  /**
   * Redraws the chart with the samples of `ring` in [t0, t1] (ring time); `view`: {offset
   * (ring time of run time 0), markers [{t (ring time), kind, label}]}.
   */
  update(ring, t0, t1, view = {}) {
    const off = view.offset || 0;
    const n = ring.copyWindow(this.keys, t0, t1, this.scratch);
    if (off) for (let i = 0; i < n; i++) this.scratch.x[i] -= off;
    const ext = decimate(this.scratch.x, this.scratch.ys, n, this.buckets(), this.out);
    this.xRange = [t0 - off, t1 - off];
    this.markers = (view.markers || []).filter((m) => m.t >= t0 && m.t <= t1).map((m) => ({ ...m, x: m.t - off }));
    const refExt = this.fillRef();
    this.yRange = steadyRange(this.yRange, padded(union(ext, refExt), this.minSpan));
    this.u.setData([this.out.x, ...this.out.ys, ...this.refOut]);
    this.root.dataset.points = String(this.out.x.length);
    this.root.dataset.tEnd = n ? String(this.scratch.x[n - 1] + off) : '';
    if (this.root.dataset.markers !== String(this.markers.length)) this.root.dataset.markers = String(this.markers.length);
    this._last = null;
    this.showLegend();
  }

  /** The reference resampled at the drawn times; returns its extent there. */
  fillRef() {
    const r = this.ref;
    let lo = Infinity;
    let hi = -Infinity;
    this.series.forEach((s, j) => {
      const out = this.refOut[j];
      const col = r && r.cols[s.key];
      if (!col) {
        out.length = this.out.x.length;
        out.fill(null);
        return;
      }
      resample(r.t, col, this.out.x, out);
      for (const v of out) {
        if (v == null) continue;
        if (v < lo) lo = v;
        if (v > hi) hi = v;
      }
    });
    return lo <= hi ? { lo, hi } : null;
  }

  /** Draws `ref` ({label, t (run s, sorted), cols {key: values}}) on these axes; null clears. */
  setReference(ref) {
    this.ref = ref && this.keys.some((k) => ref.cols[k]) ? ref : null;
    this.refKeyEl.hidden = !this.ref;
    this.refKeyEl.textContent = this.ref ? `faded: ${ref.label}` : '';
    this.root.dataset.ref = this.ref ? 'true' : 'false';
    this.yRange = null;
  }

  drawMarkers(u) {
    if (!this.markers.length) return;
    const g = u.ctx;
    const th = theme();
    const top = u.bbox.top;
    const bottom = u.bbox.top + u.bbox.height;
    // uPlot's canvas is in device pixels: the label's size and offsets are scaled by the
    // pixel ratio, so a marker reads at 12 CSS px on a phone's dense screen as on a desktop.
    const dpr = window.devicePixelRatio || 1;
    g.save();
    g.font = `${Math.round(12 * dpr)}px system-ui, sans-serif`;
    g.textBaseline = 'top';
    for (const m of this.markers) {
      const x = Math.round(u.valToPos(m.x, 'x', true)) + 0.5;
      g.strokeStyle = MARKER_COLORS[m.kind] || th.axis;
      g.fillStyle = g.strokeStyle;
      g.lineWidth = dpr;
      g.setLineDash([3 * dpr, 3 * dpr]);
      g.beginPath();
      g.moveTo(x, top);
      g.lineTo(x, bottom);
      g.stroke();
      g.fillText(m.label, x + 3 * dpr, top + 2 * dpr);
    }
    g.restore();
  }

  /** The newest drawn value of each series (null where absent). */
  lastValues() {
    if (this._last) return this._last;
    this._last = this.out.ys.map((y) => {
      for (let i = y.length - 1; i >= 0; i--) if (y[i] != null) return y[i];
      return null;
    });
    return this._last;
  }

  /** Follows the container's width. Returns true if it changed. */
  resize() {
    const w = Math.max(200, Math.floor(this.liveEl.clientWidth || this.width));
    if (Math.abs(w - this.width) < 2) return false;
    this.width = w;
    this.u.setSize({ width: w, height: this.height });
    return true;
  }

  destroy() {
    this.u.destroy();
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
    this.series = [];
    parent.append(this.root);
  }
  update() {}
  setReference() {}
  resize() {
    return false;
  }
  lastValues() {
    return [];
  }
  valueAt() {
    return null;
  }
  destroy() {
    this.root.remove();
  }
}
