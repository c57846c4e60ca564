// Policies (/policies?task=…&status=…&policy=…), for supervisors and admins: the registry
// of trained policies, one policy's loss curve, configuration and evaluations (success rate
// with its 95 % interval), its download; the live loss of running train jobs; for admins,
// retiring a policy and a form that starts a train job on a dataset.

import {
  NewestLoad, api, errorText, hasRole, renderNav, requireUser,
} from '../api.js';
import { LossCurve, SuccessBars } from './charts.js';

const $ = (id) => document.getElementById(id);
const POLL_MS = 2000;
const params = new URLSearchParams(location.search);
const state = {
  task: params.get('task') || '',
  status: params.get('status') || '',
  policy: params.get('policy') || '',
  user: null,
  policies: [],
};
let loss;
let success;
let runningLoss;

function url() {
  const query = new URLSearchParams();
  for (const key of ['task', 'status', 'policy']) if (state[key]) query.set(key, state[key]);
  return `/policies?${query}`;
}

const fmt = (v, digits = 3) => (v == null ? '—' : Number(v).toPrecision(digits));
const pct = (v) => (v == null ? '—' : `${Math.round(v * 100)} %`);
const when = (iso) => (iso ? new Date(iso).toLocaleString() : '—');

function cell(text) {
  const td = document.createElement('td');
  td.textContent = text;
  return td;
}

function renderList() {
  const body = $('policies').querySelector('tbody');
  if (!state.policies.length) {
    const tr = document.createElement('tr');
    const td = cell('No policies match. Train one on a dataset, or upload one with dfactory train --url.');
    td.colSpan = 9;
    tr.append(td);
    body.replaceChildren(tr);
    return;
  }
  body.replaceChildren(...state.policies.map((p) => {
    const tr = document.createElement('tr');
    tr.className = `policy ${p.status}${p.id === state.policy ? ' selected' : ''}`;
    tr.dataset.id = p.id;
    const e = p.latest_evaluation;
    tr.append(
      cell(p.name), cell(p.task), cell(p.head), cell(p.objective), cell(p.metrics.steps ?? '—'),
      cell(fmt(p.metrics.val_loss)),
      cell(e ? `${pct(e.success_rate)} (${pct(e.ci_low)}–${pct(e.ci_high)}, n=${e.episodes})` : '—'),
      cell(p.status), cell(when(p.created_at)),
    );
    tr.addEventListener('click', () => select(p.id));
    return tr;
  }));
}

const listLoads = new NewestLoad();

async function loadList() {
  const current = listLoads.start();
  const query = new URLSearchParams({ limit: '200' });
  if (state.task) query.set('task', state.task);
  if (state.status) query.set('status', state.status);
  const page = await api(`/api/policies?${query}`);
  if (!current()) return;
  state.policies = page.items;
  renderList();
}

function renderEvaluations(evaluations) {
  success.update(evaluations);
  const body = $('evaluations').querySelector('tbody');
  body.replaceChildren(...evaluations.map((e) => {
    const tr = document.createElement('tr');
    tr.append(
      cell(when(e.created_at)), cell(e.task), cell(e.episodes),
      cell(`${pct(e.success_rate)} (${e.successes}/${e.episodes})`),
      cell(`${pct(e.ci_low)} – ${pct(e.ci_high)}`),
      cell(e.median_success_s == null ? '—' : `${e.median_success_s.toFixed(1)} s`),
    );
    return tr;
  }));
}

async function select(id) {
  state.policy = id;
  history.replaceState(null, '', url());
  renderList();
  if (!id) {
    $('detail').hidden = true;
    return;
  }
  const p = await api(`/api/policies/${encodeURIComponent(id)}`);
  $('detail').hidden = false;
  $('detail-title').textContent = p.name;
  const m = p.metrics;
  $('detail-facts').textContent = [
    `${p.task} · ${p.head} head · ${p.objective}`,
    `${m.steps ?? '?'} steps`, `train loss ${fmt(m.train_loss)}`, `val loss ${fmt(m.val_loss)}`,
    p.dataset_id ? `dataset ${p.dataset_id.slice(0, 8)}` : 'dataset not in this registry',
    p.job_id ? `job ${p.job_id.slice(0, 8)}` : 'uploaded',
    p.status === 'retired' ? `retired ${when(p.retired_at)}` : 'active',
    p.code_version,
  ].join(' · ');
  loss.update(m.history || []);
  renderEvaluations(p.evaluations);
  $('config').textContent = JSON.stringify({ policy: p.config.policy, train: p.config.train }, null, 1);
  $('download').href = `/api/policies/${encodeURIComponent(p.id)}/download`;
  $('retire').hidden = !hasRole(state.user, 'admin') || p.status === 'retired';
}

async function retire() {
  if (!state.policy) return;
  try {
    await api(`/api/policies/${encodeURIComponent(state.policy)}/retire`, { method: 'POST' });
    await loadList();
    await select(state.policy);
  } catch (err) {
    $('page-error').textContent = errorText(err);
  }
}

// The newest running (or queued) train job, its loss drawn as it trains.
async function pollRunning() {
  try {
    const [running, queued] = await Promise.all([
      api('/api/jobs?kind=train&status=running&limit=1'),
      api('/api/jobs?kind=train&status=queued&limit=1'),
    ]);
    const job = running.items[0] || queued.items[0];
    $('running').hidden = !job;
    if (job) {
      $('running-facts').textContent = `${job.params.name} · ${job.status} · ${Math.round(job.progress * 100)} % · ${job.message}`;
      runningLoss.update(job.result?.history || []);
    }
  } catch (err) {
    $('page-error').textContent = errorText(err);
  }
}

async function setUpTraining() {
  if (!hasRole(state.user, 'admin')) return;
  $('train-card').hidden = false;
  const datasets = await api('/api/datasets?limit=200');
  const select = $('train-dataset');
  select.replaceChildren(...datasets.items.map((d) => new Option(`${d.name} (${d.episode_count} episodes, ${d.frame_count} frames)`, d.id)));
  $('train-form').addEventListener('submit', async (event) => {
    event.preventDefault();
    const form = new FormData(event.target);
    const body = {
      kind: 'train',
      params: {
        dataset_id: form.get('dataset_id'),
        head: form.get('head'),
        objective: form.get('objective'),
        steps: Number(form.get('steps')),
        batch_size: Number(form.get('batch_size')),
      },
    };
    try {
      const job = await api('/api/jobs', { method: 'POST', body });
      $('train-status').textContent = `Train job ${job.id.slice(0, 8)} queued: ${job.params.name}.`;
      await pollRunning();
    } catch (err) {
      $('train-status').textContent = errorText(err);
    }
  });
}

async function main() {
  state.user = await requireUser();
  renderNav(state.user);
  loss = new LossCurve($('loss'), $('loss-empty'));
  success = new SuccessBars($('success'), $('success-empty'));
  runningLoss = new LossCurve($('running-loss'), $('running-loss-empty'));
  const tasks = await api('/api/tasks');
  $('task').append(...tasks.map((t) => new Option(t.name, t.name)));
  $('task').value = state.task;
  $('status').value = state.status;
  $('filters').addEventListener('change', async () => {
    state.task = $('task').value;
    state.status = $('status').value;
    history.replaceState(null, '', url());
    await loadList().catch((err) => { $('page-error').textContent = errorText(err); });
  });
  $('retire').addEventListener('click', retire);
  await loadList();
  if (state.policy) await select(state.policy);
  await setUpTraining();
  await pollRunning();
  setInterval(pollRunning, POLL_MS);
}

main().catch((err) => { $('page-error').textContent = errorText(err); });
