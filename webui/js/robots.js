// The fleet for supervisors: every robot, its state, and a link to its read-only 3D view;
// admins also switch maintenance and choose each robot's tasks (robots-admin.js).

import { api, hasRole, renderNav, requireUser } from './api.js';
import { renderFault } from './faults.js';
import { RobotSettings } from './robots-admin.js';

const $ = (id) => document.getElementById(id);
let settings = null; // admins only

async function refresh() {
  const fleet = await api('/api/robots');
  $('online').textContent = `${fleet.online} of ${fleet.total} online`;
  const body = $('robots').tBodies[0];
  body.replaceChildren();
  for (const robot of fleet.items) {
    const row = body.insertRow();
    row.insertCell().textContent = robot.id;
    const state = document.createElement('span');
    state.className = `badge ${robot.state}`;
    state.textContent = robot.state;
    const stateCell = row.insertCell();
    stateCell.append(state);
    if (robot.maintenance) {
      const badge = document.createElement('span');
      badge.className = 'badge maintenance';
      badge.textContent = 'maintenance';
      stateCell.append(' ', badge);
    }
    row.insertCell().textContent = robot.task || '—';
    row.insertCell().textContent = String(robot.shard);
    renderFault(row.insertCell(), robot.last_fault);
    const link = document.createElement('a');
    link.href = `/robots/${encodeURIComponent(robot.id)}`;
    link.textContent = 'View in 3D';
    row.insertCell().append(link);
    row.dataset.robot = robot.id;
    settings?.addCells(row, robot);
  }
}

async function main() {
  const user = await requireUser();
  renderNav(user);
  if (hasRole(user, 'admin')) {
    settings = new RobotSettings(refresh);
    for (const th of document.querySelectorAll('#robots th.admin-only')) th.hidden = false;
  }
  try {
    await refresh();
    setInterval(() => refresh().catch(() => null), 3000);
  } catch (err) {
    $('robots-error').textContent = err.message;
  }
}

main();
