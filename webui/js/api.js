// REST helpers shared by every page: JSON in and out, the CSRF echo, the signed-in user.

export class ApiError extends Error {
  constructor(status, body) {
    super(body?.error?.message || `HTTP ${status}`);
    this.status = status;
    this.code = body?.error?.code;
  }
}

function csrfToken() {
  const match = document.cookie.match(/(?:^|;\s*)dfactory_csrf=([^;]+)/);
  return match ? decodeURIComponent(match[1]) : '';
}

// fetch() a JSON endpoint; state-changing methods echo the CSRF cookie (double submit).
export async function api(path, { method = 'GET', body } = {}) {
  const headers = { Accept: 'application/json' };
  if (body !== undefined) headers['Content-Type'] = 'application/json';
  if (!['GET', 'HEAD', 'OPTIONS'].includes(method)) headers['X-CSRF-Token'] = csrfToken();
  const res = await fetch(path, {
    method, headers, body: body === undefined ? undefined : JSON.stringify(body),
  });
  if (res.status === 204) return null;
  const data = await res.json().catch(() => null);
  if (!res.ok) throw new ApiError(res.status, data);
  return data;
}

export function hasRole(user, ...roles) {
  return user.roles.includes('admin') || roles.some((r) => user.roles.includes(r));
}

// The signed-in user, or a redirect to the sign-in page that comes back here.
export async function requireUser() {
  try {
    return await api('/api/auth/me');
  } catch (err) {
    if (err.status === 401) {
      const next = encodeURIComponent(location.pathname + location.search);
      location.replace(`/?next=${next}`);
    }
    throw err;
  }
}

export async function logout() {
  await api('/api/auth/logout', { method: 'POST' }).catch(() => null);
  location.replace('/');
}

// The header's user label and the links this user may follow.
export function renderNav(user) {
  const nav = document.getElementById('nav');
  if (!nav) return;
  const links = [];
  if (hasRole(user, 'tutor')) links.push(['/tutor', 'Tutor home'], ['/teleop', 'Teleop']);
  if (hasRole(user, 'supervisor')) links.push(['/robots', 'Robots']);
  nav.replaceChildren(...links.map(([href, label]) => {
    const a = document.createElement('a');
    a.href = href;
    a.textContent = label;
    if (location.pathname === href) a.className = 'current';
    return a;
  }));
  const who = document.getElementById('who');
  if (who) {
    who.textContent = `${user.display_name || user.username} · ${user.roles.join(', ')}`;
    const out = document.createElement('button');
    out.className = 'link';
    out.textContent = 'Sign out';
    out.addEventListener('click', logout);
    who.append(' ', out);
  }
}

export function formatDuration(seconds) {
  if (seconds === null || seconds === undefined) return '—';
  const s = Math.round(seconds);
  return s >= 60 ? `${Math.floor(s / 60)} min ${String(s % 60).padStart(2, '0')} s` : `${s} s`;
}
