// Replay: one episode played back from its recorded file (the robot and objects in 3D, the
// timeline, the camera), for its tutor and for staff. ?blind=true hides tutor and outcome.

import { api, errorText, formatDuration, renderNav, requireUser } from './api.js';
import { outcomeBadge } from './outcome.js';
import { CameraFeed } from './replay/camera.js';
import { bindReplayKeys, SPEEDS } from './replay/keys.js';
import { ReplayPlayer } from './replay/player.js';
import { Timeline, formatTime } from './replay/timeline.js';
import { showRewardTrack } from './rewards/replay-track.js';

const $ = (id) => document.getElementById(id);
const episodeId = decodeURIComponent(location.pathname.split('/')[2] || '');
const blind = new URLSearchParams(location.search).get('blind') === 'true';

function showError(err) {
  $('replay-error').textContent = errorText(err);
}

function fillFacts(header, episode) {
  $('title').textContent = `Replay · ${header.task}`;
  document.title = `Replay · ${header.task} · dfactory`;
  $('fact-task').textContent = header.task;
  $('fact-robot').textContent = header.robot_id || '—';
  $('fact-started').textContent = header.started_at
    ? new Date(header.started_at).toLocaleString() : '—';
  $('fact-duration').textContent = `${formatDuration(header.duration_s)} · ${header.frame_count} frames at ${header.fps} Hz`;
  $('fact-mode').textContent = header.mode || '—';
  $('row-outcome').hidden = blind;
  $('row-tutor').hidden = blind;
  if (!blind) {
    $('fact-outcome').replaceChildren(episode
      ? outcomeBadge(episode) : document.createTextNode(header.outcome || '—'));
    $('fact-tutor').textContent = header.tutor_id == null ? '—' : `#${header.tutor_id}`;
  }
}

function wireControls(player) {
  const play = $('btn-play');
  const speed = $('speed');
  const view = $('view');
  for (const s of SPEEDS) speed.add(new Option(`${s}×`, String(s), false, s === 1));
  for (const label of player.views) view.add(new Option(label, label));
  for (const control of [play, $('btn-back'), $('btn-on'), speed, view]) control.disabled = false;
  const refresh = () => {
    play.firstChild.textContent = player.playing ? 'Pause ' : 'Play ';
    $('time').textContent = formatTime(player.currentTime);
    $('frame').textContent = `${player.frame + 1} / ${player.frameCount}`;
  };
  play.addEventListener('click', () => player.toggle());
  $('btn-back').addEventListener('click', () => player.step(-1));
  $('btn-on').addEventListener('click', () => player.step(1));
  speed.addEventListener('change', () => player.setSpeed(Number(speed.value)));
  view.addEventListener('change', () => player.setView(view.value));
  // Selects keep focus after a change; give it back so the keys act on the player.
  for (const select of [speed, view]) select.addEventListener('change', () => select.blur());
  for (const button of [play, $('btn-back'), $('btn-on')]) {
    button.addEventListener('click', () => button.blur());
  }
  player.addEventListener('ratechange', () => { speed.value = String(player.speed); });
  for (const type of ['timeupdate', 'play', 'pause']) player.addEventListener(type, refresh);
  $('end').textContent = formatTime(player.duration);
  refresh();
}

function wireCamera(player) {
  const cameras = player.replay.header.cameras.filter((c) => c.t_s.length);
  if (!cameras.length) return;
  const select = $('camera-name');
  for (const c of cameras) select.add(new Option(c.name, c.name));
  let feed = new CameraFeed($('camera'), player, cameras[0].name);
  select.addEventListener('change', () => {
    feed.dispose();
    feed = new CameraFeed($('camera'), player, select.value);
    select.blur();
  });
  $('camera-card').hidden = false;
}

// The episode's rendered videos (a render job), kept on the replay's clock: played at its
// speed while it plays, seeked to its frame while paused.
function wireVideo(player, episode) {
  const names = Object.keys(episode?.videos || {});
  if (!names.length) return;
  const select = $('video-camera');
  const video = $('video');
  for (const name of names) select.add(new Option(name, name));
  const sync = () => {
    // A trimmed episode's video starts at its kept span.
    const t = Math.max(0, player.currentTime - player.startTime - (episode.trim_start_s || 0));
    video.playbackRate = player.speed;
    if (player.playing && video.paused) video.play().catch(() => null);
    if (!player.playing && !video.paused) video.pause();
    if (Math.abs(video.currentTime - t) > (player.playing ? 0.25 : 0.04)) video.currentTime = t;
  };
  const load = (name) => {
    video.addEventListener('loadedmetadata', sync, { once: true });
    video.src = episode.videos[name];
  };
  select.addEventListener('change', () => { load(select.value); select.blur(); });
  for (const type of ['timeupdate', 'play', 'pause', 'ratechange', 'seeked']) {
    player.addEventListener(type, sync);
  }
  load(names[0]);
  $('video-card').hidden = false;
}

async function main() {
  // The replay starts loading at once; signing in is checked alongside.
  const player = new ReplayPlayer($('stage'), { episodeId, blind });
  const timeline = new Timeline($('timeline'), player);
  bindReplayKeys(player);
  // For the browser console (and tests): the page's player and timeline.
  window.dfactoryReplay = { player, timeline };
  const user = await requireUser();
  renderNav(user);
  try {
    await player.ready;
  } catch (err) {
    $('stage-message').replaceChildren(Object.assign(document.createElement('p'), {
      textContent: errorText(err),
    }));
    throw err;
  }
  $('stage-message').hidden = true;
  const episode = blind ? null : await api(`/api/episodes/${encodeURIComponent(episodeId)}`).catch(() => null);
  fillFacts(player.replay.header, episode);
  wireControls(player);
  wireCamera(player);
  wireVideo(player, episode);
  // Not in blind replays: the reward would tell the comparison's answer.
  if (!blind) showRewardTrack(player, episodeId).catch(() => null);
}

main().catch(showError);
