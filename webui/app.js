// Landing page: sign-in, where each role goes next, and a live view of /api/health.

import { api, destinations, errorText, renderNav } from './js/api.js';

// A component's detail as text: "key: value · key: value", never raw JSON.
function detailText(detail) {
  if (detail === null || detail === undefined) return '';
  if (Array.isArray(detail)) return detail.map(detailText).join(', ');
  if (typeof detail !== 'object') return String(detail);
  return Object.entries(detail)
    .map(([key, value]) => `${key.replaceAll('_', ' ')}: ${detailText(value)}`)
    .join(' · ');
}

async function refreshHealth() {
  const body = document.querySelector('#health tbody');
  try {
    const report = await (await fetch('/api/health')).json();
    body.innerHTML = '';
    for (const [name, comp] of Object.entries(report.components)) {
      const row = body.insertRow();
      row.insertCell().textContent = name;
      const cell = row.insertCell();
      cell.textContent = comp.status;
      cell.className = comp.status;
      row.insertCell().textContent = detailText(comp.detail);
    }
  } catch (err) {
    body.innerHTML = '<tr><td class="failing">API unreachable</td></tr>';
  }
}

// Only same-site paths: a crafted ?next= must not send the user elsewhere.
function nextPath() {
  const next = new URLSearchParams(location.search).get('next') || '';
  return next.startsWith('/') && !next.startsWith('//') ? next : null;
}

function showHome(user) {
  renderNav(user);
  document.getElementById('login-panel').hidden = true;
  const list = document.getElementById('home-links');
  const links = destinations(user);
  document.getElementById('home-title').textContent = `Welcome, ${user.display_name || user.username}`;
  document.getElementById('home-none').hidden = links.length > 0;
  list.replaceChildren(...links.map(([href, , label]) => {
    const li = document.createElement('li');
    const a = document.createElement('a');
    a.href = href;
    a.textContent = label;
    li.append(a);
    return li;
  }));
  document.getElementById('home-panel').hidden = false;
}

async function showUser() {
  try {
    showHome(await api('/api/auth/me'));
  } catch {
    document.getElementById('login-panel').hidden = false;
  }
}

document.getElementById('login-form').addEventListener('submit', async (event) => {
  event.preventDefault();
  const form = new FormData(event.target);
  const error = document.getElementById('login-error');
  try {
    const { user } = await api('/api/auth/login', {
      method: 'POST',
      body: { username: form.get('username'), password: form.get('password') },
    });
    error.textContent = '';
    const target = nextPath() || (destinations(user)[0] || [null])[0];
    if (target) location.assign(target);
    else showHome(user);
  } catch (err) {
    error.textContent = errorText(err);
  }
});

showUser();
refreshHealth();
setInterval(refreshHealth, 2000);
