// The admin dashboard: the factory now (polled every 2 s from /api/admin/overview) and its
// throughput over time (every 30 s and on a change of range, from /api/admin/throughput).
// Admins only: anyone else is told so and shown nothing.

import {
  NewestLoad, api, errorText, formatDuration, hasRole, renderNav, requireUser,
} from '../api.js';
import { EpisodesChart, HoursChart, SuccessChart } from './charts.js';

const $ = (id) => document.getElementById(id);
const OVERVIEW_MS = 2000;
const THROUGHPUT_MS = 30000;
const STATE_ORDER = ['teleop', 'policy', 'hold', 'idle', 'resetting', 'fault', 'offline'];

const view = { overview: null, throughput: null, charts: null };
window.adminDashboard = view; // for the browser tests and for debugging in the console

function el(tag, text, className) {
  const node = document.createElement(tag);
  if (text !== undefined) node.textContent = text;
  if (className) node.className = className;
  return node;
}

function row(cells) {
  const tr = document.createElement('tr');
  for (const cell of cells) {
    const td = tr.insertCell();
    if (cell instanceof Node) td.append(cell); else td.textContent = cell;
  }
  return tr;
}

const label = (text) => String(text ?? '').replaceAll('_', ' ');
const seconds = (s) => (s == null ? '—' : formatDuration(s));
const ms = (v) => (v == null ? '—' : v.toFixed(2)); // the column header says [ms]

function renderStats(o) {
  $('stat-online').textContent = o.fleet.online;
  $('stat-robots').textContent = o.fleet.total;
  $('stat-waiting').textContent = o.queue.waiting;
  $('stat-wait').textContent = `${seconds(o.queue.wait_p50_s)} · ${seconds(o.queue.wait_p95_s)}`;
  $('stat-people').textContent = `${o.people.tutors} · ${o.people.labelers} · ${o.people.supervisors}`;
  $('stat-jobs').textContent = `${o.jobs.running} · ${o.jobs.queued}`;
  $('stat-failed').textContent = o.jobs.failed_24h;
  const cov = o.labeling.coverage;
  $('stat-coverage').textContent = `${o.labeling.labeled} / ${o.labeling.episodes}${cov == null ? '' : ` (${Math.round(cov * 100)}%)`}`;
  $('people-note').textContent = `Online: tutors on a robot or in the queue with their page open; labelers who `
    + `labeled in the last ${o.people.window_min} min; supervisors signed in during the last ${o.people.shift_h} h. `
    + `${o.queue.assigned_last_hour} tutors were given a robot in the last hour`
    + (o.queue.longest_wait_s == null ? '.' : `; the first in the queue has waited ${seconds(o.queue.longest_wait_s)}.`);
}

function renderFleet(fleet) {
  const states = Object.keys(fleet.by_state).sort((a, b) => STATE_ORDER.indexOf(a) - STATE_ORDER.indexOf(b));
  $('fleet-states').replaceChildren(...states.map((state) => {
    const li = el('li');
    li.dataset.state = state;
    li.append(`${state} `, el('b', String(fleet.by_state[state])));
    return li;
  }));
  $('fleet-grid').replaceChildren(...fleet.robots.map((robot) => {
    const cell = el('a', undefined, `robot${robot.maintenance ? ' maintenance' : ''}`);
    cell.href = `/robots/${encodeURIComponent(robot.id)}`;
    cell.dataset.robot = robot.id;
    cell.dataset.state = robot.state;
    const detail = robot.task ? `${label(robot.task)}${robot.mode ? ` · ${robot.mode}` : ''}` : robot.state;
    const time = robot.episode_t_s == null ? '' : ` · ${seconds(robot.episode_t_s)}`;
    cell.append(el('b', robot.id), `${detail}${time}`);
    cell.title = `${robot.id} on shard ${robot.shard}: ${robot.state}${robot.maintenance ? ' (maintenance)' : ''}`;
    return cell;
  }));
  $('fleet-empty').hidden = fleet.robots.length > 0;
}

function renderJobs(jobs) {
  $('jobs').tBodies[0].replaceChildren(...jobs.active.map((job) => {
    const bar = el('progress');
    bar.max = 1;
    bar.value = job.progress;
    bar.title = `${Math.round(job.progress * 100)}%`;
    const tr = row([label(job.kind), el('span', job.status, `badge ${job.status}`), bar, job.message || '—']);
    tr.dataset.job = job.id;
    return tr;
  }));
  $('jobs-empty').hidden = jobs.active.length > 0;
  $('failures').replaceChildren(...jobs.recent_failures.map((job) => {
    const li = el('li');
    li.dataset.job = job.id;
    const when = job.finished_at ? new Date(job.finished_at).toLocaleString() : '';
    li.append(el('b', label(job.kind)), ` ${when}: `, el('span', (job.error || '').split('\n')[0], 'muted'));
    return li;
  }));
  $('failures-empty').hidden = jobs.recent_failures.length > 0;
}

function renderLabeling(labeling) {
  $('labeling').tBodies[0].replaceChildren(...labeling.tasks.map((task) => {
    const b = task.backlog;
    const tr = row([label(task.task), task.episodes, task.labeled, task.unlabeled,
      `${b.mcq ?? 0} · ${b.quality ?? 0} · ${b.thumbs ?? 0} · ${b.markers ?? 0}`]);
    tr.dataset.task = task.task;
    return tr;
  }));
}

// A shard's sim seconds per wall second; below 0.95 its ticks fall behind real time.
function pace(factor) {
  if (factor == null) return '—';
  const behind = factor < 0.95;
  const badge = el('span', `${factor.toFixed(2)}×`, behind ? 'failing' : 'ok');
  if (behind) badge.title = 'behind real time: the machine has too few cores for this shard';
  return badge;
}

function renderShards(shards) {
  $('shards').tBodies[0].replaceChildren(...shards.map((shard) => {
    const t = shard.timing_ms;
    const status = el('span', shard.online ? `${shard.heartbeat_age_s.toFixed(1)} s` : 'offline',
      shard.online ? 'ok' : 'failing');
    return row([shard.shard, shard.robots, shard.driven, `${ms(t.tick_p50)} · ${ms(t.tick_p99)}`,
      ms(t.late_p99), pace(shard.real_time_factor), status]);
  }));
  $('shards-empty').hidden = shards.length > 0;
}

function healthDetail(name, component) {
  const d = component.detail;
  if (name === 'workers' && d && typeof d === 'object') {
    const alive = d.workers?.length ? d.workers.join(', ') : 'none alive';
    return d.stale?.length ? `${alive}; stale: ${d.stale.join(', ')}` : alive;
  }
  if (d == null) return '';
  return typeof d === 'string' ? d : Object.entries(d).map(([k, v]) => `${label(k)} ${Array.isArray(v) ? v.join(', ') || '—' : typeof v === 'object' ? JSON.stringify(v) : v}`).join(' · ');
}

function renderHealth(health) {
  $('health').replaceChildren(...Object.entries(health).map(([name, component]) => {
    const li = el('li');
    li.dataset.component = name;
    li.append(el('span', component.status, component.status), ` ${name} `, el('span', healthDetail(name, component), 'muted small'));
    return li;
  }));
}

async function refreshOverview() {
  try {
    const o = await api('/api/admin/overview');
    view.overview = o;
    renderStats(o);
    renderFleet(o.fleet);
    renderJobs(o.jobs);
    renderLabeling(o.labeling);
    renderShards(o.shards);
    renderHealth(o.health);
    $('updated').textContent = new Date(o.generated_at).toLocaleTimeString();
    $('error').textContent = '';
  } catch (err) {
    $('error').textContent = errorText(err);
  }
  setTimeout(refreshOverview, OVERVIEW_MS);
}

const throughputLoads = new NewestLoad();

async function refreshThroughput() {
  const current = throughputLoads.start();
  // Hourly buckets go back 31 days at most (the API's 744 buckets); longer ranges are daily.
  if (Number($('hours').value) > 744) $('bucket').value = 'day';
  const query = new URLSearchParams({ hours: $('hours').value, bucket: $('bucket').value });
  try {
    const body = await api(`/api/admin/throughput?${query}`);
    if (!current()) return; // the range changed meanwhile
    view.throughput = body;
    for (const chart of Object.values(view.charts)) chart.update(body);
  } catch (err) {
    $('error').textContent = errorText(err);
  }
}

async function main() {
  const user = await requireUser();
  renderNav(user);
  if (!hasRole(user, 'admin')) {
    $('refused').textContent = `The admin dashboard is for admins (your roles: ${user.roles.join(', ') || 'none'}).`;
    $('refused').hidden = false;
    return;
  }
  $('dashboard').hidden = false;
  view.charts = {
    hours: new HoursChart($('chart-hours'), $('chart-hours-empty')),
    episodes: new EpisodesChart($('chart-episodes'), $('chart-episodes-empty')),
    success: new SuccessChart($('chart-success'), $('chart-success-empty')),
  };
  $('range').addEventListener('change', refreshThroughput);
  refreshOverview();
  refreshThroughput();
  setInterval(refreshThroughput, THROUGHPUT_MS);
}

main().catch((err) => { $('refused').textContent = errorText(err); $('refused').hidden = false; });
