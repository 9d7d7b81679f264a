// Strategy and gains, docked beside the plots: the strategy select, the active strategy's gains
// with step nudges, the difference from the rig's defaults (`gains-diff`), an undo of our own
// changes (`gains-undo`); the other strategies' gains folded below. Shows the store's `gains`
// (reloaded for each connection, each new rig and each `gains` frame) and enables its own
// controls from `operable`.

import { api } from '../api.js';
import { fmt } from '../scope.js';
import { store, events, operable, activeStrategy } from '../store.js';
import { applyStatus, loadGains, setGains } from '../actions.js';
import { $, h, setMsg, errorText } from '../dom.js';

/** Gains in a reading order: inner loop (kp, kd) first, filter settings last. */
function gainOrder(names) {
  const rank = (n) => (n === 'kp' ? 0 : n === 'kd' ? 1 : n.startsWith('deriv') ? 9 : 5);
  return [...names].sort((a, b) => rank(a) - rank(b) || a.localeCompare(b));
}

/** A nudged value: ±10 % of a non-zero value, else 1 % of the range; kept in the range. */
export function nudge(v, dir, sc = {}) {
  const lo = Number.isFinite(sc.min) ? sc.min : -Infinity;
  const hi = Number.isFinite(sc.max) ? sc.max : Infinity;
  let next;
  if (v !== 0 && Number.isFinite(v)) next = dir > 0 ? v * 1.1 : v / 1.1;
  else next = (Number.isFinite(hi - lo) ? (hi - lo) / 100 : 0.01) * dir;
  next = Math.min(hi, Math.max(lo, next));
  return Number(next.toPrecision(4));
}

export function init() {
  let pending = false;
  /** Our own changes, newest last: {strategy, name, from, to}. */
  const history = [];

  const reload = () => loadGains().catch((e) => setMsg('strategy-msg', `Gains: ${errorText(e)}`));
  store.subscribe('hello', reload);
  events.on('gains', reload);

  // A new rig: its strategies, and their gains.
  store.subscribe('rig', (rig) => {
    if (!rig) return;
    const sel = $('strategy');
    const list = rig.strategies || [];
    const st = store.get().status;
    const cur = (st && st.strategy) || sel.value;
    sel.replaceChildren(...list.map((s) => h('option', { value: s, text: s })));
    if (list.includes(cur)) sel.value = cur;
    reload();
  });

  /** The gain inputs, their nudges and the strategy select follow the token and the link. */
  function enable() {
    const ok = operable(store.get());
    for (const el of [$('strategy'), ...document.querySelectorAll('.gain-group [data-mutating]')]) el.disabled = !ok;
  }
  store.subscribe(operable, enable, { now: true });

  /** The active strategy: select (unless a change is in flight), and its gains in the dock. */
  function showStrategy(name) {
    if (!name) return;
    if (!pending) $('strategy').value = name;
    const dock = $('gains');
    const others = $('gains-others-box');
    for (const g of document.querySelectorAll('.gain-group')) {
      const on = g.dataset.strategy === name;
      g.dataset.active = String(on);
      const home = on ? dock : others;
      if (g.parentElement !== home) home.append(g);
    }
  }
  store.subscribe(activeStrategy, showStrategy);

  $('strategy').addEventListener('change', async (ev) => {
    const name = ev.target.value;
    pending = true;
    setMsg('strategy-msg', `switching to ${name}…`, 'info');
    try {
      const doc = await api('PUT', '/api/strategy', { strategy: name });
      pending = false;
      // Status replies sent before the switch took effect are stale for a moment.
      store.set({ strategyHold: { name: doc.strategy, until: performance.now() + 1500 } });
      applyStatus({ strategy: doc.strategy });
      showStrategy(doc.strategy);
      setMsg('strategy-msg', '');
    } catch (e) {
      pending = false;
      setMsg('strategy-msg', errorText(e));
      const st = store.get().status;
      if (st && st.strategy) showStrategy(st.strategy);
    }
  });

  /** Builds (or refreshes) the gain inputs: one fieldset per strategy, one input per gain. */
  function render(doc) {
    if (!doc) return;
    const rig = store.get().rig;
    const order = (rig && rig.strategies) || Object.keys(doc.gains);
    const names = order.filter((s) => doc.gains[s]);
    const shape = names.map((s) => `${s}:${Object.keys(doc.gains[s]).join(',')}`).join(';');
    const dock = $('gains');
    if (dock.dataset.shape !== shape) {
      dock.dataset.shape = shape;
      for (const g of document.querySelectorAll('.gain-group')) g.remove();
      $('gains-others-box').append(...names.map((s) => gainGroup(s, doc)));
    }
    for (const s of names) {
      for (const [name, v] of Object.entries(doc.gains[s])) {
        const input = $(`gain-${s}-${name}`);
        if (!input) continue;
        input.dataset.active = String(v);
        const def = ((doc.schema[s] || {})[name] || {}).default;
        input.closest('.gain').dataset.changed = String(Number.isFinite(def) && Math.abs(v - def) > 1e-9 * Math.max(1, Math.abs(def)));
        // Leave alone what the user is typing, and a value that is not a number yet.
        if (document.activeElement !== input && input.getAttribute('aria-invalid') !== 'true') input.value = String(v);
      }
    }
    showStrategy(activeStrategy(store.get()) || names[0]);
    enable();
  }
  store.subscribe('gains', render);

  function gainGroup(strategy, doc) {
    const schema = (doc.schema && doc.schema[strategy]) || {};
    const fs = h('fieldset', { class: 'gain-group', dataset: { strategy } }, h('legend', {}, strategy, h('span', { class: 'active-tag', text: 'active' })));
    for (const name of gainOrder(Object.keys(doc.gains[strategy]))) {
      const sc = schema[name] || {};
      const id = `gain-${strategy}-${name}`;
      const range = Number.isFinite(sc.min) || Number.isFinite(sc.max) ? `${sc.min ?? '−∞'} … ${sc.max ?? '∞'}` : '';
      const input = h('input', {
        id,
        type: 'text',
        inputmode: 'decimal',
        spellcheck: 'false',
        autocomplete: 'off',
        testid: id,
        'data-mutating': true,
        dataset: { strategy, name },
        title: sc.doc || name,
      });
      input.addEventListener('input', () => delete input.dataset.submitted);
      input.addEventListener('keydown', (ev) => {
        if (ev.key === 'Enter') submit(input);
        if (ev.key === 'Escape') {
          input.value = input.dataset.active ?? '';
          input.removeAttribute('aria-invalid');
          setMsg(`gain-msg-${strategy}-${name}`, '');
        }
      });
      input.addEventListener('change', () => submit(input));
      const step = (dir) => () => {
        const v = Number(input.dataset.active);
        input.value = String(nudge(v, dir, sc));
        submit(input);
      };
      fs.append(
        h(
          'div',
          { class: 'gain' },
          h('label', { for: id, title: sc.doc || '' }, name, h('small', { text: sc.unit && sc.unit !== '1' ? ` ${sc.unit}` : '' })),
          h('button', { type: 'button', class: 'small nudge', testid: `gain-down-${strategy}-${name}`, 'data-mutating': true, title: `${name} − 10 %`, onclick: step(-1), text: '−' }),
          input,
          h('button', { type: 'button', class: 'small nudge', testid: `gain-up-${strategy}-${name}`, 'data-mutating': true, title: `${name} + 10 %`, onclick: step(1), text: '+' }),
          h('small', { class: 'gain-range', text: range }),
          h('div', { class: 'msg gain-msg', testid: `gain-msg-${strategy}-${name}`, role: 'alert' }),
        ),
      );
    }
    return fs;
  }

  /** PUTs one gain; a refusal shows the server's sentence under the input. */
  async function submit(input, { undo = false } = {}) {
    const { strategy, name } = input.dataset;
    const text = input.value.trim();
    if (input.dataset.submitted === text) return; // Enter then blur: once
    input.dataset.submitted = text;
    const msgId = `gain-msg-${strategy}-${name}`;
    const v = Number(text);
    if (text === '' || !Number.isFinite(v)) {
      input.setAttribute('aria-invalid', 'true');
      setMsg(msgId, `${name}: enter a number.`);
      return;
    }
    const from = Number(input.dataset.active);
    input.classList.add('pending');
    try {
      const doc = await api('PUT', '/api/gains', { [strategy]: { [name]: v } });
      input.removeAttribute('aria-invalid');
      delete input.dataset.submitted;
      if (!undo && Number.isFinite(from) && from !== v) history.push({ strategy, name, from, to: v });
      setMsg(msgId, 'applied', 'ok');
      setTimeout(() => {
        const m = $(msgId);
        if (m && m.dataset.kind === 'ok') setMsg(msgId, '');
      }, 2500);
      setGains(doc);
    } catch (e) {
      // Refused: the field shows again what the rig runs, and the sentence what was refused.
      const active = input.dataset.active ?? '';
      input.value = active;
      input.removeAttribute('aria-invalid');
      delete input.dataset.submitted;
      setMsg(msgId, `${errorText(e)} ${name} stays ${active}.`);
    } finally {
      input.classList.remove('pending');
    }
  }

  /** The active strategy's gains that differ from the rig's defaults. */
  function changed(strategy) {
    const doc = store.get().gains;
    if (!doc || !doc.gains[strategy]) return [];
    const out = [];
    for (const name of gainOrder(Object.keys(doc.gains[strategy]))) {
      const v = doc.gains[strategy][name];
      const def = ((doc.schema[strategy] || {})[name] || {}).default;
      if (Number.isFinite(def) && Number.isFinite(v) && Math.abs(v - def) > 1e-9 * Math.max(1, Math.abs(def))) out.push({ name, v, def });
    }
    return out;
  }

  function renderDiff() {
    const s = activeStrategy(store.get());
    const box = $('gains-diff');
    const diff = s ? changed(s) : [];
    box.dataset.count = String(diff.length);
    if (!diff.length) {
      box.replaceChildren(h('span', { class: 'hint', text: s ? `${s}: the rig's defaults` : '' }));
    } else {
      box.replaceChildren(
        h('span', { class: 'hint', text: `${s} vs defaults: ` }),
        ...diff.map((d) => {
          const pct = d.def !== 0 ? ` (${d.v > d.def ? '+' : '−'}${fmt(Math.abs((100 * (d.v - d.def)) / d.def))} %)` : '';
          return h('span', { class: 'diff', dataset: { gain: d.name }, text: `${d.name} ${fmt(d.v)} ← ${fmt(d.def)}${pct}` });
        }),
      );
    }
    const undo = $('gains-undo');
    const last = history[history.length - 1];
    undo.dataset.depth = String(history.length);
    undo.title = last ? `Set ${last.strategy}.${last.name} back to ${last.from}` : 'Nothing to undo';
    undo.textContent = last ? `Undo ${last.name}` : 'Undo';
    const can = operable(store.get());
    undo.disabled = !last || !can;
    $('gains-defaults').disabled = !diff.length || !can;
  }

  store.subscribe((s) => [activeStrategy(s), s.gains, operable(s)], renderDiff, { now: true });

  $('gains-undo').addEventListener('click', async () => {
    const last = history.pop();
    if (!last) return renderDiff();
    const input = $(`gain-${last.strategy}-${last.name}`);
    if (!input) return renderDiff();
    input.value = String(last.from);
    delete input.dataset.submitted;
    await submit(input, { undo: true });
    renderDiff();
  });

  $('gains-defaults').addEventListener('click', async () => {
    const s = activeStrategy(store.get());
    const diff = changed(s);
    if (!diff.length) return;
    try {
      const doc = await api('PUT', '/api/gains', { [s]: Object.fromEntries(diff.map((d) => [d.name, d.def])) });
      for (const d of diff) history.push({ strategy: s, name: d.name, from: d.v, to: d.def });
      setGains(doc);
      setMsg('strategy-msg', '');
    } catch (e) {
      setMsg('strategy-msg', errorText(e));
    }
  });
}
