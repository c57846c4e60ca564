// Thumbs events of a labeling page: up or down at an episode time, each with an optional
// note, drawn on the timeline (▲ / ▼) and listed in the panel (click a time to go there).
//
//   const thumbs = new ThumbsEditor(list, timeline, player, () => refresh());
//   thumbs.add(false);        // ▼ at the frame shown (a repeat there is ignored)
//   thumbs.near(t); thumbs.remove(event); thumbs.editNote(event)
//   thumbs.body() → {events: [{t_s, up, note}]}

import { formatTime } from '../replay/timeline.js';

// How close to the cursor a thumb must be for C and X to act on it [s].
export const NEAR_S = 0.5;
const MAX_EVENTS = 200;
const MAX_NOTE = 200;

export class ThumbsEditor {
  constructor(list, timeline, player, onChange) {
    this.list = list;
    this.timeline = timeline;
    this.player = player;
    this.onChange = onChange;
    this.events = [];
    this.touched = false;
  }

  // Adds a thumb at the current time; the same thumb there again is ignored, the opposite
  // one replaces it. Returns the event, or null when the set is full.
  add(up) {
    // The time of the frame on screen (while playing, the clock runs between frames).
    const frame = this.player.frame;
    const t = this.player.frameTime(frame);
    const same = this.events.find((e) => this.player.replay.frameAt(e.t_s) === frame);
    if (same && same.up === up) return same;
    if (same) {
      same.up = up;
    } else {
      if (this.events.length >= MAX_EVENTS) return null;
      this.events.push({ t_s: t, up, note: '' });
      this.events.sort((a, b) => a.t_s - b.t_s);
    }
    this._changed();
    return same || this.events.find((e) => e.t_s === t);
  }

  // The thumb nearest to t [s] within NEAR_S, or null.
  near(t) {
    let best = null;
    for (const e of this.events) {
      if (Math.abs(e.t_s - t) <= NEAR_S && (!best || Math.abs(e.t_s - t) < Math.abs(best.t_s - t))) best = e;
    }
    return best;
  }

  remove(event) {
    this.events = this.events.filter((e) => e !== event);
    this._changed();
  }

  // Puts the keyboard in the thumb's note field; Enter or Escape gives it back.
  editNote(event) {
    const i = this.events.indexOf(event);
    const input = this.list.querySelectorAll('input.thumb-note')[i];
    if (input) input.focus();
  }

  load(events) {
    this.events = events.map((e) => ({ t_s: e.t_s, up: e.up, note: e.note || '' }));
    this._render();
  }

  body() {
    return { events: this.events.map((e) => ({ t_s: e.t_s, up: e.up, note: e.note.trim() })) };
  }

  _changed() {
    this.touched = true;
    this._render();
    this.onChange();
  }

  _render() {
    this.timeline.setThumbs(this.events);
    this.list.replaceChildren(...this.events.map((event) => this._item(event)));
    if (!this.events.length) {
      const li = document.createElement('li');
      li.className = 'muted small';
      li.textContent = 'None yet: U or D marks the moment on screen.';
      this.list.append(li);
    }
  }

  _item(event) {
    const li = document.createElement('li');
    li.className = `thumb ${event.up ? 'thumb-up' : 'thumb-down'}`;
    li.dataset.t = String(event.t_s);
    const go = document.createElement('button');
    go.type = 'button';
    go.className = 'link thumb-time';
    go.textContent = `${event.up ? '▲' : '▼'} ${formatTime(event.t_s)}`;
    go.title = 'Go to this moment';
    go.addEventListener('click', () => this.player.seek(event.t_s));
    const note = document.createElement('input');
    note.type = 'text';
    note.className = 'thumb-note';
    note.maxLength = MAX_NOTE;
    note.placeholder = 'note (optional, C)';
    note.value = event.note;
    note.setAttribute('aria-label', `Note on the thumb at ${formatTime(event.t_s)}`);
    note.addEventListener('input', () => {
      event.note = note.value;
      this.touched = true;
      this.onChange();
    });
    note.addEventListener('change', () => this.timeline.setThumbs(this.events));
    note.addEventListener('keydown', (e) => {
      if (e.key === 'Enter' || e.key === 'Escape') {
        e.preventDefault();
        e.stopPropagation();
        note.blur();
      }
    });
    const remove = document.createElement('button');
    remove.type = 'button';
    remove.className = 'quiet thumb-remove';
    remove.textContent = '×';
    remove.title = 'Remove this thumb (X at its time)';
    remove.addEventListener('click', () => this.remove(event));
    li.append(go, note, remove);
    return li;
  }
}
