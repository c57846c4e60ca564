// Device events on the page's thread, forwarded to the control worker as plain messages.

import { KeyboardSource } from './input.js';

const FORM_TAGS = ['INPUT', 'TEXTAREA', 'SELECT'];

// Listen on a window: the page's, and the embedded 3D view's (same origin), so keys work
// whichever has the focus. Capture phase, so the 3D view's own camera keys never see ours.
export function forwardKeys(win, post) {
  const handle = (down) => (event) => {
    if (!KeyboardSource.handles(event.code) || event.ctrlKey || event.metaKey || event.altKey) {
      return;
    }
    if (event.target && FORM_TAGS.includes(event.target.tagName)) return;
    event.preventDefault();
    event.stopPropagation();
    post({ type: 'key', code: event.code, down, repeat: event.repeat });
  };
  win.addEventListener('keydown', handle(true), true);
  win.addEventListener('keyup', handle(false), true);
  win.addEventListener('blur', () => post({ type: 'blur' }));
}

// The first standard-mapping gamepad as a plain snapshot, or null.
export function readGamepad(nav = navigator) {
  const pads = nav.getGamepads ? Array.from(nav.getGamepads()) : [];
  const pad = pads.find((p) => p && p.connected && p.mapping === 'standard');
  if (!pad) return null;
  return {
    id: pad.id,
    axes: Array.from(pad.axes),
    buttons: pad.buttons.map((b) => ({ pressed: b.pressed, value: b.value })),
  };
}
