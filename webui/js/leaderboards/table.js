// A table sortable by any column, for the leaderboards.
//
//   const table = new SortableTable(tableElement, columns, {
//     rowKey: (row) => `${row.tutor_id}:${row.task}`,
//     sort: { key: 'mean_reward', descending: true },
//     empty: 'No tutor has an episode yet.',
//     onSort: () => …,
//   });
//   table.update(rows);
//   table.sortBy('success_rate');   // again: the other way
//
// A column is { key, header, title?, num?, ascending? (a new sort starts A→Z), value(row)
// (the sort value; null/undefined sort last either way), render?(td, row, value) }.
// Rows carry `data-key`, cells `data-col` and `data-value`, so tests and styles find them.

function compare(a, b) {
  return typeof a === 'string' ? a.localeCompare(b) : a - b;
}

export class SortableTable {
  constructor(table, columns, { rowKey, sort, empty = 'Nothing yet.', onSort = () => {}, rowClass = () => '' }) {
    this.table = table;
    this.columns = columns;
    this.rowKey = rowKey;
    this.sort = sort;
    this.emptyText = empty;
    this.onSort = onSort;
    this.rowClass = rowClass;
    this.rows = [];
    this.pinned = [];
  }

  // ``rows`` sort; ``pinned`` rows (the task medians) stay below them, in their order.
  update(rows, pinned = []) {
    this.rows = rows;
    this.pinned = pinned;
    this._renderHead();
    this._renderBody();
  }

  sortBy(key) {
    const col = this.columns.find((c) => c.key === key);
    if (!col) return;
    this.sort = this.sort.key === key
      ? { key, descending: !this.sort.descending }
      : { key, descending: !col.ascending };
    this._renderHead();
    this._renderBody();
    this.onSort();
  }

  // The rows in the order shown (pinned ones left out).
  get sorted() {
    const col = this.columns.find((c) => c.key === this.sort.key);
    const sign = this.sort.descending ? -1 : 1;
    return [...this.rows].sort((a, b) => {
      const va = col.value(a);
      const vb = col.value(b);
      const tie = compare(this.rowKey(a), this.rowKey(b));
      if (va == null || vb == null) {
        if (va == null && vb == null) return tie;
        return va == null ? 1 : -1; // empty last, either way
      }
      return sign * compare(va, vb) || tie;
    });
  }

  _renderHead() {
    const tr = document.createElement('tr');
    for (const col of this.columns) {
      const th = document.createElement('th');
      th.className = 'sortable';
      if (col.num) th.classList.add('num');
      th.dataset.col = col.key;
      th.title = col.title || '';
      if (col.key === this.sort.key) th.setAttribute('aria-sort', this.sort.descending ? 'descending' : 'ascending');
      if (col.sortable === false) {
        th.textContent = col.header;
        th.classList.remove('sortable');
      } else {
        const button = document.createElement('button');
        button.type = 'button';
        button.textContent = col.header;
        button.addEventListener('click', () => this.sortBy(col.key));
        th.append(button);
      }
      tr.append(th);
    }
    this.table.tHead.replaceChildren(tr);
  }

  _renderRow(body, row, extraClass) {
    const tr = body.insertRow();
    tr.dataset.key = this.rowKey(row);
    const cls = [this.rowClass(row), extraClass].filter(Boolean).join(' ');
    if (cls) tr.className = cls;
    for (const col of this.columns) {
      const td = tr.insertCell();
      td.dataset.col = col.key;
      if (col.num) td.classList.add('num');
      const value = col.value(row);
      td.dataset.value = value == null ? '' : String(value);
      if (col.render) col.render(td, row, value);
      else td.textContent = value == null ? '—' : String(value);
    }
  }

  _renderBody() {
    const body = this.table.tBodies[0];
    body.replaceChildren();
    for (const row of this.sorted) this._renderRow(body, row, '');
    for (const row of this.pinned) this._renderRow(body, row, 'pinned');
    if (!this.rows.length) {
      const td = body.insertRow(0).insertCell();
      td.colSpan = this.columns.length;
      td.className = 'muted';
      td.textContent = this.emptyText;
    }
  }
}
