// The reward track under the replay's timeline: when the episode has an R and a track,
// its per-frame r_prog and r with a cursor at the player's time; click to seek there.
//
//   await showRewardTrack(player, episodeId);   // hidden when the episode has no track

import { api } from '../api.js';
import { ReplayTrack } from './charts.js';

const $ = (id) => document.getElementById(id);

export async function showRewardTrack(player, episodeId) {
  const reward = await api(`/api/episodes/${encodeURIComponent(episodeId)}/reward`);
  if (reward.reward == null || !reward.track) return null;
  const panel = $('reward-panel');
  panel.hidden = false;
  $('reward-title').textContent = `Reward R ${reward.reward.toFixed(2)}${reward.stale ? ' (stale: labels changed since)' : ''}`
    + ' · r_prog (blue) and r (amber) per frame';
  const query = new URLSearchParams({ task: reward.task, episode: episodeId });
  $('reward-link').href = `/rewards?${query}`;
  const chart = new ReplayTrack($('reward-track'), $('reward-track-empty'));
  chart.update(reward.track);
  chart.setTime(player.currentTime);
  player.addEventListener('timeupdate', () => chart.setTime(player.currentTime));
  $('reward-track').addEventListener('click', (event) => {
    const plot = chart.plot;
    if (!plot) return;
    const rect = plot.over.getBoundingClientRect();
    const x = event.clientX - rect.left;
    if (x < 0 || x > rect.width) return;
    player.seek(plot.posToVal(x, 'x'));
  });
  // For the browser console (and tests).
  window.dfactoryReplay.reward = chart;
  return chart;
}
