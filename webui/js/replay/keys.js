// The replay's keyboard, as in a video editor: space play/pause, J/K/L slower/pause/faster,
// ←/→ one frame back/on (with Shift: one second), Home/End the first/last frame.
//
//   const unbind = bindReplayKeys(player, { extra: { u: () => thumbs(true) } });
//
// Keys typed into a form field, or pressed with Ctrl, Alt or Meta, are left alone. `extra`
// maps more keys (KeyboardEvent.key, lower case for letters) to handlers, so a labeling page
// adds its own (U/D thumbs, 1/2/3 pick, Enter submit) to the same listener.

export const SPEEDS = [0.25, 0.5, 1, 2, 4];

export function slower(speed) {
  return [...SPEEDS].reverse().find((s) => s < speed - 1e-9) ?? SPEEDS[0];
}

export function faster(speed) {
  return SPEEDS.find((s) => s > speed + 1e-9) ?? SPEEDS.at(-1);
}

function typing(target) {
  if (!(target instanceof HTMLElement)) return false;
  if (target.isContentEditable) return true;
  if (target instanceof HTMLTextAreaElement || target instanceof HTMLSelectElement) return true;
  return target instanceof HTMLInputElement && !['checkbox', 'radio', 'button', 'range'].includes(target.type);
}

export function bindReplayKeys(player, { target = document, extra = {} } = {}) {
  const seconds = (s) => Math.max(1, Math.round(s * (player.replay?.header.fps || 50)));
  const actions = {
    ' ': () => player.toggle(),
    k: () => player.pause(),
    j: () => player.setSpeed(slower(player.speed)),
    l: () => { if (player.playing) player.setSpeed(faster(player.speed)); else player.play(); },
    ArrowLeft: (e) => player.step(e.shiftKey ? -seconds(1) : -1),
    ArrowRight: (e) => player.step(e.shiftKey ? seconds(1) : 1),
    Home: () => player.seek(player.startTime),
    End: () => player.seek(player.duration),
    ...extra,
  };
  const onKey = (event) => {
    if (event.ctrlKey || event.metaKey || event.altKey || typing(event.target)) return;
    const key = event.key.length === 1 ? event.key.toLowerCase() : event.key;
    const action = actions[key];
    if (!action) return;
    event.preventDefault();
    action(event);
  };
  target.addEventListener('keydown', onKey);
  return () => target.removeEventListener('keydown', onKey);
}
