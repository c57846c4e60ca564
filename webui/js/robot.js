// A read-only 3D view of one robot for supervisors and admins (/robots/{id}).

import { api, renderNav, requireUser } from './api.js';

const $ = (id) => document.getElementById(id);
const robotId = decodeURIComponent(location.pathname.split('/').filter(Boolean).pop());

async function refresh() {
  const robot = await api(`/api/robots/${encodeURIComponent(robotId)}`);
  $('robot-state').textContent = robot.state;
  $('robot-task').textContent = robot.task || '—';
  $('robot-shard').textContent = String(robot.shard);
  $('robot-heartbeat').textContent = robot.heartbeat_age_s == null ? '—'
    : `${robot.heartbeat_age_s.toFixed(1)} s ago`;
}

async function main() {
  renderNav(await requireUser());
  $('robot-id').textContent = robotId;
  document.title = `${robotId} · dfactory`;
  try {
    const access = await api(`/api/viewer/${encodeURIComponent(robotId)}`);
    $('viewer').src = access.client_path;
    await refresh();
    setInterval(() => refresh().catch(() => null), 2000);
  } catch (err) {
    $('no-view').hidden = false;
    $('no-view-text').textContent = err.message;
  }
}

main();
