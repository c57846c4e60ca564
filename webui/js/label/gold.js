// Gold answers on the episode labeling page, for admins: which kinds of the episode have
// gold already (what it says), saving the page's current answers as gold, removing one.
//
//   const gold = new GoldPanel(listElement, episodeId, { onChange });
//   await gold.load();
//   await gold.save({ mcq: {rubric_id, answers}, quality: {quality} });  // → kinds saved
//   await gold.remove('quality');
//
// Labelers' labels of a gold kind are scored against it on /labelers.

import { api } from '../api.js';
import { EPISODE_KINDS, KINDS } from './common.js';

// A short reading of one gold answer.
export function goldText(kind, expected) {
  if (kind === 'mcq') {
    const answers = Object.values(expected.answers || {});
    const yes = answers.filter(Boolean).length;
    return `${yes} yes · ${answers.length - yes} no`;
  }
  if (kind === 'quality') return expected.quality;
  if (kind === 'thumbs') {
    const events = expected.events || [];
    const up = events.filter((e) => e.up).length;
    return events.length ? `${up} ▲ · ${events.length - up} ▼` : 'no thumbs';
  }
  const n = (expected.markers || []).length;
  return `${n} marker${n === 1 ? '' : 's'}`;
}

export class GoldPanel {
  constructor(list, episodeId, { onChange = () => {}, onError = () => {} } = {}) {
    this.list = list;
    this.episodeId = episodeId;
    this.onChange = onChange;
    this.onError = onError;
    this.items = {}; // kind → the current gold label
  }

  get path() {
    return `/api/episodes/${encodeURIComponent(this.episodeId)}/gold`;
  }

  async load() {
    this._take((await api(this.path)).items);
  }

  // Posts each kind's expected answer; stops at the first refusal (thrown, with the kind).
  async save(expectedByKind) {
    const saved = [];
    for (const [kind, expected] of Object.entries(expectedByKind)) {
      try {
        this.items[kind] = await api(this.path, { method: 'POST', body: { kind, expected } });
      } catch (err) {
        err.kind = kind;
        this._render();
        throw err;
      }
      saved.push(kind);
    }
    this._render();
    return saved;
  }

  async remove(kind) {
    const left = await api(`${this.path}/${encodeURIComponent(kind)}`, { method: 'DELETE' });
    this._take(left.items);
  }

  _take(items) {
    this.items = Object.fromEntries(items.map((g) => [g.kind, g]));
    this._render();
  }

  _render() {
    this.list.replaceChildren(...EPISODE_KINDS.map((kind) => {
      const gold = this.items[kind];
      const li = document.createElement('li');
      li.dataset.kind = kind;
      li.dataset.gold = gold ? 'yes' : 'no';
      const name = document.createElement('b');
      name.textContent = KINDS[kind];
      li.append(name, ` ${gold ? goldText(kind, gold.expected) : 'no gold'}`);
      if (gold) {
        li.title = `saved ${new Date(gold.created_at).toLocaleString()}`;
        const remove = document.createElement('button');
        remove.type = 'button';
        remove.className = 'quiet gold-remove';
        remove.textContent = 'Remove';
        remove.title = `This episode is no longer gold for ${KINDS[kind].toLowerCase()}`;
        remove.addEventListener('click', () => {
          this.remove(kind).then(() => this.onChange(`Gold removed: ${KINDS[kind]}`), this.onError);
        });
        li.append(' ', remove);
      }
      return li;
    }));
  }
}
