// The supervisor's page: the deployed robots live, the open alerts by urgency, and taking a
// robot over to drive it with the teleop controls, then handing it back or ending its episode.
//
// Driving reuses the teleop page's control worker (`teleop-worker.js`: the tutor socket and
// the 50 Hz command loop) and its key forwarding (`devices.js`): a takeover gives the
// supervisor a teleop session, which the socket is told of like a tutor's assignment.

import { api, errorText, formatDuration, hasRole, renderNav, requireUser } from './api.js';
import { forwardKeys, readGamepad } from './devices.js';
import { KEY_ACTIONS, KEY_MAP } from './input.js';

const $ = (id) => document.getElementById(id);
const REFRESH_MS = 1000;
// The teleop episode keys (start, subtask, finish, discard) are the page's here: ending an
// episode of a policy robot is a hand-back, through the API.
const PAGE_KEYS = { KeyT: 'takeover', KeyB: 'resume', KeyY: 'success', KeyX: 'failure' };
const DRIVE_KEY_MAP = [
  ...KEY_MAP.filter(([keys]) => !['Enter', 'N', 'Y · X', 'Backspace'].includes(keys)),
  ['B', 'hand back: the policy drives on from here'],
  ['Y · X', 'end the episode: success · failure'],
];

const view = { robots: [], alerts: [], driving: null, status: null, busy: false };
let post = () => {}; // to the control worker, once it runs
window.supervise = view; // for the browser tests and for debugging in the console

function toast(text) {
  const box = $('toast');
  box.textContent = text;
  box.hidden = false;
  clearTimeout(toast.timer);
  toast.timer = setTimeout(() => { box.hidden = true; }, 3000);
}

function keyTable(rows) {
  const body = document.createElement('tbody');
  for (const [keys, meaning] of rows) {
    const row = body.insertRow();
    row.insertCell().textContent = keys;
    row.insertCell().textContent = meaning;
  }
  return body;
}

function label(text) { return String(text || '').replaceAll('_', ' '); }

function tile(robot) {
  const el = document.createElement('button');
  el.className = 'tile';
  el.dataset.robot = robot.robot_id;
  el.classList.toggle('alerted', Boolean(robot.alert));
  el.classList.toggle('mine', view.driving === robot.robot_id);
  const top = document.createElement('span');
  top.className = 'top';
  const name = document.createElement('span');
  name.textContent = robot.robot_id;
  const state = document.createElement('span');
  const shown = robot.taken_over_by ? 'taken over' : robot.state;
  state.className = `badge ${robot.taken_over_by ? 'clutch' : robot.state}`;
  state.textContent = shown;
  top.append(name, state);
  const task = document.createElement('span');
  task.textContent = label(robot.task);
  const progress = document.createElement('progress');
  progress.max = robot.subtasks_total || 1;
  progress.value = robot.subtasks_done || 0;
  const meta = document.createElement('span');
  meta.className = 'meta';
  const subtasks = robot.subtasks_total ? `${robot.subtasks_done}/${robot.subtasks_total} subtasks` : '—';
  const time = robot.episode_t_s == null ? '—' : formatDuration(robot.episode_t_s);
  meta.textContent = `${subtasks} · ${time} · policy ${robot.policy_id.slice(0, 8)}`;
  el.append(top, task, progress, meta);
  if (robot.alert) {
    const reason = document.createElement('span');
    reason.className = 'alert-reason';
    reason.textContent = label(robot.alert.reason);
    el.append(reason);
  }
  el.title = robot.taken_over_by ? 'a supervisor drives it' : 'click to take over';
  el.addEventListener('click', () => takeOver(robot.robot_id, robot.alert ? robot.alert.id : null));
  return el;
}

function renderRobots() {
  const robots = view.robots;
  $('tiles').replaceChildren(...robots.map(tile));
  $('tiles-empty').hidden = robots.length > 0;
  const alerted = robots.filter((r) => r.alert).length;
  $('summary').textContent = `${robots.length} deployed · ${alerted} need help`;
}

function renderAlerts() {
  const items = view.alerts.map((alert) => {
    const li = document.createElement('li');
    li.dataset.alert = String(alert.id);
    const what = document.createElement('span');
    const urgency = document.createElement('span');
    urgency.className = 'urgency';
    urgency.textContent = `${Math.round(alert.urgency * 100)}`;
    urgency.title = 'urgency (0 to 100)';
    what.append(urgency, ` ${alert.robot_id} · ${label(alert.reason)}`);
    const take = document.createElement('button');
    take.textContent = 'Take over';
    take.addEventListener('click', () => takeOver(alert.robot_id, alert.id));
    li.append(what, take);
    return li;
  });
  $('alerts').replaceChildren(...items);
  $('alerts-empty').hidden = items.length > 0;
  $('alerts-count').textContent = items.length ? `${items.length} open` : '';
}

async function refresh() {
  const [robots, alerts] = await Promise.all([
    api('/api/supervision/robots'), api('/api/alerts?open=true'),
  ]);
  view.robots = robots.items;
  view.alerts = alerts.items;
  renderRobots();
  renderAlerts();
  $('error').textContent = '';
}

async function takeOver(robotId, alarmId) {
  if (view.busy || view.driving) {
    if (view.driving && view.driving !== robotId) toast(`hand ${view.driving} back first`);
    return;
  }
  view.busy = true;
  try {
    const body = alarmId ? { alarm_id: alarmId } : {};
    await api(`/api/robots/${encodeURIComponent(robotId)}/takeover`, { method: 'POST', body });
    showDrive(robotId);
  } catch (err) {
    toast(errorText(err));
  } finally {
    view.busy = false;
  }
  refresh().catch(() => null);
}

async function handBack(action, outcome) {
  const robotId = view.driving;
  if (!robotId || view.busy) return;
  view.busy = true;
  try {
    const body = action === 'end' ? { action, outcome } : { action };
    await api(`/api/robots/${encodeURIComponent(robotId)}/handback`, { method: 'POST', body });
    hideDrive();
    toast(action === 'end' ? `episode ended: ${outcome}` : `${robotId} is back with its policy`);
  } catch (err) {
    toast(errorText(err));
  } finally {
    view.busy = false;
  }
  refresh().catch(() => null);
}

function showDrive(robotId) {
  view.driving = robotId;
  $('drive').hidden = false;
  $('drive-robot').textContent = robotId;
  const frame = $('viewer');
  if (frame.dataset.robot === robotId) return;
  frame.dataset.robot = robotId;
  api(`/api/viewer/${encodeURIComponent(robotId)}`).then((access) => {
    if (view.driving !== robotId) return;
    frame.src = access.client_path;
    if (!access.viewer_online) toast('no 3D viewer is running for this robot');
  }).catch(() => null);
}

function hideDrive() {
  view.driving = null;
  post({ type: 'blur' }); // no key stays held for the next takeover
  $('drive').hidden = true;
  const frame = $('viewer');
  frame.removeAttribute('src');
  delete frame.dataset.robot;
}

function renderStatus(status) {
  view.status = status;
  const s = status.state;
  $('drive-state').textContent = s ? s.state : '—';
  $('drive-state').className = `badge ${s ? s.state : ''}`;
  $('latency').textContent = status.latencyMs === null ? '—' : `${Math.round(status.latencyMs)} ms`;
  $('sent').textContent = String(status.sent);
}

function onPageKey(event) {
  const name = PAGE_KEYS[event.code];
  if (!name || event.ctrlKey || event.metaKey || event.altKey || event.repeat) return;
  if (event.target && ['INPUT', 'TEXTAREA', 'SELECT'].includes(event.target.tagName)) return;
  event.preventDefault();
  if (name === 'takeover' && !view.driving && view.alerts.length) {
    takeOver(view.alerts[0].robot_id, view.alerts[0].id);
  } else if (name === 'resume') {
    handBack('resume');
  } else if (name === 'success' || name === 'failure') {
    handBack('end', name);
  }
}

async function main() {
  const user = await requireUser();
  renderNav(user);
  $('keymap').append(keyTable(DRIVE_KEY_MAP));
  if (!hasRole(user, 'supervisor')) {
    $('error').textContent = 'Supervising needs the supervisor role.';
    return;
  }
  const worker = new Worker('/static/js/teleop-worker.js', { type: 'module' });
  post = (message) => worker.postMessage(message);
  // Driving keys go to the worker; the episode keys are the page's (PAGE_KEYS).
  const drive = (message) => {
    if (message.type === 'key' && (message.code in KEY_ACTIONS || message.code in PAGE_KEYS)) return;
    if (view.driving || message.type !== 'key') post(message);
  };
  worker.onmessage = ({ data }) => {
    if (data.type === 'status') renderStatus(data);
    else if (data.type === 'server') {
      const m = data.message;
      if (m.type === 'assigned') showDrive(m.robot_id);
      else if (m.type === 'released' && view.driving) hideDrive();
      else if (m.type === 'error') toast(m.message);
    }
  };
  window.addEventListener('keydown', onPageKey, true);
  forwardKeys(window, drive);
  $('viewer').addEventListener('load', (event) => {
    const inner = event.target.contentWindow;
    if (inner && inner.location.pathname.startsWith('/viewer/')) {
      forwardKeys(inner, drive);
      inner.addEventListener('keydown', onPageKey, true);
    }
  });
  $('btn-resume').addEventListener('click', () => handBack('resume'));
  $('btn-end-success').addEventListener('click', () => handBack('end', 'success'));
  $('btn-end-failure').addEventListener('click', () => handBack('end', 'failure'));
  setInterval(() => {
    const snapshot = readGamepad();
    if (snapshot || view.gamepadSeen) drive({ type: 'gamepad', snapshot });
    view.gamepadSeen = Boolean(snapshot);
  }, 20);
  try {
    await refresh();
  } catch (err) {
    $('error').textContent = errorText(err);
  }
  setInterval(() => refresh().catch((err) => { $('error').textContent = errorText(err); }), REFRESH_MS);
}

main();
