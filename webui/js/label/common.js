// What the labeling pages share: the label kinds, where the next item of a queue is, the
// time spent on an item, and the key legend that `?` shows and hides.

import { api } from '../api.js';

// The label kinds in queue order, with the names the pages show.
export const KINDS = {
  mcq: 'Rubric',
  quality: 'Quality',
  thumbs: 'Thumbs',
  markers: 'Subtask markers',
  comparison: 'Comparison',
};

export const EPISODE_KINDS = ['mcq', 'quality', 'thumbs', 'markers'];

// The longest time one item may report [s] (the API refuses more).
export const MAX_SECONDS = 3600;

export function episodeUrl(episodeId, kind) {
  const query = kind ? `?kind=${encodeURIComponent(kind)}` : '';
  return `/label/episode/${encodeURIComponent(episodeId)}${query}`;
}

export function compareUrl(task) {
  return `/label/compare?task=${encodeURIComponent(task)}`;
}

// Back home after a queue ran out, which the home page says.
export function emptyQueueUrl(task, kind) {
  return `/label?empty=${encodeURIComponent(task)}&kind=${encodeURIComponent(kind)}`;
}

// The page of the next item in a queue, or null when nothing is left for the caller
// (404 nothing_to_label); other errors are thrown.
export async function nextItemUrl(task, kind) {
  if (kind === 'comparison') return compareUrl(task);
  try {
    const item = await api(`/api/label/next?task=${encodeURIComponent(task)}&kind=${encodeURIComponent(kind)}`);
    return episodeUrl(item.episode_id, kind);
  } catch (err) {
    if (err.code === 'nothing_to_label') return null;
    throw err;
  }
}

// Seconds spent on an item while its page was visible (a tab left in the background, or a
// laptop asleep, does not count).
export class ActiveTimer {
  constructor() {
    this.restart();
    document.addEventListener('visibilitychange', () => {
      if (document.hidden) this._bank();
      else this._since = performance.now();
    });
  }

  restart() {
    this._banked = 0;
    this._since = document.hidden ? null : performance.now();
  }

  _bank() {
    if (this._since !== null) this._banked += performance.now() - this._since;
    this._since = null;
  }

  get seconds() {
    const running = this._since === null ? 0 : performance.now() - this._since;
    return Math.min(MAX_SECONDS, (this._banked + running) / 1000);
  }
}

const LEGEND_KEY = 'dfactory.label.legend';

// The key legend: shown unless the labeler hid it (remembered), toggled by `?`.
export function keyLegend(element) {
  const show = (visible) => {
    element.hidden = !visible;
    try { localStorage.setItem(LEGEND_KEY, visible ? 'shown' : 'hidden'); } catch { /* private mode */ }
  };
  let stored = null;
  try { stored = localStorage.getItem(LEGEND_KEY); } catch { /* private mode */ }
  element.hidden = stored === 'hidden';
  return { toggle: () => show(element.hidden), hide: () => show(false) };
}

// A short reading of one label's answer, for lists.
export function answerText(label) {
  const p = label.payload;
  switch (label.kind) {
    case 'mcq': return `score ${p.score.toFixed(1)} / 10`;
    case 'quality': return p.quality;
    case 'thumbs': {
      const up = p.events.filter((e) => e.up).length;
      return `${up} ▲ · ${p.events.length - up} ▼`;
    }
    case 'markers': return `${p.markers.length} marker${p.markers.length === 1 ? '' : 's'}`;
    case 'comparison': return { left: 'left better', right: 'right better', tie: "can't tell" }[p.winner];
    default: return '';
  }
}

// Moves the keyboard focus off whatever has it, so the page's keys act at once (a button
// keeps focus after a click, and Space or Enter would press it again).
export function releaseFocus() {
  const active = document.activeElement;
  if (active instanceof HTMLElement && active !== document.body) active.blur();
}

// Every button's click gives the focus back to the page.
export function keepKeysOnPage(root = document) {
  root.addEventListener('click', (event) => {
    const button = event.target instanceof Element ? event.target.closest('button') : null;
    if (button) button.blur();
  });
}
