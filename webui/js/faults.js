// A robot's last fault as the shard reported it: the reason and when, for the robot pages.

// Fill `cell` with the fault (`{at, reason}` from /api/robots), or "none".
export function renderFault(cell, fault) {
  if (!fault) {
    cell.replaceChildren('none');
    return;
  }
  const badge = document.createElement('span');
  badge.className = 'badge fault';
  badge.textContent = 'fault';
  const reason = document.createElement('span');
  reason.className = 'fault-reason';
  reason.textContent = fault.reason;
  const when = document.createElement('time');
  when.dateTime = fault.at;
  when.className = 'muted';
  when.textContent = new Date(fault.at).toLocaleString();
  cell.replaceChildren(badge, ' ', reason, ' · ', when);
}
