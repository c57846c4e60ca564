// Tutor home: join or leave the queue, see the robot you got, list your episodes.

import {
  api, destinations, errorText, formatDuration, hasRole, renderNav, requireUser,
} from './api.js';
import { outcomeBadge } from './outcome.js';
import { replayLink } from './replay/link.js';
import { TutorSocket } from './socket.js';

const $ = (id) => document.getElementById(id);

function showQueue(status) {
  const text = {
    waiting: () => `Waiting: position ${status.position}`
      + (status.estimated_wait_s != null ? `, about ${formatDuration(status.estimated_wait_s)}` : ''),
    assigned: () => 'A robot is yours.',
    left: () => 'Not in the queue.',
    expired: () => 'Your place expired; join again.',
    none: () => 'Not in the queue.',
  }[status.status];
  $('queue-status').textContent = text ? text() : status.status;
  $('queue-status').dataset.status = status.status;
  $('btn-leave').disabled = !['waiting', 'assigned'].includes(status.status);
  $('btn-join').disabled = ['waiting', 'assigned'].includes(status.status);
}

// Something the tutor must read, that stays until they act (join again).
function showNotice(text) {
  $('queue-notice').textContent = text || '';
  $('queue-notice').hidden = !text;
}

function showRobot(assigned) {
  $('robot-none').hidden = Boolean(assigned);
  $('robot-assigned').hidden = !assigned;
  if (!assigned) return;
  $('robot-name').textContent = assigned.robot_id;
  $('robot-task').textContent = assigned.task || '';
  $('robot-instructions').textContent = assigned.instructions || '';
}

async function refreshEpisodes(user) {
  // My episodes are mine, even for staff (who see everyone's on the Episodes page).
  const page = await api(`/api/episodes?limit=20&tutor_id=${user.id}`);
  const body = $('episodes').tBodies[0];
  body.replaceChildren();
  for (const e of page.items) {
    const row = body.insertRow();
    row.dataset.episode = e.id;
    row.insertCell().textContent = new Date(e.started_at).toLocaleString();
    row.insertCell().textContent = e.task;
    row.insertCell().textContent = e.robot_id;
    row.insertCell().textContent = formatDuration(e.duration_s);
    row.insertCell().append(outcomeBadge(e));
    row.insertCell().textContent = String(e.markers.filter((m) => m.source === 'tutor').length);
    row.insertCell().append(replayLink(e));
  }
  if (!page.items.length) {
    const cell = body.insertRow().insertCell();
    cell.colSpan = 7;
    cell.className = 'muted';
    cell.textContent = 'No episodes yet.';
  }
  $('episodes-total').textContent = `${page.total} in all`;
  $('episodes-error').textContent = '';
}

function showNotTutor(user) {
  for (const id of ['queue-card', 'robot-card', 'episodes-card']) $(id).hidden = true;
  $('not-tutor-links').replaceChildren(...destinations(user).map(([href, , text]) => {
    const li = document.createElement('li');
    const a = document.createElement('a');
    a.href = href;
    a.textContent = text;
    li.append(a);
    return li;
  }));
  if (!$('not-tutor-links').children.length) {
    const li = document.createElement('li');
    li.textContent = 'Nothing yet: your account has no role.';
    $('not-tutor-links').append(li);
  }
  $('not-tutor').hidden = false;
}

async function main() {
  const user = await requireUser();
  renderNav(user);
  if (!hasRole(user, 'tutor')) {
    showNotTutor(user);
    return;
  }
  const tasks = await api('/api/tasks');
  for (const task of tasks) {
    const option = document.createElement('option');
    option.value = task.name;
    option.textContent = task.title || task.name;
    $('task-select').append(option);
  }
  const status = await api('/api/queue/me');
  showQueue(status);
  if (status.session) showRobot({ robot_id: status.session.robot_id, task: status.session.task });
  const socket = new TutorSocket();
  socket
    .on('queue', showQueue)
    .on('assigned', (m) => { showNotice(''); showRobot(m); showQueue({ status: 'assigned' }); })
    .on('released', (m) => {
      showRobot(null);
      showQueue({ status: 'none' });
      if (m.message) showNotice(m.message);
      refreshEpisodes(user).catch(() => null);
    })
    .on('episode', (m) => { if (m.status === 'finished') refreshEpisodes(user).catch(() => null); })
    .on('error', (m) => { $('queue-error').textContent = m.message; })
    .connect();
  // REST for the changes (they work before the socket is up); the socket brings the news.
  const change = async (path, body) => {
    $('queue-error').textContent = '';
    try {
      const status = await api(path, { method: 'POST', body });
      showNotice('');
      showQueue(status);
      if (status.session) showRobot({ robot_id: status.session.robot_id, task: status.session.task });
      if (status.status === 'left') showRobot(null);
    } catch (err) {
      $('queue-error').textContent = errorText(err);
    }
  };
  $('join-form').addEventListener('submit', (event) => {
    event.preventDefault();
    const task = $('task-select').value;
    change('/api/queue/join', { tasks: task ? [task] : [] });
  });
  $('btn-leave').addEventListener('click', () => change('/api/queue/leave'));
  const refresh = () => refreshEpisodes(user).catch((err) => {
    $('episodes-error').textContent = errorText(err);
  });
  await refresh();
  setInterval(refresh, 10000);
}

main().catch((err) => { $('queue-error').textContent = errorText(err); });
