// The labeler's subtask markers on a labeling page: one per subtask of the task at most,
// starting from the labeler's previous set, else the tutor's, else the simulator's. The
// originals stay on the timeline (◆ tutor, ● detected); the labeler's set is the "yours"
// layer (■, the selected one highlighted) and a table row per subtask.
//
//   const markers = new MarkersEditor(table, timeline, player, task.subtasks, () => refresh());
//   markers.select(+1);   // the next subtask row; jumps to its marker
//   markers.add();        // a marker now, for the selected subtask if it has none, else the
//                         // first subtask without one
//   markers.place();      // the selected marker to the current time
//   markers.remove();     // deletes the selected marker
//   markers.body() → {markers: [{index, name, t_s}]}

import { formatTime } from '../replay/timeline.js';

export const LAYER = 'yours';

// The recorded markers by subtask index: the first of each index, named as the task names it.
function byIndex(markers, subtasks) {
  const out = new Map();
  for (const m of markers) {
    const index = subtasks.includes(m.name) ? subtasks.indexOf(m.name) : m.index;
    if (Number.isInteger(index) && index >= 0 && index < subtasks.length && !out.has(index)) {
      out.set(index, m.t_s);
    }
  }
  return out;
}

export class MarkersEditor {
  constructor(table, timeline, player, subtasks, onChange) {
    this.table = table;
    this.timeline = timeline;
    this.player = player;
    this.subtasks = subtasks;
    this.onChange = onChange;
    const recorded = player.replay.header.markers;
    this.tutor = byIndex(recorded.tutor, subtasks);
    this.sim = byIndex(recorded.sim, subtasks);
    this.times = new Map(this.tutor.size ? this.tutor : this.sim);
    this.selected = null;
    this.touched = false;
    this._render();
  }

  get count() { return this.times.size; }

  // The previous label's set replaces the starting one.
  load(markers) {
    this.times = new Map(markers.map((m) => [m.index, m.t_s]));
    this._render();
  }

  // Selects the subtask `delta` rows on (from none: the first or the last) and jumps to
  // its marker, if it has one.
  select(delta) {
    const n = this.subtasks.length;
    if (!n) return;
    const next = this.selected === null
      ? (delta > 0 ? 0 : n - 1)
      : Math.max(0, Math.min(n - 1, this.selected + delta));
    this.selectIndex(next);
  }

  selectIndex(index) {
    this.selected = index;
    if (this.times.has(index)) this.player.seek(this.times.get(index));
    this._render();
  }

  // Returns the subtask index marked, or null when every subtask has a marker already.
  add() {
    let index = this.selected !== null && !this.times.has(this.selected) ? this.selected : null;
    if (index === null) index = this.subtasks.findIndex((_, i) => !this.times.has(i));
    if (index < 0) return null;
    this.selected = index;
    this._set(index, this._now());
    return index;
  }

  // Moves (or sets) the selected subtask's marker to the current time; null with none selected.
  place() {
    if (this.selected === null) return null;
    this._set(this.selected, this._now());
    return this.selected;
  }

  // Deletes the selected marker; null when the selected subtask has none.
  remove() {
    if (this.selected === null || !this.times.has(this.selected)) return null;
    this.times.delete(this.selected);
    this._changed();
    return this.selected;
  }

  name(index) { return this.subtasks[index] ?? `subtask ${index + 1}`; }

  body() {
    const markers = [...this.times.entries()].sort((a, b) => a[0] - b[0])
      .map(([index, t_s]) => ({ index, name: this.subtasks[index], t_s }));
    return { markers };
  }

  // The time of the frame on screen (while playing, the clock runs between frames).
  _now() { return this.player.frameTime(this.player.frame); }

  _set(index, t) {
    this.times.set(index, t);
    this._changed();
  }

  _changed() {
    this.touched = true;
    this._render();
    this.onChange();
  }

  _render() {
    const layer = [...this.times.entries()].map(([index, t_s]) => ({
      index, name: this.name(index), t_s, selected: index === this.selected,
    }));
    this.timeline.setMarkers(LAYER, layer);
    const body = this.table.tBodies[0];
    body.replaceChildren();
    this.subtasks.forEach((name, index) => {
      const row = body.insertRow();
      row.dataset.index = String(index);
      row.classList.toggle('selected', index === this.selected);
      row.setAttribute('aria-selected', String(index === this.selected));
      row.insertCell().textContent = `${index + 1} · ${name}`;
      const mine = row.insertCell();
      mine.className = 'num marker-yours';
      mine.textContent = this.times.has(index) ? formatTime(this.times.get(index)) : '—';
      for (const source of [this.tutor, this.sim]) {
        const cell = row.insertCell();
        cell.className = 'num muted';
        cell.textContent = source.has(index) ? formatTime(source.get(index)) : '—';
      }
      row.addEventListener('click', () => this.selectIndex(index));
    });
  }
}
