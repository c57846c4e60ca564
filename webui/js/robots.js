// The fleet for supervisors: every robot, its state, and a link to its read-only 3D view.

import { api, renderNav, requireUser } from './api.js';
import { renderFault } from './faults.js';

const $ = (id) => document.getElementById(id);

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
    row.insertCell().append(state);
    row.insertCell().textContent = robot.task || '—';
    row.insertCell().textContent = String(robot.shard);
    renderFault(row.insertCell(), robot.last_fault);
    const link = document.createElement('a');
    link.href = `/robots/${encodeURIComponent(robot.id)}`;
    link.textContent = 'View in 3D';
    row.insertCell().append(link);
  }
}

async function main() {
  renderNav(await requireUser());
  try {
    await refresh();
    setInterval(() => refresh().catch(() => null), 3000);
  } catch (err) {
    $('robots-error').textContent = err.message;
  }
}

main();
