// The "Replay" link of an episode in the lists: only for an episode that has ended and has
// its file (a recording or discarded one has nothing to play back yet).

const REPLAYABLE = new Set(['finished', 'recovered', 'failed']);

export function replayUrl(episodeId, { blind = false } = {}) {
  return `/episodes/${encodeURIComponent(episodeId)}/replay${blind ? '?blind=true' : ''}`;
}

// A table cell's content for one EpisodePublic: a link, or a dash.
export function replayLink(episode) {
  if (!REPLAYABLE.has(episode.status) || !episode.download_url) return document.createTextNode('—');
  const a = document.createElement('a');
  a.href = replayUrl(episode.id);
  a.className = 'replay-link';
  a.textContent = 'Replay';
  return a;
}
