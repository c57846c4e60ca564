// The robots page's controls for admins: maintenance on or off (the queue and deployments
// skip a robot in maintenance; a session already on it goes on) and the tasks it may run.

import { api, errorText } from './api.js';

const $ = (id) => document.getElementById(id);

export class RobotSettings {
  // `changed` is called after a change is saved, to redraw the table.
  constructor(changed) {
    this.changed = changed;
    this.tasks = null;
    this.robot = null;
    $('tasks-form').addEventListener('submit', (event) => this.saveTasks(event));
    $('tasks-cancel').addEventListener('click', () => $('tasks-dialog').close());
    $('tasks-all').addEventListener('click', () => {
      for (const box of $('tasks-choices').querySelectorAll('input')) box.checked = false;
    });
  }

  // The admin cells of one robot's row: its maintenance switch and its allowed tasks.
  addCells(row, robot) {
    const toggle = document.createElement('button');
    toggle.type = 'button';
    toggle.className = robot.maintenance ? 'good' : 'quiet';
    toggle.textContent = robot.maintenance ? 'End maintenance' : 'Put in maintenance';
    toggle.title = robot.maintenance
      ? 'Give this robot to tutors and deployments again'
      : 'Stop giving this robot to tutors and deployments; a session on it goes on';
    toggle.dataset.action = 'maintenance';
    toggle.addEventListener('click', () => this.save(robot, { maintenance: !robot.maintenance }));
    row.insertCell().append(toggle);

    const cell = row.insertCell();
    cell.className = 'allowed-tasks';
    const names = robot.allowed_tasks.length ? robot.allowed_tasks.join(', ') : 'all tasks';
    const edit = document.createElement('button');
    edit.type = 'button';
    edit.className = 'quiet';
    edit.textContent = names;
    edit.title = 'Choose the tasks this robot may run';
    edit.dataset.action = 'tasks';
    edit.addEventListener('click', () => this.openTasks(robot));
    cell.append(edit);
  }

  async save(robot, body) {
    $('robots-error').textContent = '';
    try {
      await api(`/api/robots/${encodeURIComponent(robot.id)}`, { method: 'PATCH', body });
      await this.changed();
      return true;
    } catch (err) {
      $('robots-error').textContent = errorText(err);
      return false;
    }
  }

  async openTasks(robot) {
    try {
      this.tasks ??= await api('/api/tasks');
    } catch (err) {
      $('robots-error').textContent = errorText(err);
      return;
    }
    this.robot = robot;
    $('tasks-robot').textContent = robot.id;
    $('tasks-error').textContent = '';
    $('tasks-choices').replaceChildren(...this.tasks.map((task) => {
      const box = document.createElement('input');
      box.type = 'checkbox';
      box.value = task.name;
      box.checked = robot.allowed_tasks.includes(task.name);
      const label = document.createElement('label');
      label.append(box, task.title || task.name);
      return label;
    }));
    $('tasks-dialog').showModal();
  }

  async saveTasks(event) {
    event.preventDefault();
    const chosen = [...$('tasks-choices').querySelectorAll('input:checked')].map((b) => b.value);
    try {
      await api(`/api/robots/${encodeURIComponent(this.robot.id)}`, {
        method: 'PATCH', body: { allowed_tasks: chosen },
      });
      $('tasks-dialog').close();
      await this.changed();
    } catch (err) {
      $('tasks-error').textContent = errorText(err);
    }
  }
}
