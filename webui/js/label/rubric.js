// The MCQ rubric of a labeling page: the rubric's yes/no questions grouped by subtask (the
// whole-episode ones last), one of them focused. ↑/↓ move the focus, Y/N answer the
// focused question and move on to the next; a click on Yes/No answers any question.
//
//   const form = new RubricForm(container, rubric, task.subtasks, () => refresh());
//   form.answer(true); form.move(+1); form.complete; form.body() → {rubric_id, answers}

function button(text, key, value) {
  const b = document.createElement('button');
  b.type = 'button';
  b.className = 'quiet';
  b.dataset.answer = value ? 'yes' : 'no';
  b.setAttribute('aria-pressed', 'false');
  b.append(text, ' ', Object.assign(document.createElement('kbd'), { textContent: key }));
  return b;
}

export class RubricForm {
  constructor(container, rubric, subtasks, onChange) {
    this.container = container;
    this.rubric = rubric;
    this.onChange = onChange;
    this.answers = new Map();
    this.touched = false;
    this.focus = 0;
    // Questions in the order shown: by subtask index, then the whole-episode ones.
    const groups = new Map();
    for (const q of rubric.questions) {
      const group = q.subtask ?? Infinity;
      if (!groups.has(group)) groups.set(group, []);
      groups.get(group).push(q);
    }
    const order = [...groups.keys()].sort((a, b) => a - b);
    this.questions = order.flatMap((g) => groups.get(g));
    this.rows = [];
    container.replaceChildren();
    for (const g of order) {
      const title = document.createElement('h4');
      title.textContent = g === Infinity
        ? 'Whole episode' : `${g + 1} · ${subtasks[g] ?? `subtask ${g + 1}`}`;
      const list = document.createElement('ol');
      list.className = 'rubric-questions';
      for (const q of groups.get(g)) list.append(this._row(q));
      container.append(title, list);
    }
    this._show();
  }

  _row(question) {
    const i = this.rows.length;
    const li = document.createElement('li');
    li.className = 'rubric-question';
    li.dataset.key = question.key;
    const text = document.createElement('span');
    text.className = 'rubric-text';
    text.textContent = question.text;
    const yes = button('Yes', 'Y', true);
    const no = button('No', 'N', false);
    yes.addEventListener('click', () => this.set(i, true));
    no.addEventListener('click', () => this.set(i, false));
    const buttons = document.createElement('span');
    buttons.className = 'rubric-buttons';
    buttons.append(yes, no);
    li.append(text, buttons);
    li.addEventListener('click', (event) => {
      if (!(event.target instanceof HTMLButtonElement)) this.focusOn(i);
    });
    this.rows.push({ li, yes, no });
    return li;
  }

  get answered() { return this.answers.size; }

  get complete() { return this.answers.size === this.questions.length; }

  get firstUnanswered() {
    return this.questions.findIndex((q) => !this.answers.has(q.key));
  }

  // Answers question i (in the order shown) and focuses the question after it.
  set(i, value) {
    const q = this.questions[i];
    if (!q) return;
    this.answers.set(q.key, value);
    this.touched = true;
    this.focus = Math.min(this.questions.length - 1, i + 1);
    this._show();
    this.onChange();
  }

  answer(value) { this.set(this.focus, value); }

  move(delta) { this.focusOn(this.focus + delta); }

  focusOn(i) {
    this.focus = Math.max(0, Math.min(this.questions.length - 1, i));
    this._show();
  }

  // A previous label's answers (of this rubric version), shown as given.
  load(answers) {
    for (const q of this.questions) {
      if (typeof answers[q.key] === 'boolean') this.answers.set(q.key, answers[q.key]);
    }
    this.focus = Math.max(0, this.firstUnanswered);
    this._show();
  }

  body() {
    return { rubric_id: this.rubric.id, answers: Object.fromEntries(this.answers) };
  }

  _show() {
    this.rows.forEach(({ li, yes, no }, i) => {
      const value = this.answers.get(this.questions[i].key);
      li.classList.toggle('focused', i === this.focus);
      li.setAttribute('aria-current', String(i === this.focus));
      li.dataset.answer = value === undefined ? '' : value ? 'yes' : 'no';
      yes.setAttribute('aria-pressed', String(value === true));
      no.setAttribute('aria-pressed', String(value === false));
    });
    this.rows[this.focus]?.li.scrollIntoView({ block: 'nearest' });
  }
}
