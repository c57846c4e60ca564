// Tutor home: join or leave the queue, see the robot you got, list your episodes.

import { api, formatDuration, hasRole, renderNav, requireUser } from './api.js';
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

function showRobot(assigned) {
  $('robot-none').hidden = Boolean(assigned);
  $('robot-assigned').hidden = !assigned;
  if (!assigned) return;
  $('robot-name').textContent = assigned.robot_id;
  $('robot-task').textContent = assigned.task || '';
  $('robot-instructions').textContent = assigned.instructions || '';
}

function outcomeCell(episode) {
  const span = document.createElement('span');
  const label = episode.outcome || episode.status;
  span.className = `badge ${label}`;
  span.textContent = label;
  return span;
}

async function refreshEpisodes() {
  const page = await api('/api/episodes?limit=20');
  const body = $('episodes').tBodies[0];
  body.replaceChildren();
  for (const e of page.items) {
    const row = body.insertRow();
    row.dataset.episode = e.id;
    row.insertCell().textContent = new Date(e.started_at).toLocaleString();
    row.insertCell().textContent = e.task;
    row.insertCell().textContent = e.robot_id;
    row.insertCell().textContent = formatDuration(e.duration_s);
    row.insertCell().append(outcomeCell(e));
    row.insertCell().textContent = String(e.markers.filter((m) => m.source === 'tutor').length);
  }
  if (!page.items.length) {
    const cell = body.insertRow().insertCell();
    cell.colSpan = 6;
    cell.className = 'muted';
    cell.textContent = 'No episodes yet.';
  }
  $('episodes-total').textContent = `${page.total} in all`;
}

async function main() {
  const user = await requireUser();
  renderNav(user);
  if (!hasRole(user, 'tutor')) {
    $('queue-status').textContent = 'The queue is for tutors.';
    $('join-form').hidden = true;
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
    .on('assigned', (m) => { showRobot(m); showQueue({ status: 'assigned' }); })
    .on('released', () => { showRobot(null); showQueue({ status: 'none' }); })
    .on('episode', (m) => { if (m.status === 'finished') refreshEpisodes(); })
    .on('error', (m) => { $('queue-error').textContent = m.message; })
    .connect();
  // REST for the changes (they work before the socket is up); the socket brings the news.
  const change = async (path, body) => {
    $('queue-error').textContent = '';
    try {
      const status = await api(path, { method: 'POST', body });
      showQueue(status);
      if (status.session) showRobot({ robot_id: status.session.robot_id, task: status.session.task });
      if (status.status === 'left') showRobot(null);
    } catch (err) {
      $('queue-error').textContent = err.message;
    }
  };
  $('join-form').addEventListener('submit', (event) => {
    event.preventDefault();
    const task = $('task-select').value;
    change('/api/queue/join', { tasks: task ? [task] : [] });
  });
  $('btn-leave').addEventListener('click', () => change('/api/queue/leave'));
  await refreshEpisodes();
  setInterval(() => refreshEpisodes().catch(() => null), 10000);
}

main();
