// Labeling one episode (/label/episode/{id}?kind=…): its replay with the rubric, thumbs,
// quality and subtask markers on one screen, keyboard first.
//
// Enter submits every kind the labeler gave (each its own POST, with its share of the time
// spent on the page as seconds_spent) and opens the next episode of the same queue; the
// kind asked for (`?kind=`) must be given first. A kind the labeler labeled here before
// starts from that label and is sent again only when changed.
//
// Admins also get "Save as gold" (S): the answers given here become the episode's gold, of
// each kind given (any episode, offered by the queue or not); the Gold card lists the
// kinds that have gold and removes one.

import { api, errorText, hasRole, renderNav, requireUser } from '../api.js';
import { CameraFeed } from '../replay/camera.js';
import { bindReplayKeys, SPEEDS } from '../replay/keys.js';
import { ReplayPlayer } from '../replay/player.js';
import { Timeline, formatTime } from '../replay/timeline.js';
import {
  ActiveTimer, EPISODE_KINDS, KINDS, emptyQueueUrl, keepKeysOnPage, keyLegend, nextItemUrl,
  releaseFocus,
} from './common.js';
import { GoldPanel } from './gold.js';
import { MarkersEditor } from './markers.js';
import { RubricForm } from './rubric.js';
import { ThumbsEditor } from './thumbs.js';

const $ = (id) => document.getElementById(id);
const episodeId = decodeURIComponent(location.pathname.split('/')[3] || '');
const asked = new URLSearchParams(location.search).get('kind') || null;
const QUALITIES = { g: 'good', m: 'medium', b: 'bad' };

const state = {
  ready: false,
  busy: false,
  quality: null,
  qualityTouched: false,
  prior: {}, // kind → my current label of this episode, as loaded or as just sent
  confirming: null, // the reason Enter was held back once; a second Enter goes on
  rubric: null,
  thumbs: null,
  markers: null,
  task: null,
  gold: null, // the Gold card, for admins
};
const timer = new ActiveTimer();

function say(text) {
  $('status').textContent = text || '';
}

function showError(err) {
  $('label-error').textContent = err ? errorText(err) : '';
}

// ---- what each kind holds

function touched(kind) {
  return {
    mcq: () => state.rubric?.touched,
    quality: () => state.qualityTouched,
    thumbs: () => state.thumbs?.touched,
    markers: () => state.markers?.touched,
  }[kind]();
}

function complete(kind) {
  if (kind === 'mcq') return Boolean(state.rubric?.complete);
  if (kind === 'quality') return state.quality !== null;
  return true; // any set of thumbs or markers is an answer, none included
}

function kindStatus(kind) {
  if (kind === 'mcq') {
    const r = state.rubric;
    return r ? `${r.answered} / ${r.questions.length} answered` : 'no rubric';
  }
  if (kind === 'quality') return state.quality || 'not given';
  if (kind === 'thumbs') {
    const events = state.thumbs?.events || [];
    const up = events.filter((e) => e.up).length;
    return events.length ? `${up} ▲ · ${events.length - up} ▼` : 'none';
  }
  return `${state.markers?.count ?? 0} of ${state.task?.subtasks.length ?? 0} subtasks`;
}

function refresh() {
  state.confirming = null;
  $('kinds').replaceChildren(...EPISODE_KINDS.map((kind) => {
    const li = document.createElement('li');
    li.dataset.kind = kind;
    const sent = state.prior[kind] && !touched(kind);
    const given = touched(kind) && complete(kind);
    li.className = sent ? 'sent' : given ? 'done' : 'todo';
    if (kind === asked) li.classList.add('asked');
    const name = document.createElement('b');
    name.textContent = KINDS[kind];
    const note = sent ? ' · saved' : kind === asked ? ' · asked' : '';
    li.append(name, ` ${kindStatus(kind)}${note}`);
    if (state.gold?.items[kind]) li.append(Object.assign(document.createElement('span'), { className: 'gold-mark', textContent: ' · ★ gold' }));
    return li;
  }));
  for (const button of $('quality').querySelectorAll('button')) {
    button.setAttribute('aria-pressed', String(button.dataset.quality === state.quality));
  }
}

// ---- actions

function setQuality(quality) {
  state.quality = quality;
  state.qualityTouched = true;
  refresh();
  say(`Quality: ${quality}`);
}

function thumb(up) {
  const event = state.thumbs.add(up);
  say(event ? `${up ? '▲ up' : '▼ down'} at ${formatTime(event.t_s)}` : 'At most 200 thumbs per episode.');
}

function thumbHere(action) {
  const event = state.thumbs.near(state.player.currentTime);
  if (!event) {
    say('No thumb within half a second of the cursor.');
    return;
  }
  if (action === 'remove') {
    state.thumbs.remove(event);
    say(`Removed the thumb at ${formatTime(event.t_s)}`);
  } else {
    state.thumbs.editNote(event);
  }
}

function marker(action) {
  const m = state.markers;
  if (action === 'add') {
    const index = m.add();
    say(index === null
      ? 'Every subtask has a marker: select one with [ or ] and move it with P.'
      : `${m.name(index)} marked at ${formatTime(m.times.get(index))}`);
  } else if (action === 'place') {
    const index = m.place();
    say(index === null
      ? 'Select a marker first with [ or ] (or click its row).'
      : `${m.name(index)} moved to ${formatTime(m.times.get(index))}`);
  } else {
    const index = m.remove();
    say(index === null ? 'The selected subtask has no marker to delete.' : `${m.name(index)}: marker deleted`);
  }
}

// Why Enter cannot submit yet (a sentence), or why it should be pressed again; null: go.
function holdBack() {
  if (asked === 'mcq' && !complete('mcq')) {
    const left = state.rubric.questions.length - state.rubric.answered;
    state.rubric.focusOn(state.rubric.firstUnanswered);
    return { stop: `Answer every rubric question first: ${left} left (Y / N).` };
  }
  if (asked === 'quality' && !complete('quality')) {
    return { stop: 'Give the quality first: G good, M medium, B bad.' };
  }
  if (asked === 'thumbs' && !touched('thumbs') && !state.prior.thumbs) {
    return { again: 'thumbs', text: 'No thumbs given. Press Enter again to send none (nothing worth a thumb).' };
  }
  if (asked === 'markers' && !touched('markers') && !state.prior.markers) {
    return { again: 'markers', text: 'The markers are as recorded. Press Enter again to confirm them as they are.' };
  }
  if (asked !== 'mcq' && touched('mcq') && !complete('mcq')) {
    const r = state.rubric;
    return { again: 'mcq', text: `The rubric is half answered (${r.answered} of ${r.questions.length}) and will not be sent. Press Enter again to submit the rest.` };
  }
  return null;
}

function toSend() {
  return EPISODE_KINDS.filter((kind) => {
    if (touched(kind)) return complete(kind);
    // The kind asked for, confirmed as it stands (no thumbs; the recorded markers).
    return kind === asked && !state.prior[kind];
  });
}

function bodyOf(kind) {
  if (kind === 'mcq') return state.rubric.body();
  if (kind === 'quality') return { quality: state.quality };
  if (kind === 'thumbs') return state.thumbs.body();
  return state.markers.body();
}

function markSent(kind, label) {
  state.prior[kind] = label;
  if (kind === 'mcq') state.rubric.touched = false;
  else if (kind === 'quality') state.qualityTouched = false;
  else state[kind].touched = false;
}

async function submit() {
  if (!state.ready || state.busy) return;
  showError(null);
  const held = holdBack();
  if (held?.stop) {
    say(held.stop);
    return;
  }
  if (held && state.confirming !== held.again) {
    refresh();
    state.confirming = held.again;
    say(held.text);
    return;
  }
  const kinds = toSend();
  state.busy = true;
  $('btn-submit').disabled = true;
  const share = kinds.length ? Math.round((10 * timer.seconds) / kinds.length) / 10 : 0;
  try {
    for (const kind of kinds) {
      say(`Sending ${KINDS[kind].toLowerCase()}…`);
      try {
        const label = await api(`/api/episodes/${encodeURIComponent(episodeId)}/labels/${kind}`, {
          method: 'POST', body: { ...bodyOf(kind), seconds_spent: share },
        });
        markSent(kind, label);
      } catch (err) {
        refresh();
        say('');
        $('label-error').textContent = `${KINDS[kind]}: ${errorText(err)}`;
        return;
      }
    }
    refresh();
    say(kinds.length ? 'Saved. Opening the next episode…' : 'Nothing changed. Opening the next episode…');
    if (!asked) {
      location.assign('/label');
      return;
    }
    const url = await nextItemUrl(state.task.name, asked);
    location.assign(url || emptyQueueUrl(state.task.name, asked));
  } catch (err) {
    showError(err);
  } finally {
    state.busy = false;
    $('btn-submit').disabled = false;
  }
}

// ---- gold (admins)

// The kinds with an answer on the page: the rubric complete, a quality, the thumbs or
// markers as edited, loaded from an earlier label or confirmed for the kind asked for.
function goldKinds() {
  return EPISODE_KINDS.filter((kind) => complete(kind) && (touched(kind) || state.prior[kind] || kind === asked));
}

async function saveGold() {
  if (!state.gold || state.busy) return;
  showError(null);
  const kinds = goldKinds();
  if (!kinds.length) {
    say('Nothing to save as gold yet: answer the rubric, give a quality, thumbs or markers first.');
    return;
  }
  const replaced = kinds.filter((kind) => state.gold.items[kind]);
  state.busy = true;
  try {
    const saved = await state.gold.save(Object.fromEntries(kinds.map((kind) => [kind, bodyOf(kind)])));
    refresh();
    const left = touched('mcq') && !complete('mcq') ? ' (the rubric is half answered: not saved)' : '';
    say(`Gold saved: ${saved.map((k) => KINDS[k]).join(', ')}${replaced.length ? ', replacing the previous gold' : ''}${left}.`);
  } catch (err) {
    $('label-error').textContent = `${KINDS[err.kind] || 'Gold'}: ${errorText(err)}`;
  } finally {
    state.busy = false;
  }
}

async function startGold() {
  for (const element of document.querySelectorAll('.gold-only')) element.hidden = false;
  const changed = (text) => { refresh(); say(text); };
  state.gold = new GoldPanel($('gold'), episodeId, { onChange: changed, onError: showError });
  $('btn-gold').addEventListener('click', saveGold);
  await state.gold.load();
  refresh();
  $('btn-gold').disabled = false;
}

// ---- wiring

function wireControls(player) {
  const play = $('btn-play');
  const speed = $('speed');
  for (const s of SPEEDS) speed.add(new Option(`${s}×`, String(s), false, s === 1));
  for (const control of [play, $('btn-back'), $('btn-on'), speed]) control.disabled = false;
  const show = () => {
    play.firstChild.textContent = player.playing ? 'Pause ' : 'Play ';
    $('time').textContent = formatTime(player.currentTime);
    $('frame').textContent = `${player.frame + 1} / ${player.frameCount}`;
  };
  play.addEventListener('click', () => player.toggle());
  $('btn-back').addEventListener('click', () => player.step(-1));
  $('btn-on').addEventListener('click', () => player.step(1));
  speed.addEventListener('change', () => { player.setSpeed(Number(speed.value)); speed.blur(); });
  player.addEventListener('ratechange', () => { speed.value = String(player.speed); });
  for (const type of ['timeupdate', 'play', 'pause']) player.addEventListener(type, show);
  $('end').textContent = formatTime(player.duration);
  show();
}

function wireEditors(player) {
  $('btn-up').addEventListener('click', () => thumb(true));
  $('btn-down').addEventListener('click', () => thumb(false));
  for (const button of $('quality').querySelectorAll('button')) {
    button.addEventListener('click', () => setQuality(button.dataset.quality));
  }
  $('btn-marker-add').addEventListener('click', () => marker('add'));
  $('btn-marker-move').addEventListener('click', () => marker('place'));
  $('btn-marker-delete').addEventListener('click', () => marker('remove'));
  $('btn-submit').addEventListener('click', submit);
  const camera = player.replay.header.cameras.find((c) => c.t_s.length);
  if (camera) {
    $('camera').hidden = false;
    new CameraFeed($('camera'), player, camera.name);
  }
}

function bindKeys(player, legend) {
  const when = (fn) => (event) => { if (state.ready && !state.busy) fn(event); };
  const extra = {
    ArrowUp: when(() => state.rubric?.move(-1)),
    ArrowDown: when(() => state.rubric?.move(1)),
    y: when(() => state.rubric?.answer(true)),
    n: when(() => state.rubric?.answer(false)),
    u: when(() => thumb(true)),
    d: when(() => thumb(false)),
    x: when(() => thumbHere('remove')),
    c: when(() => thumbHere('note')),
    a: when(() => marker('add')),
    p: when(() => marker('place')),
    Delete: when(() => marker('remove')),
    Backspace: when(() => marker('remove')),
    '[': when(() => state.markers.select(-1)),
    ']': when(() => state.markers.select(1)),
    Enter: () => submit(),
    s: when(() => saveGold()),
    '?': () => legend.toggle(),
    Escape: () => legend.hide(),
  };
  for (const [key, quality] of Object.entries(QUALITIES)) extra[key] = when(() => setQuality(quality));
  bindReplayKeys(player, { extra });
}

// The kind asked for is the first card of the panel, marked.
function putAskedFirst() {
  if (!asked) return;
  const card = $(`card-${asked}`);
  if (!card) return;
  card.classList.add('asked');
  $('summary-card').after(card);
}

function ownLabels(labels, userId) {
  const mine = {};
  for (const kind of EPISODE_KINDS) {
    const found = labels[kind].filter((l) => l.labeler_id === userId && !l.superseded_at);
    if (found.length) mine[kind] = found.at(-1);
  }
  return mine;
}

function startFrom(prior) {
  if (prior.mcq && prior.mcq.payload.rubric_id === state.rubric.rubric.id) {
    state.rubric.load(prior.mcq.payload.answers);
  }
  if (prior.quality) state.quality = prior.quality.payload.quality;
  if (prior.thumbs) state.thumbs.load(prior.thumbs.payload.events);
  if (prior.markers) state.markers.load(prior.markers.payload.markers);
  // A previous rubric answer of an older version is not this rubric's: it must be redone.
  state.prior = { ...prior };
  if (prior.mcq && prior.mcq.payload.rubric_id !== state.rubric.rubric.id) delete state.prior.mcq;
}

async function main() {
  if (asked && !EPISODE_KINDS.includes(asked)) {
    throw new Error(`"${asked}" is not a kind this page labels; use one of ${EPISODE_KINDS.join(', ')}.`);
  }
  const player = new ReplayPlayer($('stage'), { episodeId });
  player.addEventListener('error', (event) => {
    $('stage-message').replaceChildren(Object.assign(document.createElement('p'), {
      textContent: errorText(event.detail.error),
    }));
  });
  const timeline = new Timeline($('timeline'), player);
  state.player = player;
  const legend = keyLegend($('legend'));
  $('btn-legend').addEventListener('click', () => legend.toggle());
  keepKeysOnPage();
  bindKeys(player, legend);
  putAskedFirst();
  // For the browser console (and tests): the page's player, timeline and state.
  window.dfactoryLabel = { player, timeline, state };
  const user = await requireUser();
  renderNav(user);
  if (!hasRole(user, 'labeler')) {
    $('title').textContent = 'Labeling is for labelers';
    throw new Error('Labeling needs the labeler role; an admin can give it to your account.');
  }
  const episode = await api(`/api/episodes/${encodeURIComponent(episodeId)}`);
  const [task, rubric, labels] = await Promise.all([
    api(`/api/tasks/${encodeURIComponent(episode.task)}`),
    api(`/api/tasks/${encodeURIComponent(episode.task)}/rubric`),
    api(`/api/episodes/${encodeURIComponent(episodeId)}/labels`),
  ]);
  state.task = task;
  $('title').textContent = `${task.title}`;
  document.title = `Label · ${task.name} · dfactory`;
  $('instructions').textContent = task.instructions;
  await player.ready;
  $('stage-message').hidden = true;
  state.rubric = new RubricForm($('rubric'), rubric, task.subtasks, refresh);
  state.thumbs = new ThumbsEditor($('thumbs'), timeline, player, refresh);
  state.markers = new MarkersEditor($('markers'), timeline, player, task.subtasks, refresh);
  state.thumbs.load([]);
  startFrom(ownLabels(labels, user.id));
  wireControls(player);
  wireEditors(player);
  refresh();
  if (episode.tutor_id === user.id) {
    $('label-error').textContent = 'You recorded this episode, so you cannot label it.';
  } else {
    $('btn-submit').disabled = false;
  }
  if (hasRole(user, 'admin')) await startGold().catch(showError);
  releaseFocus();
  timer.restart();
  state.ready = true;
  document.body.dataset.ready = 'true';
}

main().catch(showError);
