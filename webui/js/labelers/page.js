// Quality control (/labelers): Krippendorff's α per label kind, every labeler's counts,
// pace and agreement (with gold and with each other) in a sortable table, two charts, and
// a labeler's recent labels (`?labeler=<id>`). Supervisors and admins see every labeler; a
// labeler sees their own row (the API answers only that).

import {
  NewestLoad, api, errorText, formatDuration, hasRole, renderNav, requireUser,
} from '../api.js';
import { EPISODE_KINDS, KINDS, answerText, episodeUrl } from '../label/common.js';
import { AgreementBars, PaceScatter } from './charts.js';
import { ALL_KINDS, GOLD_KINDS, LabelerTable } from './table.js';

const $ = (id) => document.getElementById(id);
const RECENT = 15;
const params = new URLSearchParams(location.search);
const state = {
  user: null,
  stats: null,
  task: params.get('task') || '',
  chartKind: null,
  labeler: Number(params.get('labeler')) || null,
};

function url() {
  const query = new URLSearchParams();
  if (state.task) query.set('task', state.task);
  if (state.labeler) query.set('labeler', String(state.labeler));
  const text = query.toString();
  return `/labelers${text ? `?${text}` : ''}`;
}

// ---- α per kind

function verdict(alpha) {
  if (alpha === null || alpha === undefined) return 'none';
  if (alpha >= 0.8) return 'reliable';
  if (alpha >= 0.667) return 'tentative';
  return 'low';
}

function alphaNote(alpha, units) {
  if (!units) return 'no item has two labels yet';
  const items = `${units} item${units === 1 ? '' : 's'} with 2+ labels`;
  if (alpha === null || alpha === undefined) return `${items}; all alike, α undefined`;
  return `${items} · ${{ reliable: 'reliable', tentative: 'tentative', low: 'low' }[verdict(alpha)]}`;
}

function renderAlpha(stats) {
  $('alpha').replaceChildren(...ALL_KINDS.map((kind) => {
    const alpha = stats.alpha[kind];
    const li = document.createElement('li');
    li.dataset.kind = kind;
    li.className = verdict(alpha);
    const name = Object.assign(document.createElement('span'), { className: 'alpha-kind', textContent: KINDS[kind] });
    const value = Object.assign(document.createElement('b'), {
      className: 'alpha-value', textContent: alpha == null ? '—' : alpha.toFixed(2),
    });
    value.dataset.value = alpha == null ? '' : String(alpha);
    const note = Object.assign(document.createElement('span'), {
      className: 'alpha-note', textContent: alphaNote(alpha, stats.alpha_units[kind]),
    });
    li.append(name, value, note);
    return li;
  }));
}

// ---- the table and the charts

function kindsShown(rows) {
  const kinds = ALL_KINDS.filter((kind) => rows.some((r) => r.labels[kind] > 0));
  return kinds.length ? kinds : ALL_KINDS;
}

// The chart's kind: the one picked, else the gold kind with the most gold items labeled.
function defaultChartKind(rows, kinds) {
  const gold = GOLD_KINDS.filter((k) => kinds.includes(k));
  const items = (kind) => rows.reduce((sum, r) => sum + r.gold_items[kind], 0);
  const best = [...gold].sort((a, b) => items(b) - items(a))[0];
  return best && items(best) > 0 ? best : kinds[0];
}

function renderChartKinds(kinds) {
  const select = $('chart-kind');
  if (!kinds.includes(state.chartKind)) state.chartKind = defaultChartKind(state.stats.labelers, kinds);
  select.replaceChildren(...kinds.map((kind) => new Option(KINDS[kind], kind, false, kind === state.chartKind)));
}

function renderCharts() {
  const kind = state.chartKind;
  const rows = table.sorted;
  const gold = rows.filter((r) => r.gold_agreement[kind] != null)
    .map((r) => ({ name: r.username, value: r.gold_agreement[kind], labelerId: r.labeler_id }));
  charts.gold.update(gold, kind === 'comparison'
    ? 'Comparisons have no gold: pick another kind.'
    : `No labeler has labeled a gold episode of this kind (${KINDS[kind]}) yet. An admin marks gold on an episode's labeling page.`);
  const pace = rows.filter((r) => r.labels_per_hour != null && r.peer_agreement[kind] != null)
    .map((r) => ({ name: r.username, x: r.labels_per_hour, y: r.peer_agreement[kind], labelerId: r.labeler_id }));
  $('pace-chart-kind').textContent = KINDS[kind];
  charts.pace.update(pace, 'No labeler with two or more labels shares an item of this kind with another yet.');
}

function render() {
  const { stats } = state;
  renderAlpha(stats);
  const kinds = kindsShown(stats.labelers);
  table.update(stats.labelers, kinds);
  table.select(state.labeler);
  const n = stats.labelers.length;
  $('labelers-total').textContent = `${n} labeler${n === 1 ? '' : 's'}${stats.task ? ` · ${stats.task}` : ''}`;
  renderChartKinds(kinds);
  renderCharts();
}

const loads = new NewestLoad();

async function refresh() {
  const current = loads.start();
  const query = state.task ? `?task=${encodeURIComponent(state.task)}` : '';
  const stats = await api(`/api/labelers/stats${query}`);
  if (!current()) return;
  state.stats = stats;
  render();
  $('page-error').textContent = '';
}

// ---- a labeler's recent labels

function replayLinkTo(episodeId) {
  return Object.assign(document.createElement('a'), {
    href: `/episodes/${encodeURIComponent(episodeId)}/replay`,
    textContent: `episode ${episodeId.slice(0, 8)}`,
    title: 'Watch its replay',
  });
}

function itemCell(label) {
  const cell = document.createElement('span');
  if (label.kind === 'comparison') {
    cell.append(replayLinkTo(label.left_episode_id), ' vs ', replayLinkTo(label.right_episode_id));
  } else {
    cell.append(replayLinkTo(label.episode_id));
  }
  return cell;
}

function goldCell(label) {
  if (!hasRole(state.user, 'admin') || !EPISODE_KINDS.includes(label.kind)) return document.createTextNode('');
  return Object.assign(document.createElement('a'), {
    href: episodeUrl(label.episode_id, label.kind),
    textContent: 'Mark gold…',
    title: "Open the episode's labeling page, where an admin saves answers as gold",
  });
}

async function showRecent(row) {
  state.labeler = row.labeler_id;
  history.replaceState(null, '', url());
  table.select(row.labeler_id);
  $('recent-card').hidden = false;
  $('recent-title').textContent = `Recent labels of ${row.username}`;
  $('recent-error').textContent = '';
  const task = state.task ? `&task=${encodeURIComponent(state.task)}` : '';
  const pages = await Promise.all(ALL_KINDS.map((kind) => api(
    `/api/labels?kind=${kind}&labeler_id=${row.labeler_id}&order=newest&limit=${RECENT}${task}`,
  )));
  if (state.labeler !== row.labeler_id) return; // another labeler was picked meanwhile
  const labels = pages.flatMap((page) => page.items)
    .sort((a, b) => new Date(b.created_at) - new Date(a.created_at))
    .slice(0, RECENT);
  const body = $('recent').tBodies[0];
  body.replaceChildren();
  for (const label of labels) {
    const tr = body.insertRow();
    tr.dataset.kind = label.kind;
    tr.insertCell().textContent = new Date(label.created_at).toLocaleString();
    tr.insertCell().textContent = KINDS[label.kind];
    tr.insertCell().append(itemCell(label));
    tr.insertCell().textContent = answerText(label);
    tr.insertCell().textContent = label.seconds_spent == null ? '—' : formatDuration(label.seconds_spent);
    tr.insertCell().append(goldCell(label));
  }
  if (!labels.length) {
    const td = body.insertRow().insertCell();
    td.colSpan = 6;
    td.className = 'muted';
    td.textContent = 'No labels yet.';
  }
  $('recent-card').scrollIntoView({ block: 'nearest' });
}

function closeRecent(event) {
  event.preventDefault();
  state.labeler = null;
  history.replaceState(null, '', url());
  table.select(null);
  $('recent-card').hidden = true;
}

function pick(row) {
  showRecent(row).catch((err) => { $('recent-error').textContent = errorText(err); });
}

const table = new LabelerTable($('labelers'), {
  onPick: pick,
  onSort: () => renderCharts(),
  labelerHref: (row) => {
    const query = new URLSearchParams({ labeler: String(row.labeler_id) });
    if (state.task) query.set('task', state.task);
    return `/labelers?${query}`;
  },
});
const charts = {
  gold: new AgreementBars($('gold-chart'), $('gold-chart-empty')),
  pace: new PaceScatter($('pace-chart'), $('pace-chart-empty')),
};

async function fillTasks() {
  const select = $('task');
  for (const task of await api('/api/tasks')) select.add(new Option(task.name, task.name));
  select.value = state.task;
  select.addEventListener('change', () => {
    state.task = select.value;
    history.replaceState(null, '', url());
    refresh().then(() => {
      const row = state.stats.labelers.find((r) => r.labeler_id === state.labeler);
      if (row) pick(row);
    }).catch((err) => { $('page-error').textContent = errorText(err); });
  });
}

async function main() {
  // For the browser console (and tests): the table, the charts and what they show.
  window.dfactoryQc = { table, charts, state };
  const user = await requireUser();
  state.user = user;
  renderNav(user);
  if (!hasRole(user, 'supervisor')) $('only-mine').hidden = false;
  $('chart-kind').addEventListener('change', () => {
    state.chartKind = $('chart-kind').value;
    renderCharts();
  });
  $('recent-close').addEventListener('click', closeRecent);
  try {
    await Promise.all([fillTasks(), refresh()]);
  } catch (err) {
    if (err.status === 403) {
      for (const id of ['table-card', 'gold-chart-card', 'pace-chart-card']) $(id).hidden = true;
    }
    throw err;
  }
  const row = state.stats.labelers.find((r) => r.labeler_id === state.labeler);
  if (row) pick(row);
  document.body.dataset.ready = 'true';
  document.addEventListener('visibilitychange', () => {
    if (!document.hidden) refresh().catch(() => null);
  });
}

main().catch((err) => { $('page-error').textContent = errorText(err); });
