// Input sources of the teleop page: keyboard, gamepad and the viewer's gizmos.
//
// The sources live in the control worker (`teleop-worker.js`), so the 50 Hz loop keeps its
// pace even while the page's thread is busy drawing the 3D view; the page forwards raw device
// events to them (`devices.js`). Every source implements one method, `poll(dtS, context) -> Intent`, called once per
// control tick (50 Hz). An Intent is
//   { dpos:  [[dx, dy, dz], [dx, dy, dz]]  metres to move each arm's target this tick,
//     poses: [pose | null, pose | null]    absolute target poses {pos, quat} (gizmo drags),
//     clutch: bool,                        held: nothing moves the arms,
//     gripperToggle: [bool, bool],         open/close the left/right gripper,
//     actions: string[] }                  'start', 'subtask', 'success', 'failure', 'discard'
// and `context` carries the current targets ({pos, quat} per arm, from the last state) and
// whether the clutch was held on the previous tick. `TeleopController` merges the intents of
// all sources and turns them into protocol commands.
//
// A WebXR controller source plugs in here: the page's XRSession frame loop would post each
// XRInputSource's grip pose (XRFrame.getPose in a 'local-floor' space, turned into the robot
// frame) and its buttons; the source's `poll` maps the poses through the same clutch mapping
// as the gizmo (`beginMapping`/`mapPose`), with squeeze as `clutch` and the trigger as
// `gripperToggle`.

import { beginMapping, mapPose } from './clutch.js';

export const SPEED_M_S = 0.25;
export const FINE_SPEED_M_S = 0.05;

export function emptyIntent() {
  return {
    dpos: [[0, 0, 0], [0, 0, 0]],
    poses: [null, null],
    clutch: false,
    gripperToggle: [false, false],
    actions: [],
  };
}

// Physical keys (KeyboardEvent.code), so the map is the same on every layout.
export const KEY_MOVES = {
  KeyW: [0, [1, 0, 0]], KeyS: [0, [-1, 0, 0]],
  KeyA: [0, [0, 1, 0]], KeyD: [0, [0, -1, 0]],
  KeyE: [0, [0, 0, 1]], KeyQ: [0, [0, 0, -1]],
  KeyI: [1, [1, 0, 0]], KeyK: [1, [-1, 0, 0]],
  KeyJ: [1, [0, 1, 0]], KeyL: [1, [0, -1, 0]],
  KeyO: [1, [0, 0, 1]], KeyU: [1, [0, 0, -1]],
};
export const KEY_GRIPPERS = { KeyF: 0, KeyH: 1 };
export const KEY_ACTIONS = {
  Enter: 'start', KeyN: 'subtask', KeyY: 'success', KeyX: 'failure', Backspace: 'discard',
};
const CLUTCH_KEY = 'Space';
const FINE_KEYS = ['ShiftLeft', 'ShiftRight'];

// Rows of the key map shown on the page: [keys, what they do].
export const KEY_MAP = [
  ['W S · A D · E Q', 'left gripper: fwd/back, left/right, up/down'],
  ['I K · J L · O U', 'right gripper: the same'],
  ['F · H', 'open/close left · right gripper'],
  ['Space', 'hold: clutch (arms stay, re-centre)'],
  ['Shift', 'hold: fine motion, 5 cm/s'],
  ['Enter', 'start the episode'],
  ['N', 'subtask done'],
  ['Y · X', 'finish: success · failure'],
  ['Backspace', 'discard and redo'],
  ['3D view', 'drag a gizmo: the gripper follows 1:1'],
];
export const GAMEPAD_MAP = [
  ['left stick · LB/LT', 'left gripper: fwd/back, left/right · up/down'],
  ['right stick · RB/RT', 'right gripper: the same'],
  ['X · B', 'open/close the left · right gripper'],
  ['A (hold)', 'clutch'],
  ['Start · Y', 'start the episode · subtask done'],
  ['D-pad ↑ ↓ ←', 'finish success · finish failure · discard'],
];

// Key presses arrive as codes from the page (`devices.js` forwards them from every window).
export class KeyboardSource {
  constructor() {
    this.name = 'keyboard';
    this.held = new Set();
    this.pending = { gripperToggle: [false, false], actions: [] };
  }

  static handles(code) {
    return code in KEY_MOVES || code in KEY_GRIPPERS || code in KEY_ACTIONS
      || code === CLUTCH_KEY || FINE_KEYS.includes(code);
  }

  press(code, repeat = false) {
    if (repeat || this.held.has(code)) return;
    this.held.add(code);
    if (code in KEY_GRIPPERS) this.pending.gripperToggle[KEY_GRIPPERS[code]] = true;
    if (code in KEY_ACTIONS) this.pending.actions.push(KEY_ACTIONS[code]);
  }

  release(code) {
    this.held.delete(code);
  }

  // The page lost focus: a key let go now would never report its keyup.
  releaseAll() {
    this.held.clear();
  }

  poll(dtS) {
    const intent = emptyIntent();
    const speed = FINE_KEYS.some((k) => this.held.has(k)) ? FINE_SPEED_M_S : SPEED_M_S;
    for (const code of this.held) {
      const move = KEY_MOVES[code];
      if (!move) continue;
      const [arm, dir] = move;
      for (let i = 0; i < 3; i += 1) intent.dpos[arm][i] += dir[i] * speed * dtS;
    }
    intent.clutch = this.held.has(CLUTCH_KEY);
    intent.gripperToggle = this.pending.gripperToggle;
    intent.actions = this.pending.actions;
    this.pending = { gripperToggle: [false, false], actions: [] };
    return intent;
  }
}

const DEADZONE = 0.15;
const BUTTON = {
  A: 0, B: 1, X: 2, Y: 3, LB: 4, RB: 5, LT: 6, RT: 7, START: 9, UP: 12, DOWN: 13, LEFT: 14,
};

function axis(value) {
  return Math.abs(value) < DEADZONE ? 0 : (value - Math.sign(value) * DEADZONE) / (1 - DEADZONE);
}

// Gamepad snapshots ({id, axes, buttons: [{pressed, value}]}, W3C standard mapping) arrive
// from the page, which polls navigator.getGamepads().
export class GamepadSource {
  constructor() {
    this.name = 'gamepad';
    this.snapshot = null;
    this.previous = [];
  }

  update(snapshot) {
    this.snapshot = snapshot;
  }

  get connected() {
    return this.snapshot ? this.snapshot.id : null;
  }

  poll(dtS) {
    const intent = emptyIntent();
    const pad = this.snapshot;
    if (!pad) {
      this.previous = [];
      return intent;
    }
    const pressed = pad.buttons.map((b) => b.pressed);
    const value = (i) => (pad.buttons[i] ? pad.buttons[i].value : 0);
    const edge = (i) => pressed[i] && !this.previous[i];
    const step = SPEED_M_S * dtS;
    const [lx, ly, rx, ry] = [0, 1, 2, 3].map((i) => axis(pad.axes[i] || 0));
    // Stick up is negative: forward (+x); stick left is negative: left (+y).
    intent.dpos[0] = [-ly * step, -lx * step, (value(BUTTON.LB) - value(BUTTON.LT)) * step];
    intent.dpos[1] = [-ry * step, -rx * step, (value(BUTTON.RB) - value(BUTTON.RT)) * step];
    intent.clutch = Boolean(pressed[BUTTON.A]);
    intent.gripperToggle = [edge(BUTTON.X), edge(BUTTON.B)];
    const actions = [
      [BUTTON.START, 'start'], [BUTTON.Y, 'subtask'], [BUTTON.UP, 'success'],
      [BUTTON.DOWN, 'failure'], [BUTTON.LEFT, 'discard'],
    ];
    intent.actions = actions.filter(([b]) => edge(b)).map(([, a]) => a);
    this.previous = pressed;
    return intent;
  }
}

// Gizmo drags in the 3D view, relayed by the viewer as `viewer_target` messages. A drag is
// a hand: mapped one to one from where it began, re-referenced when the clutch releases.
const DRAG_STALE_MS = 1000;

export class GizmoSource {
  constructor() {
    this.name = 'gizmo';
    this.arms = [0, 1].map(() => ({ dragging: false, pose: null, reference: null, at: 0 }));
  }

  onViewerTarget(message, nowMs = performance.now()) {
    const arm = this.arms[message.arm];
    if (!arm) return;
    arm.pose = { pos: message.pos, quat: message.quat };
    arm.at = nowMs;
    if (message.phase === 'end') {
      arm.dragging = false;
      arm.reference = null;
    } else if (!arm.dragging) {
      arm.dragging = true;
      arm.reference = null; // taken on the next tick, against the current target
    }
  }

  get dragging() {
    return this.arms.some((a) => a.dragging);
  }

  poll(dtS, context, nowMs = performance.now()) {
    const intent = emptyIntent();
    this.arms.forEach((arm, i) => {
      if (arm.dragging && nowMs - arm.at > DRAG_STALE_MS && arm.reference !== null) {
        // No word from the 3D view for a while: treat the drag as released.
        arm.dragging = false;
        arm.reference = null;
      }
      if (!arm.dragging || !context.targets[i]) return;
      if (context.clutch) {
        arm.reference = null;
        return;
      }
      if (arm.reference === null) arm.reference = beginMapping(arm.pose, context.targets[i]);
      intent.poses[i] = mapPose(arm.reference, arm.pose);
    });
    return intent;
  }
}

// The merge of several intents: motions add up, any clutch holds, toggles and actions join.
export function mergeIntents(intents) {
  const merged = emptyIntent();
  for (const intent of intents) {
    for (let arm = 0; arm < 2; arm += 1) {
      for (let i = 0; i < 3; i += 1) merged.dpos[arm][i] += intent.dpos[arm][i];
      merged.poses[arm] = merged.poses[arm] || intent.poses[arm];
      merged.gripperToggle[arm] = merged.gripperToggle[arm] || intent.gripperToggle[arm];
    }
    merged.clutch = merged.clutch || intent.clutch;
    merged.actions.push(...intent.actions);
  }
  return merged;
}
