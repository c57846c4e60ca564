// Pieces the users page's forms share: role checkboxes, the API's 4xx bodies as sentences,
// dates, and the confirm dialog.

import { ApiError, errorText } from '../api.js';

export const ROLES = ['tutor', 'labeler', 'supervisor', 'admin'];

export const $ = (id) => document.getElementById(id);

export function el(tag, text, className) {
  const node = document.createElement(tag);
  if (text !== undefined) node.textContent = text;
  if (className) node.className = className;
  return node;
}

// One checkbox per role inside `fieldset` (after its legend); `locked` roles are checked and
// cannot be unticked (an admin's own admin role: removing it would lock them out of here).
export function renderRoleBoxes(fieldset, checked = [], locked = []) {
  const legend = fieldset.querySelector('legend');
  fieldset.replaceChildren(legend, ...ROLES.map((role) => {
    const box = el('input');
    box.type = 'checkbox';
    box.name = 'roles';
    box.value = role;
    box.checked = checked.includes(role) || locked.includes(role);
    box.defaultChecked = box.checked; // what the form's reset() returns to
    box.disabled = locked.includes(role);
    const label = el('label', undefined, box.disabled ? 'locked' : '');
    if (box.disabled) label.title = 'You cannot remove your own admin role';
    label.append(box, role);
    return label;
  }));
}

export function checkedRoles(fieldset) {
  return [...fieldset.querySelectorAll('input[name=roles]:checked')].map((box) => box.value);
}

// What the API refused, as one sentence: each field a 422 names with its reason, the valid
// choices a 400 lists, else the error's message.
export function problemText(err) {
  if (!(err instanceof ApiError)) return errorText(err);
  const { detail } = err;
  if (Array.isArray(detail) && detail.length) {
    return detail.map((f) => `${String(f.field ?? '').replace(/^body\.?/, '') || 'request'}: ${f.message}`).join('; ');
  }
  if (Array.isArray(detail?.expected)) return `${err.message} (expected one of: ${detail.expected.join(', ')})`;
  return err.message;
}

export const dateText = (iso) => (iso ? new Date(iso).toLocaleDateString() : '—');
export const timeText = (iso) => (iso ? new Date(iso).toLocaleString() : '—');

// Ask before an action that cannot be undone from here; resolves true when confirmed.
export function confirmAction(text, okLabel = 'Confirm') {
  const dialog = $('confirm');
  $('confirm-text').textContent = text;
  $('confirm-ok').textContent = okLabel;
  dialog.returnValue = '';
  dialog.showModal();
  return new Promise((resolve) => {
    dialog.addEventListener('close', () => resolve(dialog.returnValue === 'ok'), { once: true });
  });
}
