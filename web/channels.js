// Telemetry channel names → what the plots draw: per task axis its desired channel and its
// measured channel per error source, and the error channels computed at ingest. Shared by the
// live scopes and the stored trials.

/** How the error sources name their measured channels (`roll_fb_deg`, `x_tab_mm`, ...). */
const SOURCE_SUFFIX = { computed: ['fb', 'computed', 'fk'], imu: ['imu'], tablet: ['tab', 'tablet'], truth: ['true', 'truth'] };
export const SOURCE_ORDER = ['computed', 'imu', 'tablet', 'truth'];

export function sourceLabel(s) {
  return { computed: 'computed (encoders, FK)', imu: 'IMU', tablet: 'tablet', truth: 'truth (sim)' }[s] || s;
}

/** The rig's task axes [{name, unit}] from /api/rig, else from the hello. */
export function axisList(S) {
  const raw = (S.rig && S.rig.axes) || (S.hello && S.hello.axes) || [];
  return raw.map((a) => (typeof a === 'string' ? { name: a, unit: a.split('_').pop() } : a));
}

/**
 * For each task axis, its desired channel and its measured channel per error source, found
 * by name in `channels` (a Set): `roll_deg` → `roll_d_deg`, `roll_fb_deg`, `roll_imu_deg`, ...
 */
export function mapChannels(S, channels) {
  const rigSources = S.rig && S.rig.sources ? Object.keys(S.rig.sources) : [];
  const sources = [...new Set([...SOURCE_ORDER, ...rigSources])];
  const axes = axisList(S).map((a) => {
    const unit = a.unit || a.name.split('_').pop();
    const base = a.name.endsWith(`_${unit}`) ? a.name.slice(0, -unit.length - 1) : a.name;
    const d = `${base}_d_${unit}`;
    const measured = {};
    for (const src of sources) {
      for (const suf of SOURCE_SUFFIX[src] || [src]) {
        const ch = `${base}_${suf}_${unit}`;
        if (channels.has(ch)) {
          measured[src] = ch;
          break;
        }
      }
    }
    return { name: a.name, base, unit, d: channels.has(d) ? d : null, measured };
  });
  const present = sources.filter((s) => axes.some((a) => a.measured[s]));
  return { axes, sources: present };
}

/**
 * The error channels computed at ingest: `err:<source>:<axis>` = desired − measured, and
 * for a planar rig `err:<source>:path_mm`, the Euclidean position error (3-RRR Table 1).
 */
export function derivedChannels(map) {
  const out = [];
  for (const src of map.sources) {
    for (const a of map.axes) {
      if (a.d && a.measured[src]) out.push({ key: `err:${src}:${a.name}`, d: a.d, m: a.measured[src] });
    }
    const ex = `err:${src}:x_mm`;
    const ey = `err:${src}:y_mm`;
    if (out.some((o) => o.key === ex) && out.some((o) => o.key === ey)) out.push({ key: `err:${src}:path_mm`, path: [ex, ey] });
  }
  return out;
}

/** Adds the derived error columns to `cols` ({name: array}, `n` values each), in place. */
export function addDerived(derived, cols, n) {
  for (const d of derived) {
    const out = new Float64Array(n);
    if (d.path) {
      const ex = cols[d.path[0]];
      const ey = cols[d.path[1]];
      if (!ex || !ey) continue;
      for (let i = 0; i < n; i++) out[i] = Math.hypot(ex[i], ey[i]);
    } else {
      const a = cols[d.d];
      const b = cols[d.m];
      if (!a || !b) continue;
      for (let i = 0; i < n; i++) out[i] = a[i] == null || b[i] == null ? NaN : a[i] - b[i];
    }
    cols[d.key] = out;
  }
  return cols;
}
