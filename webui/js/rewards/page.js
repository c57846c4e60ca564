// Rewards (/rewards?task=…&episode=…), for staff: per task the distribution of R, the
// rating ladder with its uncertainty, progress curves of up to 25 episodes with the thumbs
// they got, and one episode's reward track with a link to its replay.

import { api, errorText, renderNav, requireUser } from '../api.js';
import { EpisodeTrack, RatingLadder, RewardHistogram, ValueCurves } from './charts.js';

const $ = (id) => document.getElementById(id);
const PAGE = 500;
const MAX_EPISODES = 5000; // the histogram reads at most this many rewards
const CURVES = 25;
const AT_ONCE = 5; // tracks fetched at the same time
const params = new URLSearchParams(location.search);
const state = {
  task: params.get('task') || '',
  episode: params.get('episode') || '',
  rewards: [],
  total: 0,
  ratings: null,
  curves: [],
};

function url() {
  const query = new URLSearchParams();
  if (state.task) query.set('task', state.task);
  if (state.episode) query.set('episode', state.episode);
  return `/rewards?${query}`;
}

const short = (id) => id.slice(0, 8);

async function allRewards(task) {
  const items = [];
  let total = 0;
  do {
    const page = await api(`/api/rewards?task=${encodeURIComponent(task)}&limit=${PAGE}&offset=${items.length}`);
    items.push(...page.items);
    total = page.total;
    if (!page.items.length) break;
  } while (items.length < total && items.length < MAX_EPISODES);
  return { items, total };
}

// Without ?task=: the first task that has rewards, else the first task.
async function firstWithRewards(tasks) {
  const totals = await Promise.all(tasks.map((t) => api(
    `/api/rewards?task=${encodeURIComponent(t.name)}&limit=1`,
  ).then((page) => page.total).catch(() => 0)));
  const found = tasks.find((t, i) => totals[i] > 0);
  return (found || tasks[0])?.name || '';
}

// Up to ``n`` of the rewarded episodes, spread evenly over their order by R.
export function spread(rewarded, n) {
  if (rewarded.length <= n) return rewarded;
  const step = (rewarded.length - 1) / (n - 1);
  return Array.from({ length: n }, (_, i) => rewarded[Math.round(i * step)]);
}

// ``work`` over ``items``, at most ``AT_ONCE`` at a time, results in order.
async function pooled(items, work) {
  const out = Array(items.length);
  let next = 0;
  const run = async () => {
    while (next < items.length) {
      const i = next++;
      out[i] = await work(items[i]);
    }
  };
  await Promise.all(Array.from({ length: Math.min(AT_ONCE, items.length) }, run));
  return out;
}

async function thumbsOf(episodeId) {
  const page = await api(`/api/labels?kind=thumbs&episode_id=${encodeURIComponent(episodeId)}&limit=100`);
  return page.items.flatMap((label) => label.payload.events.map((e) => ({ t_s: e.t_s, up: e.up })));
}

async function curveOf(entry) {
  const [reward, thumbs] = await Promise.all([
    api(`/api/episodes/${encodeURIComponent(entry.episode_id)}/reward`),
    thumbsOf(entry.episode_id).catch(() => []),
  ]);
  if (!reward.track) return null;
  return { episode: entry.episode_id, reward: reward.reward, t_s: reward.track.t_s, r_prog: reward.track.r_prog, thumbs };
}

function renderSummary() {
  const rewarded = state.rewards.filter((r) => r.reward != null);
  const stale = rewarded.filter((r) => r.stale).length;
  const waiting = state.rewards.length - rewarded.length;
  const parts = [`${rewarded.length} episode${rewarded.length === 1 ? '' : 's'} with an R`];
  if (stale) parts.push(`${stale} stale`);
  if (waiting) parts.push(`${waiting} waiting for a first R`);
  if (state.total > state.rewards.length) parts.push(`the first ${state.rewards.length} of ${state.total} shown`);
  $('summary').textContent = `${state.task}: ${parts.join(' · ')}`;
}

function renderHistogram() {
  const values = state.rewards.filter((r) => r.reward != null).map((r) => r.reward);
  const mean = values.length ? values.reduce((a, b) => a + b, 0) / values.length : null;
  $('histogram-note').textContent = mean == null ? '' : `mean ${mean.toFixed(2)} · ${values.length} episodes`;
  charts.histogram.update(values, 'No episode of this task has an R yet: label some, and the reward job computes them.');
}

function renderLadder() {
  const { items, total } = state.ratings;
  $('ladder-note').textContent = total ? `${total} rated episode${total === 1 ? '' : 's'}${total > items.length ? `, the strongest ${items.length} shown` : ''}` : '';
  charts.ladder.update(items, 'No episode of this task has been compared yet.');
}

async function loadCurves() {
  const rewarded = state.rewards.filter((r) => r.reward != null);
  const chosen = spread(rewarded, CURVES);
  const curves = (await pooled(chosen, curveOf)).filter(Boolean);
  state.curves = curves;
  const thumbs = curves.reduce((n, c) => n + c.thumbs.length, 0);
  $('curves-count').textContent = curves.length ? String(curves.length) : 'up to 25';
  const untracked = chosen.length - curves.length;
  $('curves-note').textContent = curves.length
    ? `spread over the range of R · ${thumbs} thumbs${untracked ? ` · ${untracked} without a track yet` : ''}`
    : '';
  charts.curves.update(curves, 'No reward track yet: the reward job writes them with R.');
}

function fillEpisodes() {
  const select = $('episode');
  const rewarded = state.rewards.filter((r) => r.reward != null);
  select.replaceChildren(...rewarded.map((r) => new Option(
    `${short(r.episode_id)} · R ${r.reward.toFixed(2)}${r.stale ? ' (stale)' : ''}`, r.episode_id,
  )));
  if (state.episode && !rewarded.some((r) => r.episode_id === state.episode)) {
    select.add(new Option(`${short(state.episode)} · no R`, state.episode), 0);
  }
  if (!state.episode && rewarded.length) state.episode = rewarded[Math.floor(rewarded.length / 2)].episode_id;
  select.value = state.episode;
  select.disabled = !select.options.length;
}

function breakdownText(breakdown) {
  const scores = breakdown?.scores || {};
  const names = { mcq: 'rubric', comparison: 'rating', quality: 'quality' };
  return Object.entries(scores)
    .map(([kind, s]) => `${names[kind] || kind} ${Number(s.score).toFixed(1)} (${s.labels})`)
    .join(', ');
}

async function loadEpisode() {
  const facts = $('episode-facts');
  if (!state.episode) {
    facts.textContent = '';
    charts.track.update(null, 'Pick an episode with an R.');
    return;
  }
  const id = state.episode;
  const reward = await api(`/api/episodes/${encodeURIComponent(id)}/reward`);
  if (state.episode !== id) return; // another was picked meanwhile
  const link = Object.assign(document.createElement('a'), {
    href: `/episodes/${encodeURIComponent(id)}/replay`, textContent: 'Watch its replay', id: 'replay-link',
  });
  const r = reward.reward == null ? 'no R yet' : `R ${reward.reward.toFixed(2)}${reward.stale ? ' (stale: labels changed since)' : ''}`;
  const parts = [`Episode ${short(id)} · ${r}`];
  const scores = breakdownText(reward.breakdown);
  if (scores) parts.push(scores);
  if (reward.track) parts.push(`${reward.track.t_s.length} frames`);
  facts.replaceChildren(`${parts.join(' · ')} · `, link);
  charts.track.update(reward.track, 'This episode has no reward track yet.');
}

async function refresh() {
  const task = state.task;
  const [{ items, total }, ratings] = await Promise.all([
    allRewards(task),
    api(`/api/ratings?task=${encodeURIComponent(task)}&limit=${PAGE}`),
  ]);
  if (state.task !== task) return;
  state.rewards = items;
  state.total = total;
  state.ratings = ratings;
  renderSummary();
  renderHistogram();
  renderLadder();
  fillEpisodes();
  await Promise.all([loadCurves(), loadEpisode()]);
  $('page-error').textContent = '';
}

const charts = {
  histogram: new RewardHistogram($('histogram'), $('histogram-empty')),
  ladder: new RatingLadder($('ladder'), $('ladder-empty')),
  curves: new ValueCurves($('curves'), $('curves-empty')),
  track: new EpisodeTrack($('track'), $('track-empty')),
};

function showError(err) {
  $('page-error').textContent = errorText(err);
}

async function main() {
  // For the browser console (and tests): the charts and what they show.
  window.dfactoryRewards = { charts, state };
  const user = await requireUser();
  renderNav(user);
  const select = $('task');
  const tasks = await api('/api/tasks');
  for (const task of tasks) select.add(new Option(task.name, task.name));
  if (!tasks.some((t) => t.name === state.task)) state.task = await firstWithRewards(tasks);
  select.value = state.task;
  select.addEventListener('change', () => {
    state.task = select.value;
    state.episode = '';
    history.replaceState(null, '', url());
    refresh().catch(showError);
  });
  $('episode').addEventListener('change', () => {
    state.episode = $('episode').value;
    history.replaceState(null, '', url());
    loadEpisode().catch(showError);
  });
  history.replaceState(null, '', url());
  await refresh();
  document.body.dataset.ready = 'true';
}

main().catch(showError);
