// The dashboard's throughput charts, drawn with uPlot (vendored), one per figure:
//
//   HoursChart: robot-hours and demonstration-hours per bucket (bars as steps).
//   EpisodesChart: episodes per bucket, one line per task and mode.
//   SuccessChart: the success rate per bucket, in percent (gaps where nothing ended).
//
// Each takes the API's ``/api/admin/throughput`` body; `.series` → the labels drawn.

import uPlot from '../../vendor/uplot-1.6.32/uPlot.esm.js';
import { Chart, FONT, GRID, MUTED, POINT } from '../labelers/charts.js';

const PALETTE = ['#2f6feb', '#1a7f37', '#6f42c1', '#b86e00', '#c62828', '#0a7ea4', '#8a5a00', '#a3387a'];
const HEIGHT_PX = 200;

function axis(extra = {}) {
  return { stroke: MUTED, font: FONT, size: 46, grid: { stroke: GRID, width: 1 }, ticks: { show: false }, ...extra };
}

const steps = uPlot.paths.stepped({ align: 1 });

class Throughput extends Chart {
  constructor(element, empty) {
    super(element, empty, { height: HEIGHT_PX });
    this.series = [];
  }

  _draw(body, series, data, y = {}) {
    this.series = series.map((s) => s.label);
    const anything = data.some((column) => column.some((v) => v));
    this._show({
      scales: { x: { time: true }, y: { range: (u, lo, hi) => [0, Math.max(hi, 1e-6)], ...y.scale } },
      legend: { show: true },
      axes: [axis(), axis(y.axis || {})],
      series: [{}, ...series],
    }, [body.starts, ...data], anything ? '' : 'Nothing in this window yet.');
  }
}

export class HoursChart extends Throughput {
  update(body) {
    this._draw(body, [
      { label: 'robot-hours', stroke: POINT, width: 2, paths: steps, fill: 'rgba(47,111,235,.12)' },
      { label: 'demonstration-hours', stroke: '#1a7f37', width: 2, paths: steps },
    ], [body.robot_hours, body.demo_hours], { axis: { values: (u, v) => v.map((h) => `${+h.toFixed(2)} h`) } });
  }
}

export class EpisodesChart extends Throughput {
  update(body) {
    const series = body.by_task_mode.map((s, i) => ({
      label: `${s.task.replaceAll('_', ' ')} · ${s.mode}`, stroke: PALETTE[i % PALETTE.length], width: 2, paths: steps,
    }));
    this._draw(body, series, body.by_task_mode.map((s) => s.episodes));
  }
}

export class SuccessChart extends Throughput {
  update(body) {
    const rates = body.success_rate.map((r) => (r == null ? null : 100 * r));
    this._draw(body, [{ label: 'success', stroke: '#1a7f37', width: 2, points: { show: true } }], [rates], {
      scale: { range: [0, 100] }, axis: { values: (u, v) => v.map((p) => `${Math.round(p)}%`) },
    });
  }
}
