// Landing page: sign-in and a live view of /api/health.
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
      row.insertCell().textContent = comp.detail ? JSON.stringify(comp.detail) : '';
    }
  } catch (err) {
    body.innerHTML = '<tr><td class="failing">API unreachable</td></tr>';
  }
}

async function showUser() {
  const res = await fetch('/api/auth/me');
  const who = document.getElementById('who');
  if (res.ok) {
    const user = await res.json();
    who.textContent = `${user.username} (${user.roles.join(', ')})`;
    document.getElementById('login-panel').hidden = true;
  } else {
    who.textContent = '';
    document.getElementById('login-panel').hidden = false;
  }
}

document.getElementById('login-form').addEventListener('submit', async (event) => {
  event.preventDefault();
  const form = new FormData(event.target);
  const res = await fetch('/api/auth/login', {
    method: 'POST',
    headers: { 'Content-Type': 'application/json' },
    body: JSON.stringify({ username: form.get('username'), password: form.get('password') }),
  });
  const error = document.getElementById('login-error');
  if (res.ok) { error.textContent = ''; showUser(); }
  else { error.textContent = (await res.json()).error.message; }
});

showUser();
refreshHealth();
setInterval(refreshHealth, 2000);
