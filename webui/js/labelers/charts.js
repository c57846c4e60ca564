// The quality-control charts, drawn with uPlot (vendored): a bar per labeler of their
// agreement with gold, and a scatter of pace against agreement with the other labelers.
//
//   const bars = new AgreementBars(element, emptyNote);
//   bars.update([{ name: 'lou', value: 0.75, note: '4 gold items' }, …]);
//   bars.bars → [{ index, left, top, width, height }] in canvas pixels, as drawn
//
// Agreement is a share in [0, 1], drawn in percent; colours follow the table's bands.

import uPlot from '../../vendor/uplot-1.6.32/uPlot.esm.js';

const HEIGHT_PX = 260;
// Shared with the other pages' charts (leaderboards, rewards).
export const FONT = '12px system-ui, sans-serif';
export const INK = '#1d232b';
export const MUTED = '#6b7480';
export const GRID = '#e3e6ea';
export const POINT = '#2f6feb';

// The bands of agreement the table colours too: ≥ 0.8 high, ≥ 0.6 middling, below low.
export function agreementBand(value) {
  if (value === null || value === undefined) return null;
  if (value >= 0.8) return 'high';
  if (value >= 0.6) return 'mid';
  return 'low';
}

const BAND_COLOURS = { high: '#1a7f37', mid: '#b86e00', low: '#c62828' };

function percentAxis() {
  return {
    stroke: MUTED,
    font: FONT,
    size: 48,
    grid: { stroke: GRID, width: 1 },
    ticks: { show: false },
    values: (u, splits) => splits.map((v) => `${Math.round(v)}%`),
  };
}

// One uPlot in ``element``, rebuilt on each update and resized with its container.
export class Chart {
  constructor(element, empty, { height = HEIGHT_PX } = {}) {
    this.element = element;
    this.empty = empty;
    this.height = height;
    this.plot = null;
    new ResizeObserver(() => {
      if (this.plot) this.plot.setSize({ width: this._width(), height: this.height });
    }).observe(element);
  }

  _width() {
    return Math.max(240, Math.floor(this.element.clientWidth));
  }

  _show(opts, data, emptyText) {
    this.plot?.destroy();
    this.plot = null;
    this.empty.textContent = emptyText || '';
    this.empty.hidden = !emptyText;
    this.element.hidden = Boolean(emptyText);
    if (emptyText) return;
    this.plot = new uPlot({ width: this._width(), height: this.height, ...opts }, data, this.element);
  }
}

// One bar per labeler, in the order given (the table's).
export class AgreementBars extends Chart {
  constructor(element, empty) {
    super(element, empty);
    this.bars = [];
  }

  update(points, emptyText) {
    this.points = points;
    this.bars = [];
    if (!points.length) {
      this._show(null, null, emptyText);
      return;
    }
    const xs = points.map((_, i) => i);
    const ys = points.map((p) => 100 * p.value);
    const colours = points.map((p) => BAND_COLOURS[agreementBand(p.value)]);
    const opts = {
      legend: { show: false },
      cursor: { show: false },
      scales: {
        x: { time: false, range: [-0.5, points.length - 0.5] },
        y: { range: [0, 105] },
      },
      axes: [
        {
          stroke: INK,
          font: FONT,
          grid: { show: false },
          ticks: { show: false },
          splits: () => xs,
          values: (u, splits) => splits.map((i) => points[i]?.name ?? ''),
        },
        percentAxis(),
      ],
      series: [
        {},
        {
          label: 'agreement with gold',
          width: 0,
          fill: POINT,
          points: { show: false },
          paths: uPlot.paths.bars({
            size: [0.6, 72],
            disp: { fill: { unit: 3, values: () => colours } },
            each: (u, seriesIdx, index, left, top, width, height) => {
              this.bars[index] = { index, left, top, width, height };
            },
          }),
        },
      ],
      hooks: { draw: [(u) => this._labels(u)] },
    };
    this._show(opts, [xs, ys]);
  }

  // The value above each bar, and the item count under it.
  _labels(u) {
    const { ctx } = u;
    ctx.save();
    ctx.font = `600 ${Math.round(12 * uPlot.pxRatio)}px system-ui, sans-serif`;
    ctx.textAlign = 'center';
    ctx.textBaseline = 'bottom';
    for (const bar of this.bars) {
      if (!bar) continue;
      const point = this.points[bar.index];
      ctx.fillStyle = INK;
      ctx.fillText(`${Math.round(100 * point.value)}%`, bar.left + bar.width / 2, bar.top - 3 * uPlot.pxRatio);
    }
    ctx.restore();
  }
}

// One point per labeler: labels per hour (x) against agreement with others (y), named.
export class PaceScatter extends Chart {
  update(points, emptyText) {
    this.points = [...points].sort((a, b) => a.x - b.x);
    if (!this.points.length) {
      this._show(null, null, emptyText);
      return;
    }
    const xs = this.points.map((p) => p.x);
    const ys = this.points.map((p) => 100 * p.y);
    const high = Math.max(...xs);
    const opts = {
      legend: { show: false },
      cursor: { show: false },
      scales: {
        x: { time: false, range: [0, high > 0 ? high * 1.15 : 1] },
        y: { range: [0, 105] },
      },
      axes: [
        {
          stroke: MUTED,
          font: FONT,
          label: 'labels per hour',
          labelFont: FONT,
          labelSize: 18,
          grid: { stroke: GRID, width: 1 },
          ticks: { show: false },
        },
        { ...percentAxis(), label: 'agreement with others', labelFont: FONT, labelSize: 18 },
      ],
      series: [
        {},
        {
          label: 'labelers',
          stroke: POINT,
          fill: POINT,
          paths: () => null,
          points: { show: true, size: 10, width: 0, fill: POINT, stroke: POINT },
        },
      ],
      // Under the dots: drawn after the axes, before the series.
      hooks: { drawAxes: [(u) => this._names(u)] },
    };
    this._show(opts, [xs, ys]);
  }

  // Where each point was drawn [canvas px]: the centres of the dots.
  get dots() {
    return this.plot ? this._dotsOf(this.plot) : [];
  }

  _dotsOf(u) {
    return this.points.map((p) => ({
      name: p.name,
      x: u.valToPos(p.x, 'x', true),
      y: u.valToPos(100 * p.y, 'y', true),
    }));
  }

  _names(u) {
    const { ctx } = u;
    ctx.save();
    ctx.font = `${Math.round(12 * uPlot.pxRatio)}px system-ui, sans-serif`;
    ctx.fillStyle = INK;
    ctx.textBaseline = 'middle';
    const gap = 8 * uPlot.pxRatio;
    const right = u.bbox.left + u.bbox.width;
    for (const dot of this._dotsOf(u)) {
      // A name that would run past the plot's right edge goes on the dot's left instead.
      const fits = dot.x + gap + ctx.measureText(dot.name).width <= right;
      ctx.textAlign = fits ? 'left' : 'right';
      ctx.fillText(dot.name, fits ? dot.x + gap : dot.x - gap, dot.y);
    }
    ctx.restore();
  }
}
