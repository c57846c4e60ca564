// The leaderboard chart: one bar per row (mean R of a tutor on a task) in the table's
// order, with a tick at that task's median across tutors, drawn with uPlot (vendored).
//
//   const bars = new MedianBars(element, emptyNote, { high: 10, format: (v) => v.toFixed(1) });
//   bars.update([{ name: 'ada · pick_place', value: 5.0, median: 6.5 }, …], 'No R yet.');
//   bars.bars → [{ index, left, top, width, height }] in canvas pixels, as drawn
//   bars.ticks → [{ index, y }]: where each median tick was drawn

import uPlot from '../../vendor/uplot-1.6.32/uPlot.esm.js';
import { Chart, FONT, GRID, INK, MUTED, POINT } from '../labelers/charts.js';

const MEDIAN = '#b86e00';

export class MedianBars extends Chart {
  constructor(element, empty, { high, format, height = 220 }) {
    super(element, empty, { height });
    this.high = high;
    this.format = format;
    this.bars = [];
    this.ticks = [];
  }

  update(points, emptyText) {
    this.points = points;
    this.bars = [];
    this.ticks = [];
    if (!points.length) {
      this._show(null, null, emptyText);
      return;
    }
    const xs = points.map((_, i) => i);
    const opts = {
      legend: { show: false },
      cursor: { show: false },
      scales: { x: { time: false, range: [-0.5, points.length - 0.5] }, y: { range: [0, this.high * 1.08] } },
      axes: [
        {
          stroke: INK,
          font: FONT,
          grid: { show: false },
          ticks: { show: false },
          splits: () => xs,
          values: (u, splits) => splits.map((i) => points[i]?.name ?? ''),
        },
        { stroke: MUTED, font: FONT, size: 40, grid: { stroke: GRID, width: 1 }, ticks: { show: false } },
      ],
      series: [
        {},
        {
          label: 'value',
          width: 0,
          fill: POINT,
          points: { show: false },
          paths: uPlot.paths.bars({
            size: [0.55, 64],
            each: (u, seriesIdx, index, left, top, width, height) => {
              this.bars[index] = { index, left, top, width, height };
            },
          }),
        },
      ],
      hooks: { draw: [(u) => this._marks(u)] },
    };
    this._show(opts, [xs, points.map((p) => p.value)]);
  }

  // The value above each bar and the task median as a tick across it.
  _marks(u) {
    const { ctx } = u;
    const px = uPlot.pxRatio;
    ctx.save();
    ctx.font = `600 ${Math.round(12 * px)}px system-ui, sans-serif`;
    ctx.textAlign = 'center';
    ctx.textBaseline = 'bottom';
    this.ticks = [];
    for (const bar of this.bars) {
      if (!bar) continue;
      const point = this.points[bar.index];
      ctx.fillStyle = INK;
      ctx.fillText(this.format(point.value), bar.left + bar.width / 2, bar.top - 3 * px);
      if (point.median == null) continue;
      const y = u.valToPos(point.median, 'y', true);
      ctx.strokeStyle = MEDIAN;
      ctx.lineWidth = 3 * px;
      ctx.beginPath();
      ctx.moveTo(bar.left - 6 * px, y);
      ctx.lineTo(bar.left + bar.width + 6 * px, y);
      ctx.stroke();
      this.ticks.push({ index: bar.index, y });
    }
    ctx.restore();
  }
}
