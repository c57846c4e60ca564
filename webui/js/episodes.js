// Episodes: every recorded episode for labelers, supervisors and admins (a tutor's own for a
// tutor), newest first, with filters, the outcome next to the simulator's check, the file.

import {
  NewestLoad, api, errorText, formatDuration, hasRole, renderNav, requireUser,
} from './api.js';
import { outcomeBadge } from './outcome.js';
import { replayLink } from './replay/link.js';

const $ = (id) => document.getElementById(id);
const PAGE = 50;
let offset = 0;

function query() {
  const params = new URLSearchParams({ limit: String(PAGE), offset: String(offset) });
  for (const [key, value] of new FormData($('filters'))) {
    if (String(value).trim()) params.set(key, String(value).trim());
  }
  return params;
}

function fileCell(episode) {
  if (!episode.download_url) return document.createTextNode('—');
  const a = document.createElement('a');
  a.href = episode.download_url;
  a.textContent = episode.bytes ? `${(episode.bytes / 1e6).toFixed(1)} MB` : 'download';
  return a;
}

const loads = new NewestLoad();

async function refresh() {
  const current = loads.start();
  const page = await api(`/api/episodes?${query()}`);
  if (!current()) return; // a later page or filter was asked for meanwhile
  const body = $('episodes').tBodies[0];
  body.replaceChildren();
  for (const e of page.items) {
    const row = body.insertRow();
    row.dataset.episode = e.id;
    row.insertCell().textContent = new Date(e.started_at).toLocaleString();
    row.insertCell().textContent = e.task;
    row.insertCell().textContent = e.robot_id;
    // A name for supervisors and admins; labelers, who label blind, see a number.
    row.insertCell().textContent = e.tutor_id == null ? '—' : (e.tutor_name ?? `#${e.tutor_id}`);
    row.insertCell().textContent = formatDuration(e.duration_s);
    row.insertCell().append(outcomeBadge(e));
    row.insertCell().textContent = String(e.markers.filter((m) => m.source === 'tutor').length);
    row.insertCell().append(fileCell(e));
    row.insertCell().append(replayLink(e));
  }
  if (!page.items.length) {
    const cell = body.insertRow().insertCell();
    cell.colSpan = 9;
    cell.className = 'muted';
    cell.textContent = offset ? 'No older episodes.' : 'No episodes match.';
  }
  const last = Math.min(offset + page.items.length, page.total);
  $('episodes-total').textContent = page.total
    ? `${offset + 1}–${last} of ${page.total}` : '0 episodes';
  $('btn-prev').disabled = offset === 0;
  $('btn-next').disabled = offset + PAGE >= page.total;
  $('episodes-error').textContent = '';
}

function show() {
  refresh().catch((err) => { $('episodes-error').textContent = errorText(err); });
}

async function main() {
  const user = await requireUser();
  renderNav(user);
  if (!hasRole(user, 'labeler', 'supervisor')) $('episodes-title').textContent = 'My episodes';
  try {
    for (const task of await api('/api/tasks')) {
      const option = document.createElement('option');
      option.value = task.name;
      option.textContent = task.title || task.name;
      $('filters').elements.task.append(option);
    }
  } catch (err) {
    $('episodes-error').textContent = errorText(err);
  }
  $('filters').addEventListener('submit', (event) => {
    event.preventDefault();
    offset = 0;
    show();
  });
  $('btn-prev').addEventListener('click', () => { offset = Math.max(0, offset - PAGE); show(); });
  $('btn-next').addEventListener('click', () => { offset += PAGE; show(); });
  show();
}

main().catch((err) => { $('episodes-error').textContent = errorText(err); });
