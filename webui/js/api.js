// REST helpers shared by every page: JSON in and out, the CSRF echo, the signed-in user.

export class ApiError extends Error {
  constructor(status, body) {
    super(messageOf(status, body));
    this.status = status;
    this.code = body?.error?.code;
    this.detail = body?.error?.detail; // e.g. the fields a 422 refused
  }
}

// A sentence for the page, whatever the body: the API's message, else a description of the
// status. Never a raw JSON value or list.
function messageOf(status, body) {
  const message = body?.error?.message ?? body?.detail;
  if (typeof message === 'string' && message) return message;
  return {
    401: 'You are signed out; sign in again.',
    403: 'Your account may not open this.',
    404: 'Not found.',
    429: 'Too many requests; wait a moment and try again.',
  }[status] || `The server answered with status ${status}.`;
}

// The text to show for any error a page catches (an ApiError, a network failure, a bug).
export function errorText(err) {
  if (err instanceof ApiError) return err.message;
  if (err instanceof TypeError) return 'The server cannot be reached; check the connection.';
  return String(err?.message || err);
}

function csrfToken() {
  const match = document.cookie.match(/(?:^|;\s*)dfactory_csrf=([^;]+)/);
  return match ? decodeURIComponent(match[1]) : '';
}

// Numbers a page's loads so that only the newest one's answer is shown: a filter changed
// twice in quick succession must not end with the older query's rows on the page when its
// answer comes last. ``start()`` returns a check that is true while no later load started.
export class NewestLoad {
  #count = 0;

  start() {
    this.#count += 1;
    const mine = this.#count;
    return () => mine === this.#count;
  }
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

// Every page a user's roles open, in the order the landing page lists them: [path, nav
// label, what it is for]. Admins get all of them.
export function destinations(user) {
  const out = [];
  if (hasRole(user, 'tutor')) {
    out.push(
      ['/tutor', 'Tutor home', 'Tutor home: join the queue, your robot, your episodes'],
      ['/teleop', 'Teleop', 'Teleop: drive the robot you were given'],
    );
  }
  if (hasRole(user, 'supervisor')) {
    out.push(['/robots', 'Robots', 'Robots: the fleet, watch any robot in 3D']);
  }
  if (hasRole(user, 'labeler')) {
    out.push(['/label', 'Label', 'Label: what to label next, your progress and your recent labels']);
  }
  if (hasRole(user, 'labeler', 'supervisor')) {
    out.push(['/episodes', 'Episodes', 'Episodes: every recorded episode, its outcome and file']);
  }
  if (hasRole(user, 'supervisor')) {
    out.push(['/labelers', 'Labelers', 'Labelers: quality control, agreement with gold and between labelers']);
  }
  if (hasRole(user, 'labeler', 'supervisor')) {
    out.push(['/rewards', 'Rewards', 'Rewards: R per episode, the rating ladder, progress curves and reward tracks']);
  }
  if (hasRole(user, 'tutor', 'labeler', 'supervisor')) {
    out.push(['/leaderboards', 'Leaderboards', 'Leaderboards: tutors and labelers, and how they drift']);
  }
  if (hasRole(user, 'supervisor')) {
    out.push(['/policies', 'Policies', 'Policies: trained policies, their losses and evaluations']);
    out.push(['/supervise', 'Supervise', 'Supervise: deployed robots live, alerts, take over and hand back']);
  }
  if (hasRole(user, 'admin')) {
    out.push(['/admin', 'Admin', 'Admin: the factory at a glance, fleet, throughput, queue, people, jobs, labeling']);
    out.push(['/users', 'Users', 'Users: create accounts, roles, deactivate, API tokens']);
    out.push(['/docs', 'API', 'API reference: every endpoint, try it from the page']);
  }
  return out;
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
  nav.replaceChildren(...destinations(user).map(([href, label]) => {
    const a = document.createElement('a');
    a.href = href;
    a.textContent = label;
    if (location.pathname === href) a.className = 'current';
    return a;
  }));
  const who = document.getElementById('who');
  if (who) {
    // Many roles are counted rather than listed (the list is the tooltip), so the header's
    // links keep their one line.
    const roles = user.roles.join(', ');
    const shown = roles.length > 24 ? `${user.roles.length} roles` : roles;
    who.textContent = `${user.display_name || user.username} · ${shown}`;
    who.title = `roles: ${roles || 'none'}`;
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
