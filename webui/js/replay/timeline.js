// The replay's timeline: what happened when, and a scrub bar.
//
//   const timeline = new Timeline(container, player);
//   timeline.setThumbs([{ t_s: 12.3, up: false, note: 'drops the cube' }]);
//   timeline.setMarkers('label', [{ index: 0, name: 'grasp', t_s: 4.2 }]);  // extra layer
//   new Timeline(container, player, { recordedMarkers: false });  // blind: no tutor/sim row
//
// Drawn in SVG, one element per item (class `tl-<kind>`, `data-t` its time in s), so items
// can be styled, hovered (each has a <title>) and found by tests. From top to bottom:
// subtask markers (the tutor's ◆, the simulator's ●; extra layers ■ just below them, so a
// labeler's copy of a marker does not hide the original), the track with the
// interventions shaded and the outcome flag at its end, thumbs ▲ up / ▼ down, a time axis.
// A vertical cursor follows the player; click or drag anywhere to scrub.

const SVG = 'http://www.w3.org/2000/svg';
const PAD_X = 14;
const HEIGHT = 92;
const ROWS = { markers: 14, layers: 26, track: 38, thumbs: 60, axis: 80 };

function el(name, attrs = {}, parent = null) {
  const node = document.createElementNS(SVG, name);
  for (const [key, value] of Object.entries(attrs)) node.setAttribute(key, String(value));
  if (parent) parent.append(node);
  return node;
}

function titled(node, text) {
  el('title', {}, node).textContent = text;
  return node;
}

export function formatTime(t) {
  const sign = t < 0 ? '-' : '';
  const abs = Math.abs(t);
  const m = Math.floor(abs / 60);
  const s = abs - 60 * m;
  return `${sign}${m}:${s.toFixed(2).padStart(5, '0')}`;
}

// Intervention bands [[start, end]] from start/end events (an open one runs to `end`).
export function interventionSpans(events, end) {
  const spans = [];
  let open = null;
  for (const e of events) {
    if (e.kind !== 'intervention') continue;
    const phase = e.data?.phase ?? e.data?.state;
    const starts = phase === 'start' || phase === 'begin' || e.data?.active === true;
    if (starts && open === null) open = e.t_s;
    else if (!starts && open !== null) { spans.push([open, e.t_s]); open = null; }
  }
  if (open !== null) spans.push([open, end]);
  return spans;
}

export class Timeline extends EventTarget {
  constructor(container, player, { recordedMarkers = true } = {}) {
    super();
    this.container = container;
    this.player = player;
    this.recordedMarkers = recordedMarkers;
    this.thumbs = [];
    this.layers = {};
    this.svg = el('svg', { class: 'timeline', height: HEIGHT, role: 'slider', tabindex: '-1' });
    this.svg.setAttribute('aria-label', 'Episode time');
    container.append(this.svg);
    this._wireScrub();
    player.addEventListener('timeupdate', () => this._moveCursor());
    player.addEventListener('loaded', () => this.redraw());
    this._observer = new ResizeObserver(() => this.redraw());
    this._observer.observe(container);
    if (player.replay) this.redraw();
  }

  // Thumbs events [{t_s, up, note}] (replaces the ones shown).
  setThumbs(events) {
    this.thumbs = [...events];
    this.redraw();
  }

  // An extra marker layer (e.g. a labeler's corrected markers): [{index, name, t_s}]; a
  // marker with `selected: true` is drawn with the class `tl-selected`.
  setMarkers(layer, markers) {
    this.layers[layer] = [...markers];
    this.redraw();
  }

  get width() { return Math.max(120, this.container.clientWidth); }

  // x in px of time t, and back.
  x(t) {
    const { start, end } = this._range();
    const span = end - start || 1;
    return PAD_X + ((t - start) / span) * (this.width - 2 * PAD_X);
  }

  timeAt(x) {
    const { start, end } = this._range();
    const f = Math.min(1, Math.max(0, (x - PAD_X) / (this.width - 2 * PAD_X)));
    return start + f * (end - start);
  }

  _range() {
    return { start: this.player.startTime, end: this.player.duration };
  }

  redraw() {
    const replay = this.player.replay;
    const svg = this.svg;
    svg.replaceChildren();
    svg.setAttribute('width', this.width);
    svg.setAttribute('viewBox', `0 0 ${this.width} ${HEIGHT}`);
    if (!replay) return;
    const { start, end } = this._range();
    const header = replay.header;
    svg.setAttribute('aria-valuemin', start.toFixed(2));
    svg.setAttribute('aria-valuemax', end.toFixed(2));
    el('rect', {
      class: 'tl-track', x: PAD_X, y: ROWS.track - 5, width: this.width - 2 * PAD_X, height: 10, rx: 3,
    }, svg);
    this.played = el('rect', { class: 'tl-played', x: PAD_X, y: ROWS.track - 5, width: 0, height: 10, rx: 3 }, svg);
    for (const [a, b] of interventionSpans(header.events, end)) {
      titled(el('rect', {
        class: 'tl-intervention', 'data-t': a, x: this.x(a), y: ROWS.track - 9,
        width: Math.max(2, this.x(b) - this.x(a)), height: 18,
      }, svg), `intervention ${formatTime(a)}–${formatTime(b)}`);
    }
    this._axis(start, end);
    const recorded = this.recordedMarkers
      ? [['tutor', header.markers.tutor], ['sim', header.markers.sim]] : [];
    const groups = [...recorded, ...Object.entries(this.layers)];
    groups.forEach(([source, markers]) => {
      for (const m of markers) this._marker(source, m);
    });
    for (const thumb of this.thumbs) this._thumb(thumb);
    this._outcome(header, end);
    this.cursor = el('line', { class: 'tl-cursor', y1: 2, y2: ROWS.axis - 8 }, svg);
    this._moveCursor();
  }

  _axis(start, end) {
    const span = end - start;
    const step = [1, 2, 5, 10, 15, 30, 60, 120, 300].find((s) => span / s <= 12) || 600;
    for (let t = Math.ceil(start / step) * step; t <= end + 1e-9; t += step) {
      const x = this.x(t);
      el('line', { class: 'tl-tick', x1: x, x2: x, y1: ROWS.axis - 9, y2: ROWS.axis - 6 }, this.svg);
      const label = el('text', { class: 'tl-label', x, y: ROWS.axis + 5, 'text-anchor': 'middle' }, this.svg);
      label.textContent = step >= 60 ? `${t / 60} min` : `${t} s`;
    }
  }

  _marker(source, marker) {
    const x = this.x(marker.t_s);
    const y = source === 'tutor' || source === 'sim' ? ROWS.markers : ROWS.layers;
    let shape;
    if (source === 'tutor') {
      shape = el('path', { d: `M${x} ${y - 7} L${x + 6} ${y} L${x} ${y + 7} L${x - 6} ${y} Z` });
    } else if (source === 'sim') {
      shape = el('circle', { cx: x, cy: y, r: 5.5 });
    } else {
      shape = el('rect', { x: x - 4, y: y - 4, width: 8, height: 8 });
    }
    shape.setAttribute('class', `tl-marker tl-marker-${source}${marker.selected ? ' tl-selected' : ''}`);
    shape.setAttribute('data-t', marker.t_s);
    shape.setAttribute('data-source', source);
    const who = { tutor: 'tutor', sim: 'detected' }[source] || source;
    const name = marker.name || `subtask ${marker.index + 1}`;
    titled(shape, `${name} (${who}) at ${formatTime(marker.t_s)}`);
    this.svg.append(shape);
  }

  _thumb(thumb) {
    const x = this.x(thumb.t_s);
    const y = ROWS.thumbs;
    const d = thumb.up
      ? `M${x} ${y - 7} L${x + 7} ${y + 6} L${x - 7} ${y + 6} Z`
      : `M${x} ${y + 7} L${x + 7} ${y - 6} L${x - 7} ${y - 6} Z`;
    const shape = el('path', { d, class: `tl-thumb ${thumb.up ? 'tl-thumb-up' : 'tl-thumb-down'}`, 'data-t': thumb.t_s }, this.svg);
    const note = thumb.note ? `: ${thumb.note}` : '';
    titled(shape, `${thumb.up ? '▲ up' : '▼ down'} at ${formatTime(thumb.t_s)}${note}`);
  }

  _outcome(header, end) {
    const events = header.events.filter((e) => e.kind === 'outcome');
    const outcome = header.outcome ?? events.at(-1)?.data?.outcome;
    if (!outcome) return;
    const t = events.length ? events.at(-1).t_s : end;
    const x = this.x(t);
    const y = ROWS.track;
    const flag = el('g', { class: `tl-outcome tl-outcome-${outcome}`, 'data-t': t }, this.svg);
    el('line', { x1: x, x2: x, y1: y - 14, y2: y + 8 }, flag);
    el('path', { d: `M${x} ${y - 14} L${x - 11} ${y - 10} L${x} ${y - 6} Z` }, flag);
    titled(flag, `outcome: ${outcome} at ${formatTime(t)}`);
  }

  _moveCursor() {
    if (!this.cursor) return;
    const x = this.x(this.player.currentTime);
    this.cursor.setAttribute('x1', x);
    this.cursor.setAttribute('x2', x);
    this.played.setAttribute('width', Math.max(0, x - PAD_X));
    this.svg.setAttribute('aria-valuenow', this.player.currentTime.toFixed(2));
  }

  _wireScrub() {
    const seekTo = (event) => {
      const box = this.svg.getBoundingClientRect();
      const t = this.timeAt(event.clientX - box.left);
      this.player.seek(t);
      this.dispatchEvent(new CustomEvent('scrub', { detail: { time: this.player.currentTime } }));
    };
    this.svg.addEventListener('pointerdown', (event) => {
      if (event.button !== 0) return;
      this.svg.setPointerCapture(event.pointerId);
      this._dragging = true;
      seekTo(event);
    });
    this.svg.addEventListener('pointermove', (event) => { if (this._dragging) seekTo(event); });
    const stop = (event) => {
      this._dragging = false;
      if (this.svg.hasPointerCapture(event.pointerId)) this.svg.releasePointerCapture(event.pointerId);
    };
    this.svg.addEventListener('pointerup', stop);
    this.svg.addEventListener('pointercancel', stop);
  }

  dispose() {
    this._observer.disconnect();
    this.svg.remove();
  }
}
