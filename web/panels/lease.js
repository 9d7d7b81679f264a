// The control lease and who this page is: signing in from a link (`#sign-in=TOKEN`, the token
// exchanged for a session cookie and removed from the address bar), the holder, the queue and
// the time left (counted down between reads), and the ask, release, hand-over and (admins)
// force buttons; the audit trail's newest rows for admins. Writes `session` and `lease` to the
// store; other panels follow them through the `operable` selector.

import { api } from '../api.js';
import { store, events } from '../store.js';
import { $, h, setText, setMsg, banner, errorText } from '../dom.js';

/** How often the page reads the session and the lease: also the holder's sign of life. */
const POLL_MS = 5000;

const fmt = (s) => (s >= 60 ? `${Math.floor(s / 60)} min ${String(Math.round(s % 60)).padStart(2, '0')} s` : `${Math.round(s)} s`);

async function loadSession() {
  try {
    store.set({ session: await api('GET', '/api/session') });
  } catch {
    /* the status poll reports an unreachable console */
  }
}

async function loadLease() {
  try {
    store.set({ lease: { ...(await api('GET', '/api/lease')), at: performance.now() } });
  } catch {
    /* as above */
  }
}

/** A sign-in link: the token in the fragment goes to POST /api/session, then away. */
async function signInFromLink() {
  const m = /^#sign-in=([0-9A-Za-z_-]{16,128})$/.exec(location.hash);
  if (!m) return;
  history.replaceState(null, '', location.pathname + location.search);
  try {
    const who = await api('POST', '/api/session', { token: m[1] });
    store.set({ session: who });
    banner(`Signed in as ${who.name} (${who.role}).`, 'info');
  } catch (e) {
    banner(`Sign-in failed: ${errorText(e)}`);
  }
}

async function act(method, path, body, done) {
  try {
    const doc = await api(method, path, body);
    store.set({ lease: { ...doc, at: performance.now() } });
    setMsg('lease-msg', done, 'ok');
  } catch (e) {
    setMsg('lease-msg', errorText(e));
  }
}

function render([lease, session]) {
  setText($('session-who'), session && session.name ? `${session.name} (${session.role})` : 'not signed in');
  $('lease-admin').hidden = !(session && session.role === 'admin');
  const holder = lease && lease.holder;
  setText($('lease-holder'), holder ? `${holder.name} (${holder.role})` : 'nobody');
  const queue = (lease && lease.queue) || [];
  setText($('lease-queue'), queue.length ? queue.map((w) => w.name).join(', ') : 'empty');
  const select = $('lease-handoff-to');
  const names = queue.map((w) => w.name);
  if ([...select.options].map((o) => o.value).join() !== names.join()) {
    select.replaceChildren(...names.map((n) => h('option', { value: n, text: n })));
  }
  const me = session && session.name;
  const mine = !!holder && holder.name === me;
  const canAsk = !!session && (session.role === 'operator' || session.role === 'admin');
  $('lease-ask').disabled = !canAsk || mine;
  $('lease-release').disabled = !mine && !names.includes(me);
  $('lease-handoff').disabled = !mine || !names.length;
  tick();
}

/** The time left, counted down from the last read. */
function tick() {
  const lease = store.get().lease;
  const holder = lease && lease.holder;
  if (!holder) return setText($('lease-left'), '');
  const left = Math.max(0, holder.expires_in_s - (performance.now() - lease.at) / 1000);
  setText($('lease-left'), `· ${fmt(left)} left`);
}

async function loadAudit() {
  try {
    const page = await api('GET', '/api/audit?limit=50');
    const rows = page.entries.map((e) =>
      h('tr', {}, ...[e.at, e.who ?? 'anonymous', e.from ?? '', e.action, String(e.status), e.detail].map((t) => h('td', { text: t }))),
    );
    $('audit-table').tBodies[0].replaceChildren(...rows);
    $('audit').hidden = false;
  } catch (e) {
    setMsg('lease-msg', errorText(e));
  }
}

export function init() {
  store.subscribe(['lease', 'session'], render, { now: true });
  events.on('lease', (m) => store.set({ lease: { ...m, at: performance.now() } }));
  events.on('lease-warning', (m) => {
    const me = store.get().session;
    const who = me && me.name === m.name ? 'Your lease' : `${m.name}'s lease`;
    banner(`${who} ends in ${fmt(m.left_s)}.`, 'info');
  });
  $('lease-ask').addEventListener('click', () => act('POST', '/api/lease', undefined, 'Asked: the lease is yours, or you wait in its queue.'));
  $('lease-release').addEventListener('click', () => act('DELETE', '/api/lease', undefined, 'Released.'));
  $('lease-handoff').addEventListener('click', () => {
    const to = $('lease-handoff-to').value;
    if (to) act('POST', '/api/lease/handoff', { to }, `Handed over to ${to}.`);
  });
  $('lease-force-me').addEventListener('click', () => {
    const me = store.get().session;
    if (me && me.name) act('POST', '/api/lease/force', { to: me.name }, 'Forced: the lease is yours.');
  });
  $('lease-force-free').addEventListener('click', () => act('POST', '/api/lease/force', { to: null }, 'Forced free.'));
  $('audit-load').addEventListener('click', loadAudit);
  setInterval(tick, 1000);
  setInterval(() => {
    loadSession();
    loadLease();
  }, POLL_MS);
  signInFromLink().finally(() => {
    loadSession();
    loadLease();
  });
}
