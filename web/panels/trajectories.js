// Trajectories, in the Run card: the list (`trajectories` in the store, reloaded for each new rig
// document), the trajectory select and its parameters (the run's choice, `chosenTrajectory`),
// the preview, upload and delete. `specOf`, `fillSelect` and `paramsFollow` are shared with the
// trials form, which has a select of its own.

import { api, trajectoryPath } from '../api.js';
import { StaticPlot } from '../plots.js';
import { axisList } from '../channels.js';
import { store, events, operable } from '../store.js';
import { $, h, setMsg, errorText, PALETTE } from '../dom.js';

const DEFAULT_TRAJECTORY = { mapaman: 'bicycle8', rrr3: 'circle' };

/** `name` with `key=value,...` parameters: the trajectory spec string the API accepts. */
export function specOf(name, params) {
  const p = (params || '').trim().replace(/^:/, '');
  if (!p) return name;
  return name.includes(':') ? `${name},${p}` : `${name}:${p}`;
}

/** Fills a trajectory select from the store's list, keeping `prefer` or its choice, else the rig's default. */
export function fillSelect(sel, prefer) {
  const S = store.get();
  const cur = prefer || sel.value;
  const built = S.trajectories.filter((t) => t.builtin);
  const up = S.trajectories.filter((t) => !t.builtin);
  const opt = (t) => h('option', { value: t.name, text: Number.isFinite(t.duration_s) ? `${t.name} · ${t.duration_s.toFixed(0)} s` : t.name, title: t.description || '' });
  const groups = [];
  if (built.length) groups.push(h('optgroup', { label: 'built in' }, ...built.map(opt)));
  if (up.length) groups.push(h('optgroup', { label: 'uploaded' }, ...up.map(opt)));
  sel.replaceChildren(...groups);
  const names = S.trajectories.map((t) => t.name);
  const rig = (S.rig && S.rig.rig) || (S.status && S.status.rig);
  const dflt = names.find((n) => n === DEFAULT_TRAJECTORY[rig]) || names.find((n) => n.startsWith(`${DEFAULT_TRAJECTORY[rig]}:`));
  if (names.includes(cur)) sel.value = cur;
  else if (dflt) sel.value = dflt;
  sel.dataset.last = sel.value;
}

/** A select of trajectories whose parameters field belongs to the trajectory chosen. */
export function paramsFollow(sel, params, then) {
  sel.addEventListener('change', () => {
    // The parameters were for the trajectory before: they do not carry over.
    if (sel.value !== sel.dataset.last) params.value = '';
    sel.dataset.last = sel.value;
    if (then) then();
  });
}

export function init() {
  const select = $('trajectory');
  const params = $('trajectory-params');
  let previewTimer = null;
  let previewPlot = null;
  let previewSeq = 0;

  const isUploaded = (name) => {
    const t = store.get().trajectories.find((x) => x.name === name);
    return !!t && !t.builtin;
  };

  /** The choice changed: the run's spec, the delete button, the preview. */
  function chosen() {
    store.set({ chosenTrajectory: select.value ? specOf(select.value, params.value) : null });
    enable();
    schedulePreview();
  }

  function enable() {
    const ok = operable(store.get());
    for (const id of ['trajectory-file', 'trajectory-name', 'trajectory-upload']) $(id).disabled = !ok;
    $('trajectory-delete').disabled = !(ok && isUploaded(select.value));
  }
  store.subscribe(operable, enable, { now: true });

  store.subscribe('trajectories', () => {
    fillSelect(select);
    chosen();
  });

  async function load() {
    try {
      const doc = await api('GET', '/api/trajectories');
      store.set({ trajectories: doc.trajectories || [] });
    } catch (e) {
      setMsg('trajectory-msg', `Trajectories: ${errorText(e)}`);
    }
  }
  // A new rig document: its list, and the upload's columns (time, then the rig's task axes).
  store.subscribe('rig', () => {
    $('upload-hint').querySelector('code').textContent = ['t_s', ...axisList(store.get()).map((a) => a.name)].join(',');
    load();
  });

  function schedulePreview() {
    clearTimeout(previewTimer);
    previewTimer = setTimeout(updatePreview, 300);
  }

  /** Fetches the selected trajectory (with its parameters) and plots its preview. */
  async function updatePreview() {
    const name = select.value;
    if (!name) return;
    const spec = specOf(name, params.value);
    const seq = ++previewSeq;
    let doc;
    try {
      doc = await api('GET', trajectoryPath(spec));
    } catch (e) {
      if (seq !== previewSeq) return;
      setMsg('trajectory-msg', errorText(e));
      $('trajectory-info').textContent = '';
      return;
    }
    if (seq !== previewSeq) return;
    setMsg('trajectory-msg', '');
    const meta = store.get().trajectories.find((t) => t.name === name) || {};
    $('trajectory-info').textContent = [
      Number.isFinite(doc.duration_s) ? `${doc.duration_s.toFixed(1)} s` : null,
      doc.builtin === false || meta.builtin === false ? 'uploaded' : 'built in',
      meta.description || doc.description || null,
    ]
      .filter(Boolean)
      .join(' · ');
    const pv = doc.preview || {};
    const axes = axisList(store.get()).filter((a) => Array.isArray(pv[a.name]));
    const extra = Object.keys(pv).filter((k) => k !== 't_s' && Array.isArray(pv[k]) && !axes.some((a) => a.name === k));
    const all = [...axes, ...extra.map((n) => ({ name: n, unit: n.split('_').pop() }))];
    const scales = [...new Set(all.map((a) => a.unit))];
    const shape = all.map((a) => a.name).join(',');
    const box = $('trajectory-preview');
    if (!previewPlot || previewPlot.shape !== shape) {
      if (previewPlot) previewPlot.destroy();
      previewPlot = new StaticPlot(box, {
        series: all.map((a, i) => ({ label: a.name, color: PALETTE[i % PALETTE.length], scale: a.unit })),
        scales,
        height: 120,
        live: false,
        testid: 'trajectory-preview-plot',
      });
      previewPlot.shape = shape;
    }
    previewPlot.set(pv.t_s || [], all.map((a) => pv[a.name]));
  }

  paramsFollow(select, params, chosen);
  params.addEventListener('input', chosen);

  $('trajectory-file').addEventListener('change', (ev) => {
    const f = ev.target.files[0];
    if (f && !$('trajectory-name').value) {
      $('trajectory-name').value = f.name.replace(/\.[^.]*$/, '').replace(/[^A-Za-z0-9_-]+/g, '_').slice(0, 40);
    }
  });

  $('trajectory-upload').addEventListener('click', async () => {
    const f = $('trajectory-file').files[0];
    const name = $('trajectory-name').value.trim();
    if (!f) return setMsg('upload-msg', 'Choose a CSV file first.');
    if (!name) return setMsg('upload-msg', 'Give the trajectory a name.');
    // The server would replace one of the same name: say so instead, nothing is sent. Asked of
    // the server's list as it is now (another client may have uploaded since the page loaded).
    let known = store.get().trajectories;
    try {
      known = (await api('GET', '/api/trajectories')).trajectories || known;
    } catch {
      /* the POST below says what is wrong with the console */
    }
    if (known.some((t) => t.name === name)) {
      return setMsg('upload-msg', `A trajectory named ${name} exists already: give another name, or delete that one first.`);
    }
    setMsg('upload-msg', 'checking against the workspace…', 'info');
    try {
      const csv = await f.text();
      const doc = await api('POST', '/api/trajectories', { name, csv });
      params.value = '';
      await load();
      fillSelect(select, doc.name);
      chosen();
      events.emit('trajectory-uploaded', doc.name);
      setMsg('upload-msg', `Uploaded ${doc.name}${Number.isFinite(doc.duration_s) ? ` (${doc.duration_s.toFixed(1)} s)` : ''}.`, 'ok');
    } catch (e) {
      setMsg('upload-msg', errorText(e));
    }
  });

  $('trajectory-delete').addEventListener('click', async () => {
    const name = select.value;
    try {
      await api('DELETE', trajectoryPath(name));
      await load();
      setMsg('upload-msg', `Deleted ${name}.`, 'ok');
    } catch (e) {
      setMsg('upload-msg', errorText(e));
    }
  });
}
