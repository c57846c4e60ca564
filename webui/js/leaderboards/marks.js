// Small marks inside leaderboard cells: a sparkline of a metric over consecutive windows,
// a drift badge, and the number formats.
//
//   cell.append(sparkline([5, null, 7.5], { low: 0, high: 10, title: 'mean R per week' }));
//   cell.append(driftBadge(row.drift.mean_reward, 'R', reward, 7) || '');
//
// Sparklines are inline SVG (one <circle> per window with data), so they scale with the
// text and need no canvas per row.

import { formatDuration } from '../api.js';

const SVG = 'http://www.w3.org/2000/svg';
const WIDTH = 84;
const HEIGHT = 22;
const PAD = 3;

function el(name, attrs = {}, parent = null) {
  const node = document.createElementNS(SVG, name);
  for (const [key, value] of Object.entries(attrs)) node.setAttribute(key, String(value));
  if (parent) parent.append(node);
  return node;
}

export const fmt = {
  reward: (v) => (v == null ? '—' : v.toFixed(1)),
  signedReward: (v) => `${v >= 0 ? '+' : '−'}${Math.abs(v).toFixed(1)}`,
  share: (v) => (v == null ? '—' : `${Math.round(100 * v)}%`),
  signedShare: (v) => `${v >= 0 ? '+' : '−'}${Math.round(100 * Math.abs(v))} pts`,
  rate: (v) => (v == null ? '—' : v >= 100 ? v.toFixed(0) : v.toFixed(1)),
  signedRate: (v) => `${v >= 0 ? '+' : '−'}${Math.abs(v).toFixed(1)}`,
  perUnit: (v) => (v == null ? '—' : v.toFixed(2)),
  duration: (v) => (v == null ? '—' : formatDuration(v)),
};

// A line through the windows that have a value; one dot each. ``values`` oldest first.
export function sparkline(values, { low, high, title = '' }) {
  const svg = el('svg', {
    class: 'spark', width: WIDTH, height: HEIGHT, viewBox: `0 0 ${WIDTH} ${HEIGHT}`, role: 'img',
  });
  el('title', {}, svg).textContent = title;
  const step = values.length > 1 ? (WIDTH - 2 * PAD) / (values.length - 1) : 0;
  const y = (v) => HEIGHT - PAD - ((Math.min(high, Math.max(low, v)) - low) / (high - low)) * (HEIGHT - 2 * PAD);
  const points = values.map((v, i) => (v == null ? null : [PAD + i * step, y(v)]));
  const drawn = points.filter(Boolean);
  el('line', { class: 'spark-base', x1: PAD, x2: WIDTH - PAD, y1: HEIGHT - PAD, y2: HEIGHT - PAD }, svg);
  if (drawn.length > 1) {
    el('polyline', { class: 'spark-line', points: drawn.map((p) => p.join(',')).join(' ') }, svg);
  }
  points.forEach((p, i) => {
    if (!p) return;
    const dot = el('circle', { class: 'spark-dot', cx: p[0], cy: p[1], r: i === values.length - 1 ? 2.6 : 1.8 }, svg);
    dot.dataset.index = String(i);
  });
  svg.dataset.points = String(drawn.length);
  return svg;
}

// A badge for a flagged drift (▲ better or ▼ worse than before), else null. ``better``:
// whether up is good (R, success, agreement, pace).
export function driftBadge(drift, name, { signed, plain, days, better = 'up' }) {
  if (!drift || !drift.flagged) return null;
  const good = drift.direction === better;
  const badge = document.createElement('span');
  badge.className = `badge drift ${good ? 'drift-good' : 'drift-bad'}`;
  badge.dataset.metric = name;
  badge.dataset.direction = drift.direction;
  badge.textContent = `${name} ${drift.direction === 'up' ? '▲' : '▼'} ${signed(drift.delta)}`;
  badge.title = `last ${days} days: ${plain(drift.recent)} over ${drift.recent_n}; `
    + `before: ${plain(drift.history)} over ${drift.history_n}`;
  return badge;
}
