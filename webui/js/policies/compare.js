// Policies side by side: each one's newest evaluation — success rate with its 95 % Wilson
// interval, the rate of every subtask, median time to success — drawn with uPlot (vendored)
// and listed in a table.
//
// Importing this module mounts the comparison into the page's `#compare` element. The
// policies compared are those ticked in its list (by default the newest evaluated ones, or
// the ids of a `#compare=id1,id2` location hash); another module can ask for a set with
//   document.getElementById('compare').dispatchEvent(
//     new CustomEvent('compare', { detail: { ids: ['…', '…'] } }));
//
//   SuccessChart.whiskers → [{ index, x, y, low, high }] and SubtaskBars.bars →
//   [{ subtask, policy, left, top, width, height }] in canvas pixels, as drawn.

import uPlot from '../../vendor/uplot-1.6.32/uPlot.esm.js';
import { NewestLoad, api, errorText } from '../api.js';
import { Chart, FONT, GRID, INK, MUTED } from '../labelers/charts.js';

export const COLOURS = ['#2f6feb', '#1a7f37', '#b86e00', '#8250df', '#c62828', '#0a7ea4',
  '#6e7781', '#bf3989', '#4d2d00', '#116329', '#953800', '#0550ae'];
const MAX_COMPARED = 12;
const DEFAULT_COMPARED = 4;

function percentAxis(label) {
  return {
    stroke: MUTED, font: FONT, label, labelFont: FONT, labelSize: 18, size: 48,
    grid: { stroke: GRID, width: 1 }, ticks: { show: false },
    values: (u, splits) => splits.map((v) => `${Math.round(v)}%`),
  };
}

function categoryAxis(names) {
  return {
    stroke: INK, font: FONT, grid: { show: false }, ticks: { show: false },
    splits: () => names.map((_, i) => i),
    values: (u, splits) => splits.map((i) => names[i] ?? ''),
  };
}

const percent = (v) => (v === null || v === undefined ? '—' : `${(100 * v).toFixed(0)}%`);

// One dot per policy at its success rate, with a whisker over its 95 % interval.
export class SuccessChart extends Chart {
  constructor(element, empty) {
    super(element, empty, { height: 240 });
    this.whiskers = [];
  }

  // ``rows``: [{ name, colour, rate, low, high }] (rates in [0, 1]).
  update(rows, emptyText) {
    this.rows = rows;
    this.whiskers = [];
    if (!rows.length) {
      this._show(null, null, emptyText);
      return;
    }
    const xs = rows.map((_, i) => i);
    const opts = {
      legend: { show: false },
      cursor: { show: false },
      scales: { x: { time: false, range: [-0.5, rows.length - 0.5] }, y: { range: [0, 100] } },
      axes: [categoryAxis(rows.map((r) => r.name)), percentAxis('success')],
      series: [{}, { label: 'success', paths: () => null, points: { show: false } }],
      hooks: { draw: [(u) => this._draw(u)] },
    };
    this._show(opts, [xs, rows.map((r) => 100 * r.rate)]);
  }

  _draw(u) {
    const { ctx } = u;
    const px = uPlot.pxRatio;
    ctx.save();
    ctx.lineWidth = Math.max(1, 2 * px);
    this.whiskers = this.rows.map((r, index) => {
      const x = u.valToPos(index, 'x', true);
      const y = u.valToPos(100 * r.rate, 'y', true);
      const low = u.valToPos(100 * r.low, 'y', true);
      const high = u.valToPos(100 * r.high, 'y', true);
      ctx.strokeStyle = r.colour;
      ctx.fillStyle = r.colour;
      ctx.beginPath();
      ctx.moveTo(x, low);
      ctx.lineTo(x, high);
      for (const end of [low, high]) {
        ctx.moveTo(x - 6 * px, end);
        ctx.lineTo(x + 6 * px, end);
      }
      ctx.stroke();
      ctx.beginPath();
      ctx.arc(x, y, 5 * px, 0, 2 * Math.PI);
      ctx.fill();
      return { index, x, y, low, high };
    });
    ctx.restore();
  }
}

// Grouped bars: one group per subtask, one bar per policy.
export class SubtaskBars extends Chart {
  constructor(element, empty) {
    super(element, empty, { height: 240 });
    this.bars = [];
  }

  // ``subtasks``: names; ``rows``: [{ name, colour, rates: { subtask: rate | undefined } }].
  update(subtasks, rows, emptyText) {
    this.subtasks = subtasks;
    this.rows = rows;
    this.bars = [];
    if (!subtasks.length || !rows.length) {
      this._show(null, null, emptyText);
      return;
    }
    const xs = subtasks.map((_, i) => i);
    const opts = {
      legend: { show: false },
      cursor: { show: false },
      scales: { x: { time: false, range: [-0.5, subtasks.length - 0.5] }, y: { range: [0, 100] } },
      axes: [categoryAxis(subtasks), percentAxis('completed')],
      series: [{}, { label: 'completed', paths: () => null, points: { show: false } }],
      hooks: { draw: [(u) => this._draw(u)] },
    };
    this._show(opts, [xs, xs.map(() => null)]);
  }

  _draw(u) {
    const { ctx } = u;
    const group = 0.8;
    const share = group / this.rows.length;
    const bottom = u.valToPos(0, 'y', true);
    ctx.save();
    this.bars = [];
    this.subtasks.forEach((subtask, s) => {
      this.rows.forEach((row, p) => {
        const rate = row.rates[subtask];
        if (rate === undefined) return;
        const left = u.valToPos(s - group / 2 + p * share, 'x', true);
        const right = u.valToPos(s - group / 2 + (p + 1) * share, 'x', true);
        const top = u.valToPos(100 * rate, 'y', true);
        const width = Math.max(1, right - left - 2 * uPlot.pxRatio);
        ctx.fillStyle = row.colour;
        ctx.fillRect(left, top, width, bottom - top);
        this.bars.push({ subtask, policy: row.name, left, top, width, height: bottom - top });
      });
    });
    ctx.restore();
  }
}

function element(tag, attrs = {}, text = '') {
  const node = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs)) node.setAttribute(k, v);
  if (text) node.textContent = text;
  return node;
}

function hashIds() {
  const match = location.hash.match(/compare=([^&]+)/);
  return match ? decodeURIComponent(match[1]).split(',').filter(Boolean) : null;
}

export class Comparison {
  constructor(host) {
    this.host = host;
    host.replaceChildren();
    const head = element('div', { class: 'row' });
    head.append(element('h2', {}, 'Compare policies'), (this.note = element('span', { class: 'muted small' })));
    this.picker = element('fieldset', { class: 'compare-pick', 'aria-label': 'Policies to compare' });
    this.error = element('p', { class: 'error', role: 'alert' });
    this.warning = element('p', { class: 'muted small compare-seeds', hidden: '' });
    const charts = element('div', { class: 'compare-charts' });
    const successBox = element('div', { class: 'compare-chart' });
    successBox.append(element('h3', {}, 'Success rate, 95 % interval'));
    this.successEl = element('div', { class: 'qc-chart', id: 'compare-success', role: 'img', 'aria-label': 'Success rate of each policy with its 95 % Wilson interval' });
    this.successEmpty = element('p', { class: 'muted', hidden: '' });
    successBox.append(this.successEl, this.successEmpty);
    const subtaskBox = element('div', { class: 'compare-chart' });
    subtaskBox.append(element('h3', {}, 'Subtasks completed'));
    this.subtaskEl = element('div', { class: 'qc-chart', id: 'compare-subtasks', role: 'img', 'aria-label': 'Share of episodes that completed each subtask, per policy' });
    this.subtaskEmpty = element('p', { class: 'muted', hidden: '' });
    subtaskBox.append(this.subtaskEl, this.subtaskEmpty);
    charts.append(successBox, subtaskBox);
    this.table = element('table', { class: 'compare-table' });
    host.append(head, this.picker, this.error, this.warning, charts, this.table);
    this.success = new SuccessChart(this.successEl, this.successEmpty);
    this.subtaskBars = new SubtaskBars(this.subtaskEl, this.subtaskEmpty);
    this.policies = [];
    this.selected = [];
    this.loads = new NewestLoad();
    host.addEventListener('compare', (e) => this.select(e.detail?.ids || []));
    this.picker.addEventListener('change', () => {
      const ids = [...this.picker.querySelectorAll('input:checked')].map((i) => i.value);
      this.select(ids);
    });
  }

  async load() {
    try {
      const page = await api('/api/policies?limit=100');
      this.policies = page.items;
    } catch (err) {
      this.error.textContent = errorText(err);
      return;
    }
    const evaluated = this.policies.filter((p) => p.latest_evaluation).map((p) => p.id);
    await this.select(hashIds() || evaluated.slice(0, DEFAULT_COMPARED));
  }

  _renderPicker() {
    this.picker.replaceChildren(element('legend', {}, 'Compare'));
    if (!this.policies.length) {
      this.picker.append(element('span', { class: 'muted' }, 'No policies yet.'));
      return;
    }
    for (const p of this.policies) {
      const label = element('label', { class: 'compare-option' });
      const box = element('input', { type: 'checkbox', value: p.id });
      box.checked = this.selected.includes(p.id);
      box.disabled = !box.checked && this.selected.length >= MAX_COMPARED;
      const rate = p.latest_evaluation ? percent(p.latest_evaluation.success_rate) : 'not evaluated';
      label.append(box, ` ${p.name} `, element('span', { class: 'muted small' }, `${p.head}/${p.objective} · ${rate}`));
      this.picker.append(label);
    }
  }

  async select(ids) {
    this.selected = [...new Set(ids)].slice(0, MAX_COMPARED);
    this._renderPicker();
    this.error.textContent = '';
    const current = this.loads.start();
    if (!this.selected.length) {
      this.render({ items: [], subtasks: [], same_seeds: true });
      return;
    }
    try {
      const ids = this.selected.map(encodeURIComponent).join(',');
      const body = await api(`/api/policies/compare?ids=${ids}`);
      if (current()) this.render(body); // else a later tick asked for another set
    } catch (err) {
      if (current()) this.error.textContent = errorText(err);
    }
  }

  render(body) {
    this.body = body;
    const rows = body.items.map((item, i) => ({ ...item, colour: COLOURS[i % COLOURS.length] }));
    const evaluated = rows.filter((r) => r.evaluation);
    const emptyText = rows.length ? 'None of these policies has been evaluated yet.' : 'Tick policies to compare.';
    this.success.update(
      evaluated.map((r) => ({ name: r.name, colour: r.colour, rate: r.evaluation.success_rate, low: r.evaluation.ci_low, high: r.evaluation.ci_high })),
      emptyText,
    );
    this.subtaskBars.update(
      body.subtasks,
      evaluated.map((r) => ({ name: r.name, colour: r.colour, rates: r.evaluation.subtask_rates })),
      emptyText,
    );
    this.note.textContent = rows.length ? `${evaluated.length} of ${rows.length} evaluated` : '';
    this.warning.hidden = body.same_seeds;
    this.warning.textContent = body.same_seeds ? '' : 'These evaluations rolled out different seeds: compare with care.';
    this._renderTable(rows, body.subtasks);
  }

  _renderTable(rows, subtasks) {
    const head = element('tr');
    for (const name of ['Policy', 'Head / objective', 'Episodes', 'Success', '95 % interval', 'Median time', ...subtasks]) {
      head.append(element('th', { scope: 'col' }, name));
    }
    const thead = element('thead');
    thead.append(head);
    const tbody = element('tbody');
    for (const r of rows) {
      const e = r.evaluation;
      const tr = element('tr', { 'data-policy': r.id });
      const name = element('th', { scope: 'row' });
      const swatch = element('span', { class: 'swatch' });
      swatch.style.background = r.colour; // CSSOM, not a style attribute: the CSP allows it
      name.append(swatch, ` ${r.name}`);
      tr.append(name, element('td', {}, `${r.head} / ${r.objective}`));
      if (!e) {
        tr.append(element('td', { colspan: String(4 + subtasks.length), class: 'muted' }, 'not evaluated'));
      } else {
        tr.append(
          element('td', {}, `${e.successes} / ${e.episodes}`),
          element('td', { class: 'rate' }, percent(e.success_rate)),
          element('td', {}, `${percent(e.ci_low)} – ${percent(e.ci_high)}`),
          element('td', {}, e.median_success_s === null ? '—' : `${e.median_success_s.toFixed(1)} s`),
          ...subtasks.map((s) => element('td', {}, percent(e.subtask_rates[s]))),
        );
      }
      tbody.append(tr);
    }
    this.table.replaceChildren(thead, tbody);
  }
}

function linkStyles() {
  if (document.querySelector('link[href="/static/compare.css"]')) return;
  const link = element('link', { rel: 'stylesheet', href: '/static/compare.css' });
  document.head.append(link);
}

export function mountComparison(host) {
  linkStyles();
  const comparison = new Comparison(host);
  host.dataset.mounted = 'true';
  comparison.load();
  return comparison;
}

const host = document.getElementById('compare');
if (host && !host.dataset.mounted) mountComparison(host);
