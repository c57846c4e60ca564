// How an episode's outcome reads in the lists: the tutor's call next to the simulator's
// own success check, so a success only the tutor saw is never shown as a plain success.

// [label, badge class, tooltip] of one EpisodePublic.
export function describeOutcome(episode) {
  const outcome = episode.outcome;
  const detected = episode.summary ? episode.summary.success_detected : undefined;
  if (outcome === 'success' && detected === false) {
    return ['success (tutor) · not detected', 'disputed',
      'The tutor marked success; the simulator did not detect the task as done.'];
  }
  if (outcome === 'failure' && detected === true) {
    return ['failure (tutor) · success detected', 'disputed',
      'The tutor marked failure; the simulator detected the task as done.'];
  }
  if (outcome === 'success' && detected === true) {
    return ['success', 'success', 'Marked success by the tutor and detected by the simulator.'];
  }
  const label = outcome || episode.status;
  return [label, label, ''];
}

export function outcomeBadge(episode) {
  const [label, kind, title] = describeOutcome(episode);
  const span = document.createElement('span');
  span.className = `badge ${kind}`;
  span.textContent = label;
  if (title) span.title = title;
  return span;
}
