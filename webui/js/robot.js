// A read-only 3D view of one robot for supervisors and admins (/robots/{id}).

import { api, renderNav, requireUser } from './api.js';
import { renderFault } from './faults.js';

const $ = (id) => document.getElementById(id);
const robotId = decodeURIComponent(location.pathname.split('/').filter(Boolean).pop());

async function refresh() {
  const robot = await api(`/api/robots/${encodeURIComponent(robotId)}`);
  $('robot-state').textContent = robot.state;
  $('robot-task').textContent = robot.task || '—';
  $('robot-shard').textContent = String(robot.shard);
  $('robot-heartbeat').textContent = robot.heartbeat_age_s == null ? '—'
    : `${robot.heartbeat_age_s.toFixed(1)} s ago`;
  renderFault($('robot-fault'), robot.last_fault);
  $('robot-error').textContent = '';
}

// The facts refresh whether or not a 3D view is available.
function refreshFacts() {
  refresh().catch((err) => { $('robot-error').textContent = err.message; });
}

async function main() {
  renderNav(await requireUser());
  $('robot-id').textContent = robotId;
  document.title = `${robotId} · dfactory`;
  refreshFacts();
  setInterval(refreshFacts, 2000);
  try {
    const access = await api(`/api/viewer/${encodeURIComponent(robotId)}`);
    $('viewer').src = access.client_path;
  } catch (err) {
    $('no-view').hidden = false;
    $('no-view-text').textContent = err.message;
  }
}

main();
