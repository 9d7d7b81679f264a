// Operator token: the token form, the auth badge and the read-only notice. Writes `hasToken`
// and `tokenRefused` to the store; each panel enables its own controls from them (the
// `operable` selector), so this one knows no other panel's buttons.

import { api, auth, checkToken, onAuthorized, onUnauthorized } from '../api.js';
import { store, readOnlyWhy } from '../store.js';
import { $, setMsg, banner, errorText, clearNotAuthorised } from '../dom.js';

/**
 * Every mutating control that is disabled says why in its tooltip (`data-why`): the page's
 * reason when it is read-only; its own title again when it is enabled.
 */
function sayWhyDisabled(why) {
  for (const el of document.querySelectorAll('[data-mutating]')) {
    if (!('title0' in el.dataset)) el.dataset.title0 = el.title || '';
    const want = el.disabled && why ? why : el.dataset.title0;
    if (el.title !== want) el.title = want;
    if (el.disabled && why) {
      if (el.dataset.why !== why) el.dataset.why = why;
    } else if ('why' in el.dataset) delete el.dataset.why;
  }
}

export function init() {
  store.set({ hasToken: !!auth.token });

  /** The token in use changes (entered, forgotten): none is refused yet. */
  function useToken(token) {
    auth.set(token);
    store.set({ hasToken: !!auth.token, tokenRefused: false });
  }

  // Why the page is read-only, said once at the top and on every disabled control it affects.
  store.subscribe(
    readOnlyWhy,
    (why) => {
      const notice = $('readonly-notice');
      notice.textContent = why;
      notice.hidden = !why;
      sayWhyDisabled(why);
    },
    { now: true },
  );
  new MutationObserver(() => sayWhyDisabled(readOnlyWhy(store.get()))).observe(document.body, { subtree: true, attributes: true, attributeFilter: ['disabled'] });

  store.subscribe(
    (s) => [s.hasToken, s.tokenRefused, s.authRequired],
    ([token, refused, required]) => {
      const badge = $('auth-status');
      if (token && refused) {
        badge.textContent = 'token refused';
        badge.dataset.kind = 'refused';
      } else {
        badge.textContent = token ? 'operator' : required ? 'read-only' : 'open: no token needed';
        badge.dataset.kind = token ? 'operator' : 'readonly';
      }
      $('token-clear').disabled = !token;
    },
    { now: true },
  );

  /** Clears the messages an earlier refused token left (a good token makes them stale). */
  function clearAuthMessages() {
    const b = $('message');
    if (b.dataset.kind === 'error' && /^Not authorised|401/.test(b.textContent)) banner('');
    clearNotAuthorised();
  }

  $('token-form').addEventListener('submit', async (ev) => {
    ev.preventDefault();
    const input = $('token-input');
    const token = input.value.trim();
    if (!token) {
      setMsg('token-msg', 'Enter a token, or use Forget to go read-only.');
      return;
    }
    // Checked on entry, so that a wrong token is said wrong now, not when an action fails.
    let good;
    try {
      good = await checkToken(token);
    } catch (e) {
      setMsg('token-msg', `Not kept: ${errorText(e)}`);
      return;
    }
    if (!good) {
      setMsg('token-msg', 'Wrong token: the server refused it (401). Nothing was kept.');
      return;
    }
    useToken(token);
    input.value = '';
    // A session cookie for the same person, so that a console without anonymous viewers lets
    // this page read too (best effort: the token alone still commands).
    api('POST', '/api/session', { token }).catch(() => {});
    setMsg('token-msg', 'Token accepted by the server; kept for this tab only (sessionStorage).', 'ok');
    clearAuthMessages();
  });

  $('token-clear').addEventListener('click', () => {
    useToken('');
    setMsg('token-msg', 'Token forgotten: read-only.', 'info');
  });

  onUnauthorized((e) => {
    store.set({ hasToken: !!auth.token, tokenRefused: !!auth.token });
    setMsg('token-msg', auth.token ? 'The server refused this token (401).' : 'A token is needed (401).');
    banner(errorText(e));
  });

  onAuthorized(() => {
    if (!store.get().tokenRefused) return;
    store.set({ tokenRefused: false });
    setMsg('token-msg', '');
    clearAuthMessages();
  });

  // A token kept from earlier in this tab is checked again when the page loads.
  (async () => {
    const token = auth.token;
    if (!token) return;
    let refused;
    try {
      refused = !(await checkToken(token));
    } catch {
      return; // the server cannot say now; the first action will
    }
    store.set({ tokenRefused: refused });
    if (refused) setMsg('token-msg', 'The server refused the kept token (401): enter it again.');
  })();
}
