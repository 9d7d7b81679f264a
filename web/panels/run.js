// Run controls and the e-stop.

import { api } from '../api.js';
import { specOf } from './trajectories.js';

export function init(ctx) {
  const { S, $, setMsg, banner, errorText } = ctx;

  /**
   * A POST that answers with the status document. The command acts on the next control tick,
   * so the reply may still show the state before it: a state event or a status read shortly
   * after has the last word.
   */
  async function command(path, body, msgId = 'run-msg') {
    const mark = S.stateEvents;
    try {
      const doc = await api('POST', path, body);
      if (doc && doc.state) ctx.status.render(doc, mark);
      setTimeout(ctx.status.load, 250);
      setMsg(msgId, '');
      return doc;
    } catch (e) {
      setMsg(msgId, errorText(e));
      ctx.status.load();
      return null;
    }
  }

  $('run-start').addEventListener('click', async () => {
    const spec = specOf($('trajectory').value, $('trajectory-params').value);
    if (!spec) return setMsg('run-msg', 'Choose a trajectory first.');
    const doc = await command('/api/run', { trajectory: spec });
    if (doc && doc.run_id != null) setMsg('run-msg', `run ${doc.run_id} started: ${spec}`, 'ok');
  });
  $('run-stop').addEventListener('click', () => command('/api/run/stop'));
  $('run-pause').addEventListener('click', () => command('/api/run/pause'));
  $('run-resume').addEventListener('click', () => command('/api/run/resume'));
  // A reset clears only the e-stops the operator has seen: those of the status on the page.
  $('reset').addEventListener('click', () => {
    const seq = S.status && Number.isInteger(S.status.estop_seq) ? S.status.estop_seq : null;
    return command('/api/reset', seq == null ? undefined : { estop_seq: seq });
  });

  $('estop').addEventListener('click', async () => {
    const mark = S.stateEvents;
    try {
      ctx.status.render(await api('POST', '/api/estop'), mark);
      setTimeout(ctx.status.load, 250);
      banner('E-STOP latched. Reset to clear it.', 'warn');
    } catch (e) {
      banner(`E-STOP REQUEST FAILED: ${errorText(e)}`);
    }
  });

  ctx.run = { command };
}
