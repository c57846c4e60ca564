// Comparing two episodes of a task (/label/compare?task=…): two blind replays side by side
// on one clock (no tutor, no outcome, no subtask markers: nothing but the motion), each
// with its own timeline. 1 / 2 pick the left / right one, 3 "can't tell"; Enter submits and
// loads the next pair in place, playing, at the speed last chosen.

import { api, errorText, hasRole, renderNav, requireUser } from '../api.js';
import { bindReplayKeys, SPEEDS } from '../replay/keys.js';
import { ReplayPlayer } from '../replay/player.js';
import { Timeline, formatTime } from '../replay/timeline.js';
import {
  ActiveTimer, emptyQueueUrl, keepKeysOnPage, keyLegend, releaseFocus,
} from './common.js';

const $ = (id) => document.getElementById(id);
const task = new URLSearchParams(location.search).get('task') || '';
const SIDES = ['left', 'right'];
const WINNERS = { 1: 'left', 2: 'right', 3: 'tie' };
const WINNER_TEXT = { left: 'Left is better', right: 'Right is better', tie: "Can't tell" };

const state = {
  pair: null,
  players: {},
  timelines: {},
  driver: null, // the player with the longer episode: its frames cover the shared clock
  winner: null,
  ready: false,
  busy: false,
  speed: 1,
  done: 0,
};
const timer = new ActiveTimer();

function say(text) {
  $('status').textContent = text || '';
}

// The keys drive the longer episode's player (stepping by its frames never runs past the
// shorter one's end and back); both share its clock.
const driver = {
  get player() { return state.ready ? state.driver : null; },
  toggle() { this.player?.toggle(); },
  play() { this.player?.play(); },
  pause() { this.player?.pause(); },
  step(n) { this.player?.step(n); },
  seek(t) { this.player?.seek(t); },
  setSpeed(x) { this.player?.setSpeed(x); },
  get speed() { return this.player?.speed ?? state.speed; },
  get playing() { return Boolean(this.player?.playing); },
  get startTime() { return this.player?.startTime ?? 0; },
  get duration() { return this.player?.duration ?? 0; },
  get replay() { return this.player?.replay ?? null; },
};

function pick(winner) {
  if (!state.ready) return;
  state.winner = winner;
  for (const button of $('choices').querySelectorAll('button[data-winner]')) {
    button.setAttribute('aria-pressed', String(button.dataset.winner === winner));
  }
  for (const side of SIDES) {
    $(`side-${side}`).classList.toggle('chosen', winner === side);
    $(`side-${side}`).classList.toggle('tied', winner === 'tie');
  }
  say(`${WINNER_TEXT[winner]}. Enter submits.`);
}

function dispose() {
  for (const side of SIDES) {
    state.players[side]?.dispose();
    state.timelines[side]?.dispose();
  }
  state.players = {};
  state.timelines = {};
  state.driver = null;
}

function showClock() {
  const p = state.driver;
  if (!p) return;
  $('time').textContent = formatTime(p.currentTime);
  $('btn-play').firstChild.textContent = p.playing ? 'Pause ' : 'Play ';
}

async function loadPair() {
  state.ready = false;
  dispose();
  state.winner = null;
  for (const side of SIDES) {
    $(`side-${side}`).classList.remove('chosen', 'tied');
    $(`message-${side}`).hidden = false;
    $(`length-${side}`).textContent = '';
  }
  for (const button of $('choices').querySelectorAll('button[data-winner]')) {
    button.setAttribute('aria-pressed', 'false');
  }
  $('btn-submit').disabled = true;
  let pair;
  try {
    pair = await api(`/api/label/next?task=${encodeURIComponent(task)}&kind=comparison`);
  } catch (err) {
    if (err.code === 'nothing_to_label') {
      location.assign(emptyQueueUrl(task, 'comparison'));
      return;
    }
    throw err;
  }
  state.pair = pair;
  for (const side of SIDES) {
    const player = new ReplayPlayer($(`stage-${side}`), { episodeId: pair[`${side}_episode_id`], blind: true });
    state.players[side] = player;
    state.timelines[side] = new Timeline($(`timeline-${side}`), player, { recordedMarkers: false });
  }
  const { left, right } = state.players;
  left.syncWith(right);
  try {
    await Promise.all([left.ready, right.ready]);
  } catch (err) {
    for (const side of SIDES) {
      $(`message-${side}`).replaceChildren(Object.assign(document.createElement('p'), { textContent: errorText(err) }));
    }
    throw err;
  }
  state.driver = right.duration > left.duration ? right : left;
  for (const side of SIDES) {
    $(`message-${side}`).hidden = true;
    $(`length-${side}`).textContent = `${formatTime(state.players[side].duration)} long`;
  }
  for (const type of ['timeupdate', 'play', 'pause']) state.driver.addEventListener(type, showClock);
  state.driver.addEventListener('ratechange', () => {
    state.speed = state.driver.speed;
    $('speed').value = String(state.speed);
  });
  state.driver.seek(state.driver.startTime);
  state.driver.setSpeed(state.speed);
  $('btn-submit').disabled = false;
  say(state.done ? `${state.done} compared so far. 1 left, 2 right, 3 can't tell.` : '1 left, 2 right, 3 can\'t tell.');
  releaseFocus();
  timer.restart();
  state.ready = true;
  state.driver.play();
  document.body.dataset.pair = `${pair.left_episode_id}:${pair.right_episode_id}`;
}

async function submit() {
  if (!state.ready || state.busy) return;
  if (!state.winner) {
    say('Pick one first: 1 left is better, 2 right is better, 3 can\'t tell.');
    return;
  }
  state.busy = true;
  $('compare-error').textContent = '';
  try {
    await api('/api/comparisons', {
      method: 'POST',
      body: {
        left_episode_id: state.pair.left_episode_id,
        right_episode_id: state.pair.right_episode_id,
        winner: state.winner,
        seconds_spent: Math.round(10 * timer.seconds) / 10,
      },
    });
    state.done += 1;
    say('Saved. Loading the next pair…');
    await loadPair();
  } catch (err) {
    $('compare-error').textContent = errorText(err);
  } finally {
    state.busy = false;
  }
}

function wire(legend) {
  for (const s of SPEEDS) $('speed').add(new Option(`${s}×`, String(s), false, s === 1));
  $('speed').addEventListener('change', () => {
    state.speed = Number($('speed').value);
    driver.setSpeed(state.speed);
    $('speed').blur();
  });
  $('btn-play').addEventListener('click', () => driver.toggle());
  $('btn-legend').addEventListener('click', () => legend.toggle());
  for (const button of $('choices').querySelectorAll('button[data-winner]')) {
    button.addEventListener('click', () => pick(button.dataset.winner));
  }
  $('btn-submit').addEventListener('click', submit);
  const extra = {
    Enter: () => submit(),
    '?': () => legend.toggle(),
    Escape: () => legend.hide(),
  };
  for (const [key, winner] of Object.entries(WINNERS)) extra[key] = () => pick(winner);
  bindReplayKeys(driver, { extra });
}

async function main() {
  const legend = keyLegend($('legend'));
  keepKeysOnPage();
  wire(legend);
  // For the browser console (and tests): the pair on screen and its players.
  window.dfactoryCompare = { state };
  const user = await requireUser();
  renderNav(user);
  if (!hasRole(user, 'labeler')) {
    $('title').textContent = 'Labeling is for labelers';
    throw new Error('Comparing episodes needs the labeler role; an admin can give it to your account.');
  }
  if (!task) throw new Error('Name a task to compare in: /label/compare?task=pick_place.');
  $('title').textContent = `Which ${task} demonstration is better?`;
  document.title = `Compare · ${task} · dfactory`;
  await loadPair();
}

main().catch((err) => { $('compare-error').textContent = errorText(err); });
