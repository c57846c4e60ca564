// The labeler's home (/label): per task and label kind the backlog and my progress, a
// "Start" per queue that opens its next item, my stats and my recent labels.
//
// Keys: ↑/↓ (or 1–9) pick a queue, Enter starts it; on load the first queue with anything
// left for me is picked, so Enter alone starts labeling.

import {
  api, destinations, errorText, formatDuration, hasRole, renderNav, requireUser,
} from '../api.js';
import {
  EPISODE_KINDS, KINDS, answerText, episodeUrl, keepKeysOnPage, nextItemUrl,
} from './common.js';

const $ = (id) => document.getElementById(id);
const RECENT = 10;
let rows = [];
let selected = -1;

function startOfToday() {
  const d = new Date();
  d.setHours(0, 0, 0, 0);
  return d.toISOString();
}

function notice(text) {
  $('queue-notice').textContent = text || '';
  $('queue-notice').hidden = !text;
}

function bar(done, total) {
  const outer = document.createElement('div');
  outer.className = 'label-bar';
  const fill = document.createElement('span');
  fill.className = 'label-bar-fill';
  fill.style.width = `${total ? (100 * done) / total : 0}%`;
  outer.append(fill);
  const text = document.createElement('span');
  text.className = 'label-bar-text';
  text.textContent = `${done} / ${total}`;
  const cell = document.createElement('div');
  cell.className = 'label-progress';
  cell.append(outer, text);
  return cell;
}

function small(text) {
  const span = document.createElement('span');
  span.className = 'muted small';
  span.textContent = text;
  return span;
}

function startable(entry) {
  return entry.target > 0 && entry.available > 0;
}

// Tasks with no labelable episode get one line under the table, not five empty rows.
function renderQueue(all) {
  const body = $('queue').tBodies[0];
  body.replaceChildren();
  const items = all.filter((entry) => entry.episodes > 0);
  const idle = [...new Set(all.filter((entry) => entry.episodes === 0).map((e) => e.task))];
  $('queue-idle').textContent = idle.length
    ? `No episodes to label yet in ${idle.join(', ')}.` : '';
  rows = items;
  items.forEach((entry, i) => {
    const row = body.insertRow();
    const firstOfTask = i === 0 || items[i - 1].task !== entry.task;
    row.dataset.task = entry.task;
    row.dataset.kind = entry.kind;
    row.dataset.index = String(i);
    if (firstOfTask) row.classList.add('task-start');
    row.insertCell().append(small(i < 9 ? String(i + 1) : ''));
    const task = row.insertCell();
    task.textContent = firstOfTask ? entry.task : '';
    task.className = 'task-name';
    row.insertCell().textContent = KINDS[entry.kind] || entry.kind;
    row.insertCell().append(bar(entry.episodes - entry.backlog, entry.episodes));
    const backlog = row.insertCell();
    backlog.className = 'num';
    backlog.append(String(entry.backlog), ' ', small(`${entry.available} for you`));
    const target = row.insertCell();
    target.className = 'num';
    target.textContent = entry.target === 0 ? 'off' : String(entry.target);
    target.title = entry.kind === 'comparison'
      ? 'comparisons each episode should take part in' : 'labels each episode should get';
    const today = row.insertCell();
    today.className = 'num';
    today.dataset.today = String(entry.done_by_me_since ?? 0);
    today.append(String(entry.done_by_me_since ?? 0), ' ', small(`${entry.done_by_me} in all`));
    const start = document.createElement('button');
    start.type = 'button';
    start.className = 'start';
    start.textContent = 'Start';
    start.disabled = !startable(entry);
    start.addEventListener('click', () => startQueue(i));
    row.insertCell().append(start);
    row.addEventListener('click', (event) => { if (event.target !== start) select(i); });
  });
  if (!items.length) {
    const cell = body.insertRow().insertCell();
    cell.colSpan = 8;
    cell.className = 'muted';
    cell.textContent = 'Nothing recorded yet: episodes appear here once tutors finish them.';
  }
}

function select(i) {
  if (!rows.length) return;
  selected = Math.max(0, Math.min(rows.length - 1, i));
  for (const row of $('queue').tBodies[0].rows) {
    const on = row.dataset.index === String(selected);
    row.classList.toggle('selected', on);
    row.setAttribute('aria-selected', String(on));
    const start = row.querySelector('button.start');
    if (!start) continue;
    start.replaceChildren('Start');
    if (on) start.append(Object.assign(document.createElement('kbd'), { textContent: 'Enter' }));
  }
}

async function startQueue(i) {
  const entry = rows[i];
  if (!entry) return;
  select(i);
  if (!startable(entry)) {
    notice(entry.target === 0
      ? `${KINDS[entry.kind]} labels are turned off for ${entry.task}.`
      : `Nothing left for you to label in ${entry.task} · ${KINDS[entry.kind]}.`);
    return;
  }
  try {
    const url = await nextItemUrl(entry.task, entry.kind);
    if (url) {
      location.assign(url);
      return;
    }
    notice(`Nothing left for you to label in ${entry.task} · ${KINDS[entry.kind]}.`);
    await refreshQueue();
  } catch (err) {
    $('queue-error').textContent = errorText(err);
  }
}

async function refreshQueue() {
  const keep = rows[selected];
  const queue = await api(`/api/label/queue?since=${encodeURIComponent(startOfToday())}`);
  renderQueue(queue.items);
  const same = keep ? rows.findIndex((e) => e.task === keep.task && e.kind === keep.kind) : -1;
  const first = rows.findIndex(startable);
  select(same >= 0 && startable(rows[same]) ? same : Math.max(0, first));
}

function kindValues(values, counts) {
  const parts = Object.entries(values)
    .filter(([, v]) => v !== null && v !== undefined)
    .map(([kind, v]) => `${KINDS[kind]} ${v.toFixed(2)}${counts ? ` (${counts[kind]})` : ''}`);
  return parts.length ? parts.join(' · ') : null;
}

async function refreshStats(user) {
  const stats = await api('/api/labelers/stats');
  const me = stats.labelers.find((row) => row.labeler_id === user.id);
  if (!me) {
    $('stat-labels').textContent = 'none yet';
    return;
  }
  const total = Object.values(me.labels).reduce((a, b) => a + b, 0);
  const byKind = Object.entries(me.labels).filter(([, n]) => n)
    .map(([kind, n]) => `${KINDS[kind]} ${n}`).join(' · ');
  $('stat-labels').textContent = total ? `${total} (${byKind})` : 'none yet';
  $('stat-rate').textContent = me.labels_per_hour == null ? '—' : me.labels_per_hour.toFixed(1);
  $('stat-median').textContent = me.median_seconds_per_label == null
    ? '—' : `${me.median_seconds_per_label.toFixed(1)} s`;
  $('stat-gold').textContent = kindValues(me.gold_agreement, me.gold_items) || 'no gold episode labeled yet';
  $('stat-peer').textContent = kindValues(me.peer_agreement) || '—';
}

function itemCell(label) {
  if (label.kind === 'comparison') return document.createTextNode(`a pair in ${label.task}`);
  const a = document.createElement('a');
  a.href = episodeUrl(label.episode_id, label.kind);
  a.textContent = `episode ${label.episode_id.slice(0, 8)}`;
  a.title = 'Open it again to revise your label';
  return a;
}

async function refreshRecent() {
  const kinds = [...EPISODE_KINDS, 'comparison'];
  const pages = await Promise.all(kinds.map(
    (kind) => api(`/api/labels?kind=${kind}&order=newest&limit=${RECENT}`),
  ));
  const labels = pages.flatMap((page) => page.items)
    .sort((a, b) => new Date(b.created_at) - new Date(a.created_at))
    .slice(0, RECENT);
  const body = $('recent').tBodies[0];
  body.replaceChildren();
  for (const label of labels) {
    const row = body.insertRow();
    row.dataset.kind = label.kind;
    row.insertCell().textContent = new Date(label.created_at).toLocaleString();
    row.insertCell().textContent = KINDS[label.kind];
    row.insertCell().append(itemCell(label));
    row.insertCell().textContent = answerText(label);
    row.insertCell().textContent = label.seconds_spent == null ? '—' : formatDuration(label.seconds_spent);
  }
  if (!labels.length) {
    const cell = body.insertRow().insertCell();
    cell.colSpan = 5;
    cell.className = 'muted';
    cell.textContent = 'No labels yet: start a queue above.';
  }
}

function bindKeys() {
  document.addEventListener('keydown', (event) => {
    if (event.ctrlKey || event.metaKey || event.altKey) return;
    if (event.target instanceof HTMLInputElement || event.target instanceof HTMLSelectElement) return;
    // A link or button reached with Tab takes its own Enter.
    if (event.key === 'Enter' && event.target instanceof HTMLElement && event.target.closest('a, button')) return;
    let handled = true;
    if (event.key === 'ArrowDown') select(selected + 1);
    else if (event.key === 'ArrowUp') select(selected - 1);
    else if (event.key === 'Home') select(0);
    else if (event.key === 'End') select(rows.length - 1);
    else if (/^[1-9]$/.test(event.key)) select(Number(event.key) - 1);
    else if (event.key === 'Enter') startQueue(selected);
    else handled = false;
    if (handled) event.preventDefault();
  });
}

function notLabeler(user) {
  for (const id of ['queue-card', 'stats-card', 'recent-card']) $(id).hidden = true;
  $('not-labeler-links').replaceChildren(...destinations(user).map(([href, , text]) => {
    const li = document.createElement('li');
    li.append(Object.assign(document.createElement('a'), { href, textContent: text }));
    return li;
  }));
  $('not-labeler').hidden = false;
}

async function main() {
  const user = await requireUser();
  renderNav(user);
  if (!hasRole(user, 'labeler')) {
    notLabeler(user);
    return;
  }
  const params = new URLSearchParams(location.search);
  if (params.get('empty')) {
    const kind = KINDS[params.get('kind')] || params.get('kind') || '';
    notice(`Nothing left for you to label in ${params.get('empty')} · ${kind}. Pick another queue.`);
  }
  keepKeysOnPage();
  bindKeys();
  await refreshQueue().catch((err) => { $('queue-error').textContent = errorText(err); });
  $('queue').dataset.ready = 'true';
  refreshStats(user).catch((err) => { $('stats-error').textContent = errorText(err); });
  refreshRecent().catch((err) => { $('recent-error').textContent = errorText(err); });
  document.addEventListener('visibilitychange', () => {
    if (!document.hidden) refreshQueue().catch(() => null);
  });
}

main().catch((err) => { $('queue-error').textContent = errorText(err); });
