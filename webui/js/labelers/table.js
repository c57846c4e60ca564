// The labeler table of the quality-control page: one row per labeler, columns grouped as
// labels, pace, gold agreement and agreement with others, sortable by any column.
//
//   const table = new LabelerTable(tableElement, { onPick: (row) => …, onSort: () => … });
//   table.update(stats.labelers, kindsShown);
//   table.sortBy('labels_per_hour');   // again: the other way
//
// Empty values (no gold labeled, fewer than two submissions) sort last either way.

import { formatDuration } from '../api.js';
import { KINDS } from '../label/common.js';
import { agreementBand } from './charts.js';

export const GOLD_KINDS = ['mcq', 'quality', 'thumbs', 'markers'];
export const ALL_KINDS = [...GOLD_KINDS, 'comparison'];
// Short header names: the table is wide.
const SHORT = { mcq: 'Rubric', quality: 'Quality', thumbs: 'Thumbs', markers: 'Markers', comparison: 'Pairs' };

export function totalLabels(row) {
  return ALL_KINDS.reduce((sum, kind) => sum + (row.labels[kind] || 0), 0);
}

export function percent(value) {
  return value === null || value === undefined ? '—' : `${Math.round(100 * value)}%`;
}

function sinceText(iso) {
  if (!iso) return '—';
  const s = (Date.now() - Date.parse(iso)) / 1000;
  if (s < 90) return 'just now';
  if (s < 5400) return `${Math.round(s / 60)} min ago`;
  if (s < 36 * 3600) return `${Math.round(s / 3600)} h ago`;
  return new Date(iso).toLocaleDateString();
}

// Every column: key (for sorting and tests), group, header, the sort value of a row, and
// how its cell reads.
function columns(kinds) {
  const cols = [{
    key: 'labeler', group: '', header: 'Labeler', title: 'click a name for their recent labels',
    value: (r) => r.username.toLowerCase(), ascending: true,
  }];
  cols.push({
    key: 'labels.total', group: 'Labels', header: 'All', num: true,
    value: totalLabels, title: 'current labels of every kind',
  });
  for (const kind of kinds) {
    cols.push({
      key: `labels.${kind}`, group: 'Labels', header: SHORT[kind], title: KINDS[kind], num: true,
      value: (r) => r.labels[kind],
    });
  }
  cols.push(
    {
      key: 'labels_per_hour', group: 'Pace', header: 'Per hour', num: true,
      title: 'labels per hour of active time (breaks over 10 min left out)',
      value: (r) => r.labels_per_hour, text: (v) => (v == null ? '—' : v.toFixed(1)),
    },
    {
      key: 'median_seconds_per_label', group: 'Pace', header: 'Median', num: true,
      title: 'median time on one label, as the labeling page measured it',
      value: (r) => r.median_seconds_per_label, text: (v) => (v == null ? '—' : formatDuration(v)),
    },
  );
  for (const kind of kinds.filter((k) => GOLD_KINDS.includes(k))) {
    cols.push({
      key: `gold.${kind}`, group: 'Agreement with gold', header: SHORT[kind], title: KINDS[kind],
      num: true, agreement: true, value: (r) => r.gold_agreement[kind],
      items: (r) => r.gold_items[kind],
    });
  }
  for (const kind of kinds) {
    cols.push({
      key: `peer.${kind}`, group: 'Agreement with others', header: SHORT[kind], title: KINDS[kind],
      num: true, agreement: true, value: (r) => r.peer_agreement[kind],
    });
  }
  cols.push({
    key: 'last_label_at', group: '', header: 'Last label', num: true,
    value: (r) => (r.last_label_at ? Date.parse(r.last_label_at) : null),
    text: (v, r) => sinceText(r.last_label_at),
  });
  return cols;
}

function compare(a, b) {
  return typeof a === 'string' ? a.localeCompare(b) : a - b;
}

export class LabelerTable {
  constructor(table, { onPick = () => {}, onSort = () => {}, labelerHref = () => '#' } = {}) {
    this.table = table;
    this.onPick = onPick;
    this.onSort = onSort;
    this.labelerHref = labelerHref;
    this.rows = [];
    this.cols = columns(ALL_KINDS);
    this.sort = { key: 'labels.total', descending: true };
    this.selected = null;
  }

  update(rows, kinds) {
    this.rows = rows;
    this.cols = columns(kinds);
    if (!this.cols.some((c) => c.key === this.sort.key)) this.sort = { key: 'labels.total', descending: true };
    this._renderHead();
    this._renderBody();
  }

  // Sort by ``key``: a new column starts high to low (names A to Z), the same one turns.
  sortBy(key) {
    const col = this.cols.find((c) => c.key === key);
    if (!col) return;
    this.sort = this.sort.key === key
      ? { key, descending: !this.sort.descending }
      : { key, descending: !col.ascending };
    this._renderHead();
    this._renderBody();
    this.onSort();
  }

  select(labelerId) {
    this.selected = labelerId;
    for (const tr of this.table.tBodies[0].rows) {
      tr.classList.toggle('selected', tr.dataset.labeler === String(labelerId));
    }
  }

  // The rows in the order shown.
  get sorted() {
    const col = this.cols.find((c) => c.key === this.sort.key);
    const sign = this.sort.descending ? -1 : 1;
    return [...this.rows].sort((a, b) => {
      const va = col.value(a);
      const vb = col.value(b);
      if (va == null || vb == null) {
        if (va == null && vb == null) return a.username.localeCompare(b.username);
        return va == null ? 1 : -1; // empty last, either way
      }
      return sign * compare(va, vb) || a.username.localeCompare(b.username);
    });
  }

  _renderHead() {
    const head = this.table.tHead;
    const groups = document.createElement('tr');
    groups.className = 'groups';
    const names = document.createElement('tr');
    let last = null;
    for (const col of this.cols) {
      const start = col.group !== last;
      if (start) {
        const th = document.createElement('th');
        th.textContent = col.group;
        groups.append(th);
        last = col.group;
      } else {
        groups.lastChild.colSpan += 1;
      }
      const th = document.createElement('th');
      th.className = 'sortable';
      if (col.num) th.classList.add('num');
      if (start && col.group) th.classList.add('group-start');
      th.dataset.col = col.key;
      th.title = col.title || '';
      if (col.key === this.sort.key) th.setAttribute('aria-sort', this.sort.descending ? 'descending' : 'ascending');
      const button = document.createElement('button');
      button.type = 'button';
      button.textContent = col.header;
      button.addEventListener('click', () => this.sortBy(col.key));
      th.append(button);
      names.append(th);
    }
    head.replaceChildren(groups, names);
  }

  _cell(tr, col, row, start) {
    const td = tr.insertCell();
    td.dataset.col = col.key;
    if (start && col.group) td.classList.add('group-start');
    const value = col.value(row);
    if (col.key === 'labeler') {
      const a = document.createElement('a');
      a.href = this.labelerHref(row);
      a.textContent = row.username;
      a.className = 'labeler-link';
      a.addEventListener('click', (event) => {
        if (event.button !== 0 || event.ctrlKey || event.metaKey || event.shiftKey) return;
        event.preventDefault();
        this.onPick(row);
      });
      td.append(a);
      return;
    }
    td.className = [td.className, 'num'].filter(Boolean).join(' ');
    td.dataset.value = value == null ? '' : String(value);
    if (col.agreement) {
      td.textContent = percent(value);
      const band = agreementBand(value);
      if (band) td.classList.add(`agree-${band}`);
      if (col.items && value != null) {
        const items = document.createElement('span');
        items.className = 'items';
        items.textContent = `(${col.items(row)})`;
        td.append(items);
        td.title = `${col.items(row)} gold item(s) labeled`;
      }
      return;
    }
    td.textContent = col.text ? col.text(value, row) : String(value ?? '—');
    if (col.key === 'labels.total') td.title = `${row.submissions} submitted, replaced ones included`;
  }

  _renderBody() {
    const body = this.table.tBodies[0];
    body.replaceChildren();
    for (const row of this.sorted) {
      const tr = body.insertRow();
      tr.dataset.labeler = String(row.labeler_id);
      tr.classList.toggle('selected', row.labeler_id === this.selected);
      let last = null;
      for (const col of this.cols) {
        this._cell(tr, col, row, col.group !== last);
        last = col.group;
      }
    }
    if (!this.rows.length) {
      const td = body.insertRow().insertCell();
      td.colSpan = this.cols.length;
      td.className = 'muted';
      td.textContent = 'No labelers yet: accounts with the labeler role appear here.';
    }
  }
}
