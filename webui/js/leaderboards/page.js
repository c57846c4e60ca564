// Leaderboards (/leaderboards): tutors per task (mean R, success, time, pace, mistakes, a
// trend and drift badges) with each task's median, a bar chart of mean R against the
// median, and labelers (agreement, pace, drift). Supervisors and admins see every row; a
// tutor sees their own rows and the medians, a labeler their own row (the API answers so).

import {
  NewestLoad, api, errorText, hasRole, renderNav, requireUser,
} from '../api.js';
import { MedianBars } from './charts.js';
import { driftBadge, fmt, sparkline } from './marks.js';
import { SortableTable } from './table.js';

const $ = (id) => document.getElementById(id);
const params = new URLSearchParams(location.search);
const state = {
  user: null,
  task: params.get('task') || '',
  windowDays: Number(params.get('window')) || 7,
  tutors: null,
  labelers: null,
};

function url() {
  const query = new URLSearchParams();
  if (state.task) query.set('task', state.task);
  if (state.windowDays !== 7) query.set('window', String(state.windowDays));
  const text = query.toString();
  return `/leaderboards${text ? `?${text}` : ''}`;
}

function text(td, value) {
  td.textContent = value;
}

function withCount(td, value, count, title) {
  td.textContent = value;
  if (count != null) {
    const items = Object.assign(document.createElement('span'), { className: 'items', textContent: `(${count})` });
    td.append(items);
  }
  if (title) td.title = title;
}

function badges(td, list) {
  const found = list.filter(Boolean);
  td.replaceChildren(...found);
  if (!found.length) td.append(Object.assign(document.createElement('span'), { className: 'muted', textContent: '—' }));
}

// ---- tutors

// The trend plots mean R when any window has one, else the success rate.
function trendOf(row) {
  const rewards = row.trend.map((b) => b.mean_reward);
  if (rewards.some((v) => v != null)) return { values: rewards, low: 0, high: 10, what: 'mean R' };
  return { values: row.trend.map((b) => b.success_rate), low: 0, high: 1, what: 'success rate' };
}

function tutorDrift(row) {
  const days = state.windowDays;
  return [
    driftBadge(row.drift.mean_reward, 'R', { signed: fmt.signedReward, plain: fmt.reward, days }),
    driftBadge(row.drift.success_rate, 'success', { signed: fmt.signedShare, plain: fmt.share, days }),
  ];
}

const isMedian = (row) => row.median === true;

const TUTOR_COLUMNS = [
  {
    key: 'tutor', header: 'Tutor', ascending: true, value: (r) => (isMedian(r) ? null : r.username.toLowerCase()),
    render: (td, r) => text(td, isMedian(r) ? `median of ${r.tutors} tutor${r.tutors === 1 ? '' : 's'}` : r.username),
  },
  { key: 'task', header: 'Task', ascending: true, value: (r) => r.task, render: (td, r) => text(td, r.task) },
  {
    key: 'episodes', header: 'Episodes', num: true, value: (r) => r.episodes,
    render: (td, r) => withCount(td, String(r.episodes), null, isMedian(r)
      ? 'episodes of the task, all tutors' : `${r.episodes_recent} in the last ${state.windowDays} days`),
  },
  {
    key: 'mean_reward', header: 'Mean R', num: true, value: (r) => r.mean_reward,
    render: (td, r) => {
      if (isMedian(r)) return text(td, fmt.reward(r.mean_reward));
      withCount(td, fmt.reward(r.mean_reward), r.rewarded_episodes || null,
        `mean R over ${r.rewarded_episodes} episode(s) with one${r.stale_rewards ? `; ${r.stale_rewards} stale (labels changed since)` : ''}`);
      if (r.stale_rewards) td.classList.add('stale');
      return undefined;
    },
  },
  {
    key: 'success_rate', header: 'Success', num: true, value: (r) => r.success_rate,
    render: (td, r) => {
      td.textContent = fmt.share(r.success_rate);
      if (!isMedian(r)) td.title = `the tutor's own verdict: ${fmt.share(r.tutor_success_rate)}`;
    },
  },
  {
    key: 'median_success_s', header: 'Time', num: true, title: 'median length of a successful episode',
    value: (r) => r.median_success_s, render: (td, r) => text(td, fmt.duration(r.median_success_s)),
  },
  {
    key: 'episodes_per_hour', header: 'Per hour', num: true, title: 'episodes per hour at a robot, resets included',
    value: (r) => r.episodes_per_hour,
    render: (td, r) => {
      td.textContent = fmt.rate(r.episodes_per_hour);
      if (!isMedian(r)) td.title = `${r.teleop_hours.toFixed(2)} h at a robot`;
    },
  },
  {
    key: 'fumbles_per_episode', header: 'Fumbles', num: true, title: 'fumbled grasps per episode',
    value: (r) => r.fumbles_per_episode,
    render: (td, r) => (isMedian(r) ? text(td, fmt.perUnit(r.fumbles_per_episode))
      : withCount(td, fmt.perUnit(r.fumbles_per_episode), r.fumble_episodes || null,
        `over ${r.fumble_episodes} episode(s) counted so far`)),
  },
  {
    key: 'thumbs_down_per_min', header: '▼/min', num: true, title: "labelers' thumbs-downs per minute",
    value: (r) => r.thumbs_down_per_min,
    render: (td, r) => (isMedian(r) ? text(td, fmt.perUnit(r.thumbs_down_per_min))
      : withCount(td, fmt.perUnit(r.thumbs_down_per_min), r.thumbs_episodes || null,
        `over ${r.thumbs_episodes} episode(s) with thumbs`)),
  },
  {
    key: 'trend', header: 'Trend', sortable: false, value: () => null,
    render: (td, r) => {
      if (isMedian(r)) return;
      const trend = trendOf(r);
      td.append(sparkline(trend.values, {
        low: trend.low, high: trend.high, title: `${trend.what} per ${state.windowDays} days, oldest first`,
      }));
    },
  },
  {
    key: 'drift', header: 'Drift', sortable: false, value: () => null,
    render: (td, r) => (isMedian(r) ? undefined : badges(td, tutorDrift(r))),
  },
];

function medianRows(medians) {
  return medians.map((m) => ({ ...m, median: true, username: 'median' }));
}

function renderTutors() {
  const board = state.tutors;
  // A tutor compares with the medians of their own tasks only.
  const tasks = new Set(board.rows.map((r) => r.task));
  const medians = board.own_rows_only ? board.medians.filter((m) => tasks.has(m.task)) : board.medians;
  tutors.update(board.rows, medianRows(medians));
  const n = board.rows.length;
  $('tutors-total').textContent = `${n} row${n === 1 ? '' : 's'}${board.task ? ` · ${board.task}` : ''}`;
  $('tutors-mine').hidden = !board.own_rows_only;
  renderChart();
}

function renderChart() {
  const board = state.tutors;
  const median = Object.fromEntries(board.medians.map((m) => [m.task, m.mean_reward]));
  const points = tutors.sorted.filter((r) => r.mean_reward != null).map((r) => ({
    name: board.own_rows_only ? r.task : (board.task ? r.username : `${r.username} · ${r.task}`),
    value: r.mean_reward,
    median: median[r.task],
  }));
  $('compare-title').textContent = board.own_rows_only ? 'Your mean R per task' : 'Mean R per tutor';
  chart.update(points, 'No episode has an R yet: rewards are computed from labels by the reward job.');
}

// ---- labelers

function labelerDrift(row) {
  const days = state.windowDays;
  return [
    driftBadge(row.drift.gold_agreement, 'gold', { signed: fmt.signedShare, plain: fmt.share, days }),
    driftBadge(row.drift.peer_agreement, 'peers', { signed: fmt.signedShare, plain: fmt.share, days }),
    driftBadge(row.drift.labels_per_hour, 'pace', { signed: fmt.signedRate, plain: fmt.rate, days }),
  ];
}

const LABELER_COLUMNS = [
  {
    key: 'labeler', header: 'Labeler', ascending: true, value: (r) => (isMedian(r) ? null : r.username.toLowerCase()),
    render: (td, r) => text(td, isMedian(r) ? `median of ${r.labelers} labeler${r.labelers === 1 ? '' : 's'}` : r.username),
  },
  {
    key: 'labels', header: 'Labels', num: true, value: (r) => r.labels,
    render: (td, r) => (isMedian(r) ? text(td, '') : withCount(td, String(r.labels), null,
      `${r.labels_recent} in the last ${state.windowDays} days; ${r.submissions} submitted, replaced ones included`)),
  },
  {
    key: 'labels_per_hour', header: 'Per hour', num: true, value: (r) => r.labels_per_hour,
    render: (td, r) => text(td, fmt.rate(r.labels_per_hour)),
  },
  {
    key: 'median_seconds_per_label', header: 'Median', num: true, title: 'median time on one label',
    value: (r) => r.median_seconds_per_label, render: (td, r) => text(td, fmt.duration(r.median_seconds_per_label)),
  },
  {
    key: 'gold_agreement', header: 'Gold', num: true, title: 'agreement with gold, all kinds',
    value: (r) => r.gold_agreement,
    render: (td, r) => (isMedian(r) ? text(td, fmt.share(r.gold_agreement))
      : withCount(td, fmt.share(r.gold_agreement), r.gold_items || null, `${r.gold_items} label(s) with gold`)),
  },
  {
    key: 'peer_agreement', header: 'Others', num: true, title: 'agreement with the other labelers of the same items',
    value: (r) => r.peer_agreement,
    render: (td, r) => (isMedian(r) ? text(td, fmt.share(r.peer_agreement))
      : withCount(td, fmt.share(r.peer_agreement), r.peer_items || null, `${r.peer_items} label(s) shared with others`)),
  },
  {
    key: 'drift', header: 'Drift', sortable: false, value: () => null,
    render: (td, r) => (isMedian(r) ? undefined : badges(td, labelerDrift(r))),
  },
];

function renderLabelers() {
  const board = state.labelers;
  labelers.update(board.rows, [{ ...board.medians, median: true, username: 'median', labeler_id: 0 }]);
  const n = board.rows.length;
  $('labelers-total').textContent = `${n} labeler${n === 1 ? '' : 's'}${board.task ? ` · ${board.task}` : ''}`;
  $('labelers-mine').hidden = !board.own_rows_only;
  const alpha = Object.entries(board.alpha).filter(([, v]) => v != null)
    .map(([kind, v]) => `${kind} ${v.toFixed(2)}`);
  $('alpha-line').textContent = alpha.length ? alpha.join(', ') : 'not defined yet';
}

// ---- loading

const tutors = new SortableTable($('tutors'), TUTOR_COLUMNS, {
  rowKey: (r) => (isMedian(r) ? `median:${r.task}` : `${r.tutor_id}:${r.task}`),
  sort: { key: 'mean_reward', descending: true },
  empty: 'No tutor has a teleoperated episode here yet.',
  rowClass: (r) => (isMedian(r) ? 'median' : ''),
  onSort: () => renderChart(),
});
const labelers = new SortableTable($('labelers'), LABELER_COLUMNS, {
  rowKey: (r) => (isMedian(r) ? 'median' : String(r.labeler_id)),
  sort: { key: 'gold_agreement', descending: true },
  empty: 'No labelers yet: accounts with the labeler role appear here.',
  rowClass: (r) => (isMedian(r) ? 'median' : ''),
});
const chart = new MedianBars($('reward-chart'), $('reward-chart-empty'), { high: 10, format: fmt.reward });

const loads = new NewestLoad();

async function refresh() {
  const current = loads.start();
  const query = new URLSearchParams({ window_days: String(state.windowDays) });
  if (state.task) query.set('task', state.task);
  const pending = [];
  if (hasRole(state.user, 'tutor', 'supervisor')) {
    pending.push(api(`/api/leaderboards/tutors?${query}`).then((board) => {
      if (!current()) return;
      state.tutors = board;
      $('tutors-card').hidden = false;
      $('compare-card').hidden = false;
      renderTutors();
    }));
  }
  if (hasRole(state.user, 'labeler', 'supervisor')) {
    pending.push(api(`/api/leaderboards/labelers?${query}`).then((board) => {
      if (!current()) return;
      state.labelers = board;
      $('labelers-card').hidden = false;
      renderLabelers();
    }));
  }
  if (!pending.length) throw new Error('Leaderboards are for tutors, labelers, supervisors and admins.');
  await Promise.all(pending);
  if (current()) $('page-error').textContent = '';
}

async function fillFilters() {
  const select = $('task');
  for (const task of await api('/api/tasks')) select.add(new Option(task.name, task.name));
  select.value = state.task;
  const windowSelect = $('window');
  if (![...windowSelect.options].some((o) => o.value === String(state.windowDays))) {
    windowSelect.add(new Option(`${state.windowDays} days`, String(state.windowDays)));
  }
  windowSelect.value = String(state.windowDays);
  const changed = () => {
    state.task = select.value;
    state.windowDays = Number(windowSelect.value);
    history.replaceState(null, '', url());
    refresh().catch((err) => { $('page-error').textContent = errorText(err); });
  };
  select.addEventListener('change', changed);
  windowSelect.addEventListener('change', changed);
}

async function main() {
  // For the browser console (and tests): the tables, the chart and what they show.
  window.dfactoryBoards = { tutors, labelers, chart, state };
  state.user = await requireUser();
  renderNav(state.user);
  await Promise.all([fillFilters(), refresh()]);
  document.body.dataset.ready = 'true';
}

main().catch((err) => { $('page-error').textContent = errorText(err); });
