// Users for admins: every account with a filter, a form to create one, and a panel per user
// for roles, deactivation, passwords and API tokens. Anyone else is told so and shown nothing.

import { api, errorText, hasRole, renderNav, requireUser } from '../api.js';
import { initDetail, openDetail } from './detail.js';
import {
  $, checkedRoles, dateText, el, problemText, renderRoleBoxes,
} from './forms.js';

const PAGE = 500; // the API's largest page
const view = { me: null, users: [], selected: null };
window.usersPage = view; // for the browser tests and for debugging in the console

async function loadUsers() {
  const users = [];
  for (let total = Infinity; users.length < total;) {
    const page = await api(`/api/users?limit=${PAGE}&offset=${users.length}`);
    users.push(...page.items);
    total = page.items.length ? page.total : users.length;
  }
  view.users = users;
  renderList();
}

function matches(user, words, show) {
  if (show === 'active' && !user.is_active) return false;
  if (show === 'inactive' && user.is_active) return false;
  const text = `${user.username} ${user.display_name} ${user.roles.join(' ')}`.toLowerCase();
  return words.every((word) => text.includes(word));
}

function renderList() {
  const words = $('filter').value.trim().toLowerCase().split(/\s+/).filter(Boolean);
  const shown = view.users.filter((u) => matches(u, words, $('show').value));
  $('users-count').textContent = `${shown.length} of ${view.users.length} shown`;
  const body = $('users').tBodies[0];
  body.replaceChildren();
  if (!shown.length) {
    const cell = body.insertRow().insertCell();
    cell.colSpan = 6;
    cell.className = 'muted';
    cell.textContent = 'No user matches.';
    return;
  }
  for (const user of shown) {
    const row = body.insertRow();
    row.dataset.user = String(user.id);
    row.dataset.username = user.username;
    row.classList.toggle('selected', user.id === view.selected);
    row.classList.toggle('inactive', !user.is_active);
    const name = row.insertCell();
    name.textContent = user.username;
    if (user.id === view.me.id) name.append(' ', el('span', 'you', 'badge you'));
    row.insertCell().textContent = user.display_name;
    const roles = row.insertCell();
    roles.className = 'roles';
    if (user.roles.length) roles.append(...user.roles.map((r) => el('span', r, 'badge')));
    else roles.append(el('span', 'no role', 'muted'));
    row.insertCell().append(user.is_active
      ? el('span', 'active', 'badge active') : el('span', 'deactivated', 'badge inactive'));
    row.insertCell().textContent = dateText(user.created_at);
    const edit = el('button', 'Manage', 'quiet');
    edit.type = 'button';
    edit.addEventListener('click', () => select(user));
    row.insertCell().append(edit);
  }
}

function select(user) {
  view.selected = user.id;
  renderList();
  openDetail(user);
}

// The panel changed a user: show it in the list too.
function updated(user) {
  view.users = view.users.map((u) => (u.id === user.id ? user : u));
  renderList();
}

async function createUser(event) {
  event.preventDefault();
  const form = $('create');
  $('create-error').textContent = '';
  $('create-done').textContent = '';
  const body = {
    username: form.elements.username.value.trim(),
    password: form.elements.password.value,
    roles: checkedRoles($('create-roles')),
  };
  const displayName = form.elements.display_name.value.trim();
  if (displayName) body.display_name = displayName;
  try {
    const user = await api('/api/users', { method: 'POST', body });
    form.reset();
    $('create-done').textContent = `Created ${user.username} (${user.roles.join(', ')}).`;
    await loadUsers();
    select(view.users.find((u) => u.id === user.id) || user);
  } catch (err) {
    $('create-error').textContent = problemText(err);
  }
}

async function main() {
  const me = await requireUser();
  renderNav(me);
  if (!hasRole(me, 'admin')) {
    $('refused').textContent = `Users are managed by admins (your roles: ${me.roles.join(', ') || 'none'}).`;
    $('refused').hidden = false;
    return;
  }
  view.me = me;
  $('users-page').hidden = false;
  renderRoleBoxes($('create-roles'), ['tutor']);
  initDetail(me, updated);
  $('filters').addEventListener('submit', (event) => event.preventDefault());
  $('filter').addEventListener('input', renderList);
  $('show').addEventListener('change', renderList);
  $('create').addEventListener('submit', createUser);
  try {
    await loadUsers();
  } catch (err) {
    $('users-error').textContent = problemText(err);
  }
  document.body.dataset.ready = 'true';
}

main().catch((err) => { $('refused').textContent = errorText(err); $('refused').hidden = false; });
