// The policies page's charts, drawn with uPlot (vendored):
//
//   LossCurve: train and validation loss per epoch (log scale), from a train job's
//     progress or a policy's metrics. `.points` → the rows drawn.
//   SuccessBars: the success rate of each evaluation with its 95 % Wilson interval.
//     `.whiskers` → [{ index, rate, low, high }].

import uPlot from '../../vendor/uplot-1.6.32/uPlot.esm.js';
import { Chart, FONT, GRID, MUTED, POINT } from '../labelers/charts.js';

const VAL = '#b86e00';

function axis(label, extra = {}) {
  return {
    stroke: MUTED, font: FONT, label, labelFont: FONT, labelSize: 18, size: 50,
    grid: { stroke: GRID, width: 1 }, ticks: { show: false }, ...extra,
  };
}

export class LossCurve extends Chart {
  constructor(element, empty) {
    super(element, empty, { height: 220 });
    this.points = [];
  }

  // ``history``: [{ epoch, step, train_loss, val_loss }], in step order.
  update(history) {
    this.points = history.filter((h) => Number.isFinite(h.train_loss));
    if (!this.points.length) {
      this._show({}, [], 'No epoch has finished yet.');
      return;
    }
    const steps = this.points.map((h) => h.step);
    const train = this.points.map((h) => h.train_loss);
    const val = this.points.map((h) => (h.val_loss == null ? null : h.val_loss));
    this._show({
      scales: { x: { time: false }, y: { distr: 3 } },
      legend: { show: false },
      axes: [axis('step'), axis('loss')],
      series: [
        {},
        { label: 'train', stroke: POINT, width: 2, points: { show: this.points.length < 40 } },
        { label: 'validation', stroke: VAL, width: 2, spanGaps: true, points: { show: this.points.length < 40 } },
      ],
    }, [steps, train, val]);
  }
}

export class SuccessBars extends Chart {
  constructor(element, empty) {
    super(element, empty, { height: 200 });
    this.whiskers = [];
  }

  // ``evaluations``: newest first, as the API lists them; drawn oldest to newest.
  update(evaluations) {
    const rows = [...evaluations].reverse();
    this.whiskers = rows.map((e, index) => ({ index, rate: e.success_rate, low: e.ci_low, high: e.ci_high }));
    if (!rows.length) {
      this._show({}, [], 'Not evaluated yet: run an evaluate job for this policy.');
      return;
    }
    const xs = rows.map((_, i) => i + 1);
    const whiskers = this.whiskers;
    const draw = (u) => {
      const { ctx } = u;
      ctx.save();
      ctx.strokeStyle = MUTED;
      ctx.lineWidth = 2;
      for (const w of whiskers) {
        const x = u.valToPos(w.index + 1, 'x', true);
        const lo = u.valToPos(w.low, 'y', true);
        const hi = u.valToPos(w.high, 'y', true);
        ctx.beginPath();
        ctx.moveTo(x, lo); ctx.lineTo(x, hi);
        ctx.moveTo(x - 6, lo); ctx.lineTo(x + 6, lo);
        ctx.moveTo(x - 6, hi); ctx.lineTo(x + 6, hi);
        ctx.stroke();
      }
      ctx.restore();
    };
    this._show({
      scales: { x: { time: false, range: [0.5, rows.length + 0.5] }, y: { range: [0, 1] } },
      legend: { show: false },
      axes: [axis('evaluation', { incrs: [1] }), axis('success rate')],
      series: [{}, {
        label: 'success rate', stroke: POINT, fill: 'rgba(47,111,235,0.25)',
        paths: uPlot.paths.bars({ size: [0.5, 60] }), points: { show: false },
      }],
      hooks: { draw: [draw] },
    }, [xs, rows.map((e) => e.success_rate)]);
  }
}
