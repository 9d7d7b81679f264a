// The dashboard's one state store and its one event bus.
//
// STATE declares every field the modules share, with its initial value and what it holds;
// `store.set(patch)` is the only way to change one (a field not declared here is an error), and
// `store.subscribe(selector, fn)` calls `fn` when the selected part changes (a `set` that
// changes no field notifies no one). Panels read the state (`store.get()`), subscribe to what
// they show and write only through `set`.
//
// EVENTS declares the transient events: news that is not state (a telemetry batch, a marker
// for the plots, a trial's progress frame). `events.emit(name, payload)` and
// `events.on(name, fn)`, one name each, no other bus.
//
// The selectors at the end are the derived values several panels read.

/** The shared state: every field, its initial value and what it holds. */
const STATE = {
  /** GET /api/rig: name, axes, sources, strategies (actions.loadRig). A new document means
   *  the page (re)connected to a console: the panels reload the lists they show. */
  rig: null,
  /** The WebSocket's last `hello` frame (frames.js fields): channels, rates, axes. A new one
   *  on every connection. */
  hello: null,
  /** The status document: GET /api/status, `status` frames, state events and command replies
   *  merged by actions.applyStatus (its only writer). */
  status: null,
  /** performance.now() of the last status merged (the poll stands in for a quiet socket). */
  statusAt: 0,
  /** `state` and `fault` frames seen: a status reply sent before the newest of them keeps
   *  their state and fault (actions.applyStatus). */
  stateEvents: 0,
  /** Rig time (s) at the current or last run's t = 0, null before any run: the plots' x axis. */
  runStartRigS: null,
  /** The current or last run's id, with runStartRigS. */
  runId: null,
  /** {name, until}: the strategy this page just switched to, kept over older status replies
   *  until the server's `strategy` frame or `until` (performance.now() ms) (panels/gains.js). */
  strategyHold: null,
  /** GET /api/gains or a PUT's answer: every strategy's gains, their schema, the active one
   *  (actions.setGains). */
  gains: null,
  /** GET /api/trajectories: [{name, builtin, duration_s, description}] (panels/trajectories.js). */
  trajectories: [],
  /** The Run card's trajectory as a spec string (name and parameters), null while none is
   *  chosen (panels/trajectories.js). */
  chosenTrajectory: null,
  /** GET /api/trials: the stored trials, newest first (panels/trials.js). */
  trials: [],
  /** GET /api/session: who this page is ({name, role, via, lease_required}; panels/lease.js). */
  session: null,
  /** The control lease (GET /api/lease, `lease` frames): holder, queue, length, whether it is
   *  required; `at` is performance.now() when it was read, for the countdown (panels/lease.js). */
  lease: null,
  /** The page holds an operator token (kept in sessionStorage by api.js) (panels/auth.js). */
  hasToken: false,
  /** Mutations need the token: true until the server says otherwise (rig or status). */
  authRequired: true,
  /** The server answered 401 to the token in use (panels/auth.js). */
  tokenRefused: false,
  /** false while neither REST nor the WebSocket reaches the console. */
  serverUp: true,
  /** {channels, maxRateHz}: what the live plots ask /ws for (panels/scopes.js; app.js sends it). */
  subscription: null,
};

/** The transient events: name → its payload. */
const EVENTS = {
  /** A `telemetry` frame: {seq, t_s, channels}, for the live plots. */
  telemetry: 'frame',
  /** A `lagged` frame: {missed}, batches this client lost. */
  lagged: 'frame',
  /** A `subscribed` frame: {rate_hz}, the server took the plots' subscription. */
  subscribed: 'frame',
  /** A `gains` frame: {strategy}, some gains changed on the server. */
  gains: 'frame',
  /** A `run` frame: {run_id, event}, a live run started or ended. */
  run: 'frame',
  /** A `trial` frame: {id, state, progress}. */
  trial: 'frame',
  /** A mark on the live plots at the newest sample: {kind, label}. */
  marker: '{kind, label}',
  /** This page queued a trial: {id, open}; the trials panel follows it (and opens it when done
   *  unless `open` is false). */
  'trial-queued': '{id, open}',
  /** This page uploaded a trajectory: its name; both trajectory selects choose it. */
  'trajectory-uploaded': 'name',
  /** A `lease` frame: the lease changed hands or its queue changed. */
  lease: 'frame',
  /** A `lease_warning` frame: {name, left_s}, the holder's lease ends soon. */
  'lease-warning': 'frame',
};

/** Equal for a subscription: the same value, or arrays of the same values. */
function same(a, b) {
  if (Object.is(a, b)) return true;
  if (!Array.isArray(a) || !Array.isArray(b) || a.length !== b.length) return false;
  return a.every((x, i) => Object.is(x, b[i]));
}

/**
 * A store over `fields` (name → initial value). `subscribe(sel, fn, {now})`: `sel` is a field
 * name, an array of names (fn gets their values as an array) or a function of the state
 * (compared by identity, or element-wise when it returns an array); `fn(value, previous,
 * state)` runs after each `set` that changes it (and at once with `now`). A `set` from inside
 * a subscriber is applied at once and its subscribers called after the current round.
 */
export function createStore(fields) {
  let state = Object.freeze({ ...fields });
  const subs = [];
  let notifying = false;
  let again = false;

  const check = (k) => {
    if (!Object.hasOwn(fields, k)) throw new Error(`store: no field \`${k}\` (declare it in web/store.js)`);
  };

  function notify() {
    if (notifying) {
      again = true;
      return;
    }
    notifying = true;
    try {
      for (let round = 0; round === 0 || again; round++) {
        if (round > 50) throw new Error('store: subscribers keep changing the state');
        again = false;
        for (const sub of subs.slice()) {
          const v = sub.select(state);
          if (same(v, sub.last)) continue;
          const prev = sub.last;
          sub.last = v;
          try {
            sub.fn(v, prev, state);
          } catch (e) {
            queueMicrotask(() => {
              throw e; // reported as the page's error; the other subscribers still run
            });
          }
        }
      }
    } finally {
      notifying = false;
    }
  }

  return {
    get: () => state,
    set(patch) {
      const keys = Object.keys(patch);
      keys.forEach(check);
      // Nothing new (a `serverUp: true` on every status reply): no state, no notification.
      if (keys.every((k) => Object.is(state[k], patch[k]))) return;
      state = Object.freeze({ ...state, ...patch });
      notify();
    },
    subscribe(sel, fn, { now = false } = {}) {
      let select = sel;
      if (typeof sel === 'string') {
        check(sel);
        select = (s) => s[sel];
      } else if (Array.isArray(sel)) {
        sel.forEach(check);
        select = (s) => sel.map((k) => s[k]);
      }
      const sub = { select, fn, last: select(state) };
      subs.push(sub);
      if (now) fn(sub.last, undefined, state);
      return () => subs.splice(subs.indexOf(sub), 1);
    },
  };
}

/** An event bus over `names` (an emit or listen of any other name is an error). */
export function createEvents(names) {
  const listeners = new Map(Object.keys(names).map((n) => [n, []]));
  const of = (name) => {
    const l = listeners.get(name);
    if (!l) throw new Error(`events: no event \`${name}\` (declare it in web/store.js)`);
    return l;
  };
  return {
    on: (name, fn) => of(name).push(fn),
    emit(name, payload) {
      for (const fn of of(name)) fn(payload);
    },
  };
}

/** The page's store and bus. */
export const store = createStore(STATE);
export const events = createEvents(EVENTS);

// --- Selectors ---------------------------------------------------------------------------

/** This page is signed in as an operator or admin (a session cookie). */
export const signedInOperator = (s) => !!s.session && (s.session.role === 'operator' || s.session.role === 'admin');
/** The page may command the rig where a lease is required: it holds the lease. */
export const holdsLease = (s) => !s.lease || !s.lease.required || (!!s.session && !!s.lease.holder && s.lease.holder.name === s.session.name);
/** The page may change things: it holds a token or an operator's session, or the server needs
 *  none; and the lease where the console requires one. */
export const canMutate = (s) => (s.hasToken || signedInOperator(s) || !s.authRequired) && holdsLease(s);
/** Why this page cannot change anything, in a sentence ('' when it can): what the read-only
 *  notice says and every disabled mutating control's tooltip. */
export const readOnlyWhy = (s) => {
  if (!s.serverUp) return 'The console cannot be reached: nothing can be changed from here until it is back.';
  if (!(s.hasToken || signedInOperator(s) || !s.authRequired)) {
    if (s.session && s.session.role === 'viewer') return `Read-only: ${s.session.name} is a viewer. An operator runs, tunes and resets the rig; the E-STOP works for everyone.`;
    return 'Read-only: sign in or enter the operator token to run, tune or reset the rig. The E-STOP works without it.';
  }
  if (!holdsLease(s)) {
    const holder = s.lease && s.lease.holder;
    return holder
      ? `Read-only: ${holder.name} holds the control lease. Ask for control to run, tune or reset the rig; the E-STOP works for everyone.`
      : 'Read-only: the control lease is free. Ask for control to run, tune or reset the rig.';
  }
  return '';
};
/** ...and the console can be reached: what a panel's mutating controls follow. */
export const operable = (s) => s.serverUp && canMutate(s);
/** The loop's state (`idle`, `running`, ...), null before the first status. */
export const loopState = (s) => (s.status && s.status.state) || null;
/** The active strategy: the status's, else the gains document's. */
export const activeStrategy = (s) => (s.status && s.status.strategy) || (s.gains && s.gains.active) || null;
