// The teleop page: the assigned robot's 3D view, status, buttons and the key map.
//
// The control loop and the tutor socket run in a worker (`teleop-worker.js`); this thread
// draws, forwards keyboard and gamepad input to it and renders its status snapshots.

import { api, errorText, formatDuration, hasRole, renderNav, requireUser } from './api.js';
import { forwardKeys, readGamepad } from './devices.js';
import { GAMEPAD_MAP, KEY_MAP } from './input.js';

const $ = (id) => document.getElementById(id);

function toast(text) {
  const box = $('toast');
  box.textContent = text;
  box.hidden = false;
  clearTimeout(toast.timer);
  toast.timer = setTimeout(() => { box.hidden = true; }, 2500);
}

function keyTable(rows) {
  const body = document.createElement('tbody');
  for (const [keys, meaning] of rows) {
    const row = body.insertRow();
    const cell = row.insertCell();
    keys.split(' · ').forEach((part, i) => {
      if (i) cell.append(' · ');
      const kbd = document.createElement('kbd');
      kbd.textContent = part;
      cell.append(kbd);
    });
    row.insertCell().textContent = meaning;
  }
  return body;
}

// `notice`: what happened to the last robot, shown until the next assignment.
function showNoRobot(text, notice = null) {
  $('no-robot').hidden = false;
  $('no-robot-text').textContent = text;
  if (notice !== null) {
    $('no-robot-notice').textContent = notice;
    $('no-robot-notice').hidden = !notice;
  }
  $('robot-id').textContent = '—';
  $('task-title').textContent = 'No robot assigned';
  $('view-mode').textContent = '';
  $('instructions').textContent = '';
  $('subtasks').replaceChildren();
  const frame = $('viewer');
  frame.removeAttribute('src');
  delete frame.dataset.robot;
}

async function showAssignment(message) {
  const access = await api(`/api/viewer/${encodeURIComponent(message.robot_id)}`);
  $('no-robot').hidden = true;
  $('no-robot-notice').hidden = true;
  $('robot-id').textContent = message.robot_id;
  $('task-title').textContent = (message.task || 'task').replaceAll('_', ' ');
  $('instructions').textContent = message.instructions || '';
  $('view-mode').textContent = access.mode === 'drive' ? 'you drive' : 'read-only';
  $('subtasks').replaceChildren(...(message.subtasks || []).map((name) => {
    const li = document.createElement('li');
    li.textContent = name.replaceAll('_', ' ');
    return li;
  }));
  const frame = $('viewer');
  if (frame.dataset.robot !== message.robot_id) {
    frame.dataset.robot = message.robot_id;
    frame.src = access.client_path;
  }
  if (!access.viewer_online) toast('no 3D viewer is running for this robot');
}

function render(status) {
  const s = status.state;
  const hud = $('hud-state');
  hud.textContent = s ? (status.recording ? 'recording' : s.state) : 'no robot';
  hud.className = `badge ${status.recording ? 'rec' : ''}`;
  $('latency').textContent = status.latencyMs === null ? '—' : `${Math.round(status.latencyMs)} ms`;
  $('rate').textContent = status.stateRateHz === null ? '—' : status.stateRateHz.toFixed(0);
  $('hud-hold').hidden = !status.holding;
  $('hud-clutch').hidden = !status.clutch;
  $('hud-clamp').hidden = !(s && s.clamped && s.clamped.some(Boolean));
  $('btn-start').disabled = !(s && s.state === 'idle' && !s.episode_id) || Boolean(status.pending);
  showBusy(status.robotId ? BUSY_TEXT[status.pending] : undefined);
  for (const id of ['btn-subtask', 'btn-success', 'btn-failure', 'btn-discard']) {
    $(id).disabled = !status.recording;
  }
  $('btn-release').disabled = !status.robotId;
  ['left', 'right'].forEach((side, arm) => {
    $(`gripper-${side}`).textContent = s
      ? `${status.gripperCommand[arm] > 0.5 ? 'open' : 'closed'} (${Math.round(s.gripper[arm] * 100)}%)`
      : '—';
  });
  if (s) {
    [...$('subtasks').children].forEach((li, i) => {
      li.classList.toggle('done', Boolean(s.subtasks_done && s.subtasks_done[i]));
      li.classList.toggle('marked', i < status.marks);
    });
  }
  $('src-keyboard').textContent = status.keys ? 'active' : 'ready';
  $('src-gamepad').textContent = status.gamepad ? status.gamepad.slice(0, 28) : 'none';
  $('src-gizmo').textContent = status.dragging ? 'dragging' : 'ready';
  $('sent').textContent = String(status.sent);
  $('conn').textContent = status.socketOpen ? 'connected' : 'reconnecting…';
}

// What the robot is doing while it cannot be driven, by the controller's `pending`.
const BUSY_TEXT = {
  start: 'Resetting the workcell for a new episode…',
  finish: 'Saving the episode and resetting…',
  reset: 'Resetting…',
};

// The busy banner stays up at least this long, so a quick reset reads as one, not a flicker.
const BUSY_MIN_MS = 600;
let busySince = 0;

function showBusy(text) {
  const banner = $('busy');
  if (text) {
    if (banner.hidden) busySince = performance.now();
    $('busy-text').textContent = text;
    banner.hidden = false;
  } else if (!banner.hidden && performance.now() - busySince >= BUSY_MIN_MS) {
    banner.hidden = true;
  }
}

// While the socket is gone the robot is kept for the grace period, then released: count it
// down so the tutor knows how long they have (the server has the last word on reconnect).
class OfflineCountdown {
  constructor() { this.timer = null; this.since = 0; this.graceS = null; }

  start(graceS) {
    if (this.timer !== null) return;
    this.graceS = graceS;
    this.since = Date.now();
    this.render();
    this.timer = setInterval(() => this.render(), 250);
    $('offline').hidden = false;
  }

  stop() {
    clearInterval(this.timer);
    this.timer = null;
    $('offline').hidden = true;
  }

  render() {
    const text = $('offline-text');
    if (this.graceS == null) {
      text.textContent = 'Connection lost: reconnecting…';
      return;
    }
    const left = Math.ceil(this.graceS - (Date.now() - this.since) / 1000);
    text.textContent = left > 0
      ? `Connection lost: reconnecting… your robot is kept for ${left} s more.`
      : `Connection lost for more than ${this.graceS} s: the episode ends as a failure `
        + 'and the robot goes back to the fleet.';
  }
}

async function main() {
  const user = await requireUser();
  renderNav(user);
  $('keymap').append(keyTable(KEY_MAP));
  $('padmap').append(keyTable(GAMEPAD_MAP));
  if (!hasRole(user, 'tutor')) {
    showNoRobot('Teleoperation needs the tutor role. Supervisors watch robots from Robots.');
    return;
  }
  showNoRobot('No robot assigned yet: join the queue on Tutor home.');
  const worker = new Worker('/static/js/teleop-worker.js', { type: 'module' });
  const post = (message) => worker.postMessage(message);
  // What the page knows, for the browser tests and for debugging in the console.
  const teleop = { robotId: null, recording: false, state: null, latency: null, status: null };
  teleop.send = (message) => post({ type: 'send', message });
  window.teleop = teleop;
  const offline = new OfflineCountdown();
  let graceS = null;

  worker.onmessage = ({ data }) => {
    if (data.type === 'status') {
      Object.assign(teleop, {
        status: data, robotId: data.robotId, recording: data.recording, state: data.state,
        latency: data.latencyMs,
      });
      render(data);
    } else if (data.type === 'toast') {
      toast(data.text);
    } else if (data.type === 'confirm') {
      post({ type: 'blur' }); // the dialog takes the keys: none stays held
      if (window.confirm(data.text)) post({ type: 'action', name: data.name, confirmed: true });
    } else if (data.type === 'socket') {
      teleop.socketOpen = data.open;
      if (data.open) offline.stop();
      else if (teleop.robotId) offline.start(graceS);
    } else if (data.type === 'server') {
      const m = data.message;
      if (m.type === 'assigned') {
        graceS = m.grace_s ?? graceS;
        showAssignment(m).catch((err) => toast(errorText(err)));
      } else if (m.type === 'released') {
        offline.stop();
        showNoRobot('No robot assigned: join the queue on Tutor home.',
          m.message || `The robot was released (${m.reason}).`);
      } else if (m.type === 'queue' && m.status === 'waiting') {
        const wait = m.estimated_wait_s != null ? `, about ${formatDuration(m.estimated_wait_s)}` : '';
        showNoRobot(`In the queue: position ${m.position}${wait}.`);
      } else if (m.type === 'episode') {
        toast(m.status === 'started' ? 'episode started: drive!'
          : m.status === 'recovered' ? 'the robot restarted: what was recorded is kept as a recovered episode'
            : `episode finished: ${m.outcome || 'done'}`);
      } else if (m.type === 'error') toast(m.message);
    }
  };

  forwardKeys(window, post);
  $('viewer').addEventListener('load', (event) => {
    // Same origin: keys typed while the 3D view has the focus still reach the controller.
    const inner = event.target.contentWindow;
    if (inner && inner.location.pathname.startsWith('/viewer/')) forwardKeys(inner, post);
  });
  for (const [id, name] of [
    ['btn-start', 'start'], ['btn-subtask', 'subtask'], ['btn-success', 'success'],
    ['btn-failure', 'failure'], ['btn-discard', 'discard'],
  ]) {
    $(id).addEventListener('click', () => post({ type: 'action', name }));
  }
  $('btn-release').addEventListener('click', () => {
    teleop.send({ type: 'release' });
    setTimeout(() => location.assign('/tutor'), 300);
  });
  const pollGamepad = () => {
    const snapshot = readGamepad();
    if (snapshot || teleop.gamepadSeen) post({ type: 'gamepad', snapshot });
    teleop.gamepadSeen = Boolean(snapshot);
  };
  setInterval(pollGamepad, 20);
}

main();
