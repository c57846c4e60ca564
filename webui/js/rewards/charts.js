// The rewards page's charts, drawn with uPlot (vendored):
//
//   RewardHistogram: the distribution of R over a task's episodes, one bar per unit of R
//     (DF1 Fig. 10). `.bars` → [{ index, left, top, width, height }] as drawn.
//   RatingLadder: the rating ladder, strongest first, each score with its 95 % interval.
//     `.whiskers` → [{ index, x, low, high }] in canvas pixels.
//   ValueCurves: cumulative progress reward over episode time, one curve per episode,
//     ▲/▼ at thumbs events (DF1 Fig. 13). `.marks` → [{ episode, t_s, up, x, y }].
//   EpisodeTrack: one episode's r_prog and r per frame (DF1 Fig. 12), the bonus R on the
//     last frame written at the top edge rather than stretching the scale.
//   ReplayTrack: the same track under the replay's timeline, with a cursor at the
//     player's time (see `setTime`).

import uPlot from '../../vendor/uplot-1.6.32/uPlot.esm.js';
import { Chart, FONT, GRID, INK, MUTED, POINT } from '../labelers/charts.js';

export const MAX_R = 10;
const UP = '#1a7f37';
const DOWN = '#c62828';
const R_COLOUR = '#b86e00';

function axis(label, extra = {}) {
  return {
    stroke: MUTED, font: FONT, label, labelFont: FONT, labelSize: 18, size: 44,
    grid: { stroke: GRID, width: 1 }, ticks: { show: false }, ...extra,
  };
}

// Counts of ``values`` in ``bins`` equal bins over [0, MAX_R]; R = 10 falls in the last.
export function histogram(values, bins = MAX_R) {
  const counts = Array(bins).fill(0);
  for (const v of values) counts[Math.min(bins - 1, Math.max(0, Math.floor((v / MAX_R) * bins)))] += 1;
  return counts;
}

// Running sum of ``values`` (Σ r_prog up to each frame: the progress curve, ending at R).
export function cumulative(values) {
  let sum = 0;
  return values.map((v) => (sum += v));
}

// The value of the piecewise-linear curve (xs, ys) at x, held at its ends.
function interpolate(xs, ys, x) {
  if (x <= xs[0]) return ys[0];
  for (let i = 1; i < xs.length; i++) {
    if (x <= xs[i]) {
      const f = (x - xs[i - 1]) / (xs[i] - xs[i - 1] || 1);
      return ys[i - 1] + f * (ys[i] - ys[i - 1]);
    }
  }
  return ys[ys.length - 1];
}

// At most ``n`` points of (xs, ys), the last always kept.
function thin(xs, ys, n) {
  if (xs.length <= n) return [xs, ys];
  const step = Math.ceil(xs.length / n);
  const ox = [];
  const oy = [];
  for (let i = 0; i < xs.length; i += step) { ox.push(xs[i]); oy.push(ys[i]); }
  if (ox[ox.length - 1] !== xs[xs.length - 1]) { ox.push(xs[xs.length - 1]); oy.push(ys[ys.length - 1]); }
  return [ox, oy];
}

// A colour from red (R 0) through amber to green (R 10).
export function rewardColour(r) {
  const f = Math.min(1, Math.max(0, r / MAX_R));
  const hue = Math.round(120 * f);
  return `hsl(${hue}, 70%, 38%)`;
}

export class RewardHistogram extends Chart {
  constructor(element, empty) {
    super(element, empty, { height: 240 });
    this.bars = [];
    this.counts = [];
  }

  update(rewards, emptyText) {
    this.bars = [];
    this.counts = histogram(rewards);
    if (!rewards.length) {
      this._show(null, null, emptyText);
      return;
    }
    const xs = this.counts.map((_, i) => i + 0.5);
    const high = Math.max(...this.counts);
    const opts = {
      legend: { show: false },
      cursor: { show: false },
      scales: { x: { time: false, range: [0, MAX_R] }, y: { range: [0, Math.max(1, high) * 1.15] } },
      axes: [
        axis('R', { splits: () => [0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10] }),
        axis('episodes', { values: (u, splits) => splits.map((v) => (Number.isInteger(v) ? String(v) : '')) }),
      ],
      series: [
        {},
        {
          label: 'episodes',
          width: 0,
          fill: POINT,
          points: { show: false },
          paths: uPlot.paths.bars({
            size: [0.9, Infinity],
            each: (u, seriesIdx, index, left, top, width, height) => {
              this.bars[index] = { index, left, top, width, height };
            },
          }),
        },
      ],
      hooks: { draw: [(u) => this._counts(u)] },
    };
    this._show(opts, [xs, this.counts]);
  }

  _counts(u) {
    const { ctx } = u;
    ctx.save();
    ctx.font = `600 ${Math.round(11 * uPlot.pxRatio)}px system-ui, sans-serif`;
    ctx.fillStyle = INK;
    ctx.textAlign = 'center';
    ctx.textBaseline = 'bottom';
    for (const bar of this.bars) {
      if (bar && this.counts[bar.index]) {
        ctx.fillText(String(this.counts[bar.index]), bar.left + bar.width / 2, bar.top - 2 * uPlot.pxRatio);
      }
    }
    ctx.restore();
  }
}

export class RatingLadder extends Chart {
  constructor(element, empty) {
    super(element, empty, { height: 260 });
    this.whiskers = [];
  }

  // ``entries``: the ratings ladder's items (rank, score, score_low, score_high), best first.
  update(entries, emptyText) {
    this.entries = entries;
    this.whiskers = [];
    if (!entries.length) {
      this._show(null, null, emptyText);
      return;
    }
    const xs = entries.map((e) => e.rank);
    const opts = {
      legend: { show: false },
      cursor: { show: false },
      scales: {
        x: { time: false, range: [xs[0] - 0.5, xs[xs.length - 1] + 0.5] },
        y: { range: [0, MAX_R] },
      },
      axes: [axis('rank (1: strongest)', { incrs: [1, 2, 5, 10, 20, 50, 100, 200, 500, 1000] }), axis('score')],
      series: [
        {},
        {
          label: 'score',
          stroke: POINT,
          paths: () => null,
          points: { show: true, size: 7, width: 0, fill: POINT, stroke: POINT },
        },
      ],
      // Under the dots: after the axes, before the series.
      hooks: { drawAxes: [(u) => this._whiskers(u)] },
    };
    this._show(opts, [xs, entries.map((e) => e.score)]);
  }

  _whiskers(u) {
    const { ctx } = u;
    const px = uPlot.pxRatio;
    ctx.save();
    ctx.strokeStyle = '#9bb5f0';
    ctx.lineWidth = Math.max(1, 1.5 * px);
    this.whiskers = this.entries.map((e, index) => {
      const x = u.valToPos(e.rank, 'x', true);
      const low = u.valToPos(e.score_low, 'y', true);
      const high = u.valToPos(e.score_high, 'y', true);
      ctx.beginPath();
      ctx.moveTo(x, low);
      ctx.lineTo(x, high);
      ctx.moveTo(x - 3 * px, low);
      ctx.lineTo(x + 3 * px, low);
      ctx.moveTo(x - 3 * px, high);
      ctx.lineTo(x + 3 * px, high);
      ctx.stroke();
      return { index, x, low, high };
    });
    ctx.restore();
  }
}

export class ValueCurves extends Chart {
  constructor(element, empty) {
    super(element, empty, { height: 300 });
    this.marks = [];
  }

  // ``curves``: [{ episode, reward, t_s, r_prog, thumbs: [{ t_s, up }] }].
  update(curves, emptyText) {
    this.marks = [];
    this.curves = curves.map((c) => {
      const y = cumulative(c.r_prog);
      return { ...c, y, thin: thin(c.t_s, y, 200) };
    });
    if (!this.curves.length) {
      this._show(null, null, emptyText);
      return;
    }
    const data = uPlot.join(this.curves.map((c) => c.thin));
    const high = Math.max(MAX_R * 0.1, ...this.curves.map((c) => Math.max(...c.y)));
    const opts = {
      legend: { show: false },
      cursor: { show: false },
      scales: { x: { time: false }, y: { range: [Math.min(0, ...this.curves.map((c) => Math.min(...c.y))), high * 1.08] } },
      axes: [axis('episode time [s]'), axis('Σ r_prog')],
      series: [
        {},
        ...this.curves.map((c) => ({
          label: c.episode.slice(0, 8),
          stroke: rewardColour(c.reward),
          width: 1.5,
          spanGaps: true,
          points: { show: false },
        })),
      ],
      hooks: { draw: [(u) => this._thumbs(u)] },
    };
    this._show(opts, data);
  }

  _thumbs(u) {
    const { ctx } = u;
    const px = uPlot.pxRatio;
    ctx.save();
    ctx.font = `${Math.round(12 * px)}px system-ui, sans-serif`;
    ctx.textAlign = 'center';
    ctx.textBaseline = 'middle';
    this.marks = [];
    for (const c of this.curves) {
      for (const thumb of c.thumbs) {
        const value = interpolate(c.t_s, c.y, thumb.t_s);
        const x = u.valToPos(thumb.t_s, 'x', true);
        const y = u.valToPos(value, 'y', true);
        ctx.fillStyle = thumb.up ? UP : DOWN;
        ctx.fillText(thumb.up ? '▲' : '▼', x, thumb.up ? y - 7 * px : y + 7 * px);
        this.marks.push({ episode: c.episode, t_s: thumb.t_s, up: thumb.up, x, y });
      }
    }
    ctx.restore();
  }
}

// r_prog and r per frame; the last frame's r (which carries + R) is noted, not plotted to
// scale, so the per-frame shape stays readable.
function trackOptions(track, extraHooks = {}) {
  const last = track.r.length - 1;
  const shown = track.r.map((v, i) => (i === last ? null : v));
  const values = [...track.r_prog, ...shown.filter((v) => v != null)];
  const low = Math.min(0, ...values);
  const high = Math.max(...values, 1e-6);
  const pad = (high - low) * 0.12;
  return {
    data: [track.t_s, track.r_prog, shown],
    opts: {
      legend: { show: false },
      cursor: { show: false },
      scales: { x: { time: false }, y: { range: [low - pad, high + pad] } },
      axes: [axis('episode time [s]'), axis('reward per frame', { size: 56 })],
      series: [
        {},
        { label: 'r_prog', stroke: POINT, width: 1.5, points: { show: false } },
        { label: 'r', stroke: R_COLOUR, width: 1.5, points: { show: false } },
      ],
      hooks: extraHooks,
    },
  };
}

function lastFrameNote(u, track) {
  const { ctx } = u;
  const px = uPlot.pxRatio;
  const last = track.r.length - 1;
  const x = u.valToPos(track.t_s[last], 'x', true);
  ctx.save();
  ctx.fillStyle = R_COLOUR;
  ctx.font = `${Math.round(11 * px)}px system-ui, sans-serif`;
  ctx.textAlign = 'right';
  ctx.textBaseline = 'top';
  ctx.fillText(`▲ last frame r = ${track.r[last].toFixed(2)}`, x, u.bbox.top + 2 * px);
  ctx.restore();
}

export class EpisodeTrack extends Chart {
  constructor(element, empty, { height = 260 } = {}) {
    super(element, empty, { height });
    this.track = null;
  }

  update(track, emptyText) {
    this.track = track;
    if (!track || !track.t_s.length) {
      this._show(null, null, emptyText);
      return;
    }
    const { data, opts } = trackOptions(track, { draw: [(u) => lastFrameNote(u, track)] });
    this._show(opts, data);
  }
}

// The track under the replay's timeline: progress r_prog per frame, a cursor at the
// player's time.
export class ReplayTrack extends Chart {
  constructor(element, empty) {
    super(element, empty, { height: 120 });
    this.t = 0;
  }

  update(track) {
    this.track = track;
    const { data, opts } = trackOptions(track, {
      draw: [(u) => { lastFrameNote(u, track); this._cursor(u); }],
    });
    opts.axes = [axis(''), axis('', { size: 56 })];
    this._show(opts, data);
  }

  setTime(t) {
    this.t = t;
    this.plot?.redraw(false, false);
  }

  _cursor(u) {
    const { ctx } = u;
    const x = u.valToPos(this.t, 'x', true);
    ctx.save();
    ctx.strokeStyle = INK;
    ctx.lineWidth = uPlot.pxRatio;
    ctx.beginPath();
    ctx.moveTo(x, u.bbox.top);
    ctx.lineTo(x, u.bbox.top + u.bbox.height);
    ctx.stroke();
    ctx.restore();
  }
}
