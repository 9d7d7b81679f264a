// Operator token and read-only mode: the token form, the auth badge, and which controls are
// enabled (from the token, the rig's state and whether the console is reachable).

import { auth, checkToken, onAuthorized, onUnauthorized } from '../api.js';
import { clearNotAuthorised } from '../context.js';

export function init(ctx) {
  const { S, $, setMsg, banner, errorText } = ctx;

  function refresh() {
    const token = auth.token;
    S.canMutate = !!token || !S.authRequired;
    $('readonly-notice').hidden = S.canMutate;
    const badge = $('auth-status');
    if (token && S.tokenRefused) {
      badge.textContent = 'token refused';
      badge.dataset.kind = 'refused';
    } else {
      badge.textContent = token ? 'operator' : S.authRequired ? 'read-only' : 'open: no token needed';
      badge.dataset.kind = token ? 'operator' : 'readonly';
    }
    $('token-clear').disabled = !token;
    applyEnabled();
  }

  /** Enables each `data-mutating` control from the token, the rig's state and the link. */
  function applyEnabled() {
    const st = S.status && S.status.state;
    const allowed = {
      'run-start': !st || st === 'idle',
      'run-pause': st === 'running',
      'run-resume': st === 'paused',
      'run-stop': st === 'running' || st === 'paused',
      'tune-start': !ctx.tune || ctx.tune.canStart(),
      'tune-apply': !!ctx.tune && ctx.tune.canApply(),
    };
    for (const el of document.querySelectorAll('[data-mutating]')) {
      const id = el.dataset.testid;
      let ok = S.serverUp && S.canMutate && (allowed[id] ?? true);
      if (id === 'trajectory-delete') ok = ok && ctx.trajectories.isUploaded($('trajectory').value);
      el.disabled = !ok;
    }
    // Open to everyone; unavailable only while the console cannot be reached at all.
    const estop = $('estop');
    estop.disabled = !S.serverUp;
    estop.title = S.serverUp
      ? 'Emergency stop: latches until reset. Open to everyone.'
      : 'The console cannot be reached: this button cannot stop anything. Use the rig’s hardware stop.';
    document.body.dataset.server = S.serverUp ? 'up' : 'down';
    if (ctx.gains) ctx.gains.renderDiff();
  }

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
    auth.set(token);
    S.tokenRefused = false;
    input.value = '';
    setMsg('token-msg', 'Token accepted by the server; kept for this tab only (sessionStorage).', 'ok');
    clearAuthMessages();
    refresh();
  });

  $('token-clear').addEventListener('click', () => {
    auth.set('');
    S.tokenRefused = false;
    setMsg('token-msg', 'Token forgotten: read-only.', 'info');
    refresh();
  });

  onUnauthorized((e) => {
    S.tokenRefused = !!auth.token;
    refresh();
    setMsg('token-msg', auth.token ? 'The server refused this token (401).' : 'A token is needed (401).');
    banner(errorText(e));
  });

  onAuthorized(() => {
    if (!S.tokenRefused) return;
    S.tokenRefused = false;
    setMsg('token-msg', '');
    clearAuthMessages();
    refresh();
  });

  /** A token kept from earlier in this tab is checked again when the page loads. */
  async function recheck() {
    const token = auth.token;
    if (!token) return;
    try {
      S.tokenRefused = !(await checkToken(token));
    } catch {
      return; // the server cannot say now; the first action will
    }
    if (S.tokenRefused) setMsg('token-msg', 'The server refused the kept token (401): enter it again.');
    refresh();
  }

  ctx.auth = { refresh, applyEnabled, recheck };
}
