// One user's panel: display name and roles, deactivate or reactivate, set a password, and
// their API tokens (list, revoke, create; a new token's secret is shown once).

import { api } from '../api.js';
import {
  $, checkedRoles, confirmAction, dateText, el, problemText, renderRoleBoxes, timeText,
} from './forms.js';

let me = null;
let user = null;
let onUpdated = () => {};

const isMe = () => user && me && user.id === me.id;

function say(id, text) {
  for (const other of ['detail-error', 'detail-done', 'token-error', 'token-done']) $(other).textContent = '';
  $(id).textContent = text;
}

function renderUser() {
  $('detail').hidden = false;
  $('detail').dataset.user = String(user.id);
  $('detail-title').textContent = user.username + (isMe() ? ' (you)' : '');
  const state = $('detail-state');
  state.textContent = user.is_active ? 'active' : 'deactivated';
  state.className = `badge ${user.is_active ? 'active' : 'inactive'}`;
  $('detail-meta').textContent = `User ${user.id} · created ${timeText(user.created_at)}`;
  $('edit').elements.display_name.value = user.display_name;
  renderRoleBoxes($('edit-roles'), user.roles, isMe() ? ['admin'] : []);
  const button = $('btn-active');
  button.textContent = user.is_active ? 'Deactivate' : 'Reactivate';
  button.className = user.is_active ? 'danger' : 'good';
  button.disabled = isMe();
  button.title = isMe() ? 'You cannot deactivate yourself' : '';
}

function tokenState(token) {
  if (token.revoked_at) return 'revoked';
  if (token.expires_at && new Date(token.expires_at) <= new Date()) return 'expired';
  return 'active';
}

async function loadTokens() {
  const shown = user;
  const tokens = await api(`/api/users/${shown.id}/tokens`);
  if (shown !== user) return; // another user was opened meanwhile
  const body = $('tokens').tBodies[0];
  body.replaceChildren();
  if (!tokens.length) {
    const cell = body.insertRow().insertCell();
    cell.colSpan = 7;
    cell.className = 'muted';
    cell.textContent = 'No API tokens.';
    return;
  }
  for (const token of tokens) {
    const row = body.insertRow();
    row.dataset.token = String(token.id);
    const state = tokenState(token);
    row.insertCell().textContent = token.name;
    row.insertCell().append(el('code', `${token.prefix}…`));
    row.insertCell().textContent = dateText(token.created_at);
    row.insertCell().textContent = timeText(token.last_used_at);
    row.insertCell().textContent = token.expires_at ? dateText(token.expires_at) : 'never';
    row.insertCell().append(el('span', state, `badge ${state}`));
    const cell = row.insertCell();
    if (state === 'active') {
      const revoke = el('button', 'Revoke', 'danger');
      revoke.type = 'button';
      revoke.addEventListener('click', () => revokeToken(token));
      cell.append(revoke);
    }
  }
}

async function revokeToken(token) {
  const owner = isMe() ? 'your' : `${user.username}'s`;
  const ok = await confirmAction(
    `Revoke ${owner} token “${token.name}” (${token.prefix}…)? Anything using it stops working at once.`,
    'Revoke',
  );
  if (!ok) return;
  try {
    await api(`/api/auth/tokens/${token.id}`, { method: 'DELETE' });
    say('token-done', `Token “${token.name}” revoked.`);
    await loadTokens();
  } catch (err) {
    say('token-error', problemText(err));
  }
}

async function patch(body, done) {
  try {
    user = await api(`/api/users/${user.id}`, { method: 'PATCH', body });
    renderUser();
    onUpdated(user);
    say('detail-done', done);
    return true;
  } catch (err) {
    say('detail-error', problemText(err));
    return false;
  }
}

async function saveEdit(event) {
  event.preventDefault();
  const roles = checkedRoles($('edit-roles'));
  const displayName = $('edit').elements.display_name.value.trim();
  await patch({ roles, display_name: displayName }, `Saved: ${user.username} has ${roles.join(', ') || 'no role'}.`);
}

async function toggleActive() {
  const { username } = user;
  const ok = user.is_active
    ? await confirmAction(
      `Deactivate ${username}? They are signed out everywhere, their API tokens are revoked and they can no longer sign in.`,
      'Deactivate',
    )
    : await confirmAction(`Reactivate ${username}? They can sign in again; their old API tokens stay revoked.`, 'Reactivate');
  if (!ok) return;
  const active = !user.is_active;
  if (await patch({ is_active: active }, `${username} is ${active ? 'active again' : 'deactivated'}.`)) await loadTokens();
}

async function setPassword(event) {
  event.preventDefault();
  const field = $('password').elements.password;
  const whose = isMe() ? 'your other sessions and your API tokens' : `${user.username}'s sessions and API tokens`;
  if (!(await confirmAction(`Set a new password? ${whose[0].toUpperCase()}${whose.slice(1)} are revoked.`, 'Set password'))) return;
  if (await patch({ password: field.value }, `Password set; ${whose} were revoked.`)) {
    field.value = '';
    await loadTokens();
  }
}

async function createToken(event) {
  event.preventDefault();
  const form = $('token');
  const body = { name: form.elements.name.value.trim() };
  const days = form.elements.expires_in_days.value;
  if (days) body.expires_in_days = Number(days);
  if (!isMe()) body.user_id = user.id;
  try {
    const created = await api('/api/auth/tokens', { method: 'POST', body });
    form.elements.name.value = '';
    say('token-done', `Token “${created.name}” created for ${isMe() ? 'you' : user.username}.`);
    $('token-value').textContent = created.token;
    $('token-secret').hidden = false;
    await loadTokens();
  } catch (err) {
    say('token-error', problemText(err));
  }
}

async function copyToken() {
  const text = $('token-value').textContent;
  try {
    await navigator.clipboard.writeText(text);
    $('btn-copy').textContent = 'Copied';
  } catch {
    // No clipboard access (plain http on another host): select it for Ctrl+C instead.
    getSelection().selectAllChildren($('token-value'));
  }
}

export function initDetail(signedIn, updated) {
  me = signedIn;
  onUpdated = updated;
  $('edit').addEventListener('submit', saveEdit);
  $('btn-active').addEventListener('click', toggleActive);
  $('password').addEventListener('submit', setPassword);
  $('token').addEventListener('submit', createToken);
  $('btn-copy').addEventListener('click', copyToken);
}

// Open `chosen` in the panel; the last token secret shown is forgotten.
export async function openDetail(chosen) {
  user = chosen;
  $('token-secret').hidden = true;
  $('token-value').textContent = '';
  $('btn-copy').textContent = 'Copy';
  $('password').elements.password.value = '';
  say('detail-done', '');
  renderUser();
  try {
    await loadTokens();
  } catch (err) {
    say('token-error', problemText(err));
  }
}
