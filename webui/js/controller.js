// The teleop control loop: every input source merged into protocol commands, at 50 Hz.
//
// It runs in a worker (`teleop-worker.js`) next to the tutor socket. Nothing is sent while no
// input is active or the clutch is held, so the robot's deadman holds it 200 ms after the
// operator lets go, exactly as for any other client of the protocol.

import { GamepadSource, GizmoSource, KeyboardSource, mergeIntents } from './input.js';

export const TICK_MS = 20;
export const DEADMAN_MS = 200;
const DRIVABLE = new Set(['teleop', 'hold']);
// A start or finish the robot has not answered within this long is given up on.
export const PENDING_TIMEOUT_MS = 20000;
export const UNDETECTED_SUCCESS =
  'The simulator did not detect success. Mark as success anyway?';

function poseOf(state, arm) {
  return {
    pos: state.target_pos.slice(3 * arm, 3 * arm + 3),
    quat: state.target_quat.slice(4 * arm, 4 * arm + 4),
  };
}

// Command → state latency: a state reflecting a new command carries that command's time.
export class LatencyMeter {
  constructor(size = 50) { this.size = size; this.samples = []; this.lastSeq = -1; }

  observe(state, nowMs) {
    if (state.seq <= this.lastSeq || !state.t_client) return;
    this.lastSeq = state.seq;
    this.samples.push(nowMs - state.t_client);
    if (this.samples.length > this.size) this.samples.shift();
  }

  median() {
    if (!this.samples.length) return null;
    const sorted = [...this.samples].sort((a, b) => a - b);
    return sorted[Math.floor(sorted.length / 2)];
  }
}

export class TeleopController {
  constructor(socket, notify) {
    this.socket = socket;
    this.notify = notify;
    this.keyboard = new KeyboardSource();
    this.gamepad = new GamepadSource();
    this.gizmo = new GizmoSource();
    this.sources = [this.keyboard, this.gamepad, this.gizmo];
    this.robotId = null;
    this.assignment = null;
    this.state = null;
    this.seq = 0;
    this.gripper = [1, 1];
    this.clutch = false;
    this.lastSentAt = -Infinity;
    this.sent = 0;
    this.marks = 0;
    // The start or finish sent and not yet reflected in a state: the robot is resetting.
    this.pending = null;
    this.latency = new LatencyMeter();
    this.stateTimes = [];
    this.lastTick = performance.now();
  }

  start() {
    setInterval(() => this.tick(), TICK_MS);
  }

  get recording() {
    return Boolean(this.state && this.state.episode_id && DRIVABLE.has(this.state.state));
  }

  tick() {
    const now = performance.now();
    const dtS = Math.min((now - this.lastTick) / 1000, 0.1);
    this.lastTick = now;
    if (this.pending) this.settlePending(this.state);
    const targets = this.state ? [poseOf(this.state, 0), poseOf(this.state, 1)] : [null, null];
    const intent = mergeIntents(this.sources.map((s) => s.poll(dtS, { targets, clutch: this.clutch })));
    this.clutch = intent.clutch;
    for (const action of intent.actions) this.action(action);
    let gripperChanged = false;
    intent.gripperToggle.forEach((toggle, arm) => {
      if (!toggle) return;
      this.gripper[arm] = this.gripper[arm] > 0.5 ? 0 : 1;
      gripperChanged = true;
    });
    if (!this.recording) return;
    const gripper = [...this.gripper];
    const moving = intent.dpos.some((d) => d.some((v) => v !== 0));
    if (!intent.clutch && intent.poses.some((p) => p !== null)) {
      this.command({
        kind: 'target',
        pos: intent.poses.map((p, arm) => (p || targets[arm]).pos),
        quat: intent.poses.map((p, arm) => (p || targets[arm]).quat),
        active: intent.poses.map((p) => p !== null),
        gripper,
      });
    } else if (!intent.clutch && moving) {
      this.command({ kind: 'delta', dpos: intent.dpos, gripper });
    } else if (gripperChanged) {
      this.command({ kind: 'target', gripper });
    }
  }

  command(fields) {
    // Clock-based so a reloaded page still sends sequence numbers above its earlier ones.
    this.seq = Math.max(this.seq + 1, Date.now());
    if (this.socket.send({ type: 'command', seq: this.seq, t_client: Date.now(), ...fields })) {
      this.lastSentAt = performance.now();
      this.sent += 1;
    }
  }

  // `confirmed`: the tutor already agreed to mark a success the simulator did not detect.
  action(name, confirmed = false) {
    if (!this.robotId) return;
    if (name === 'start') {
      if (this.state && this.state.state === 'idle' && !this.state.episode_id && !this.pending) {
        if (this.socket.send({ type: 'start' })) this.setPending('start');
      }
      return;
    }
    if (!this.recording) return;
    if (name === 'subtask') {
      const names = (this.assignment && this.assignment.subtasks) || [];
      this.socket.send({ type: 'subtask', name: names[this.marks] ?? null });
      this.marks += 1;
      this.notify({ type: 'toast', text: `subtask ${this.marks} marked done` });
    } else if (name === 'success' && !confirmed && !(this.state && this.state.success)) {
      this.notify({ type: 'confirm', name, text: UNDETECTED_SUCCESS });
    } else if (name === 'success' || name === 'failure') {
      if (this.socket.send({ type: 'finish', outcome: name })) this.setPending('finish');
    } else if (name === 'discard') {
      if (this.socket.send({ type: 'discard' })) this.setPending('finish');
    }
  }

  setPending(kind) {
    this.pending = { kind, since: performance.now() };
    this.notify(this.status()); // now, not at the next snapshot: a reset can be that short
  }

  // Whether the state shows the pending start or finish done (or it is given up on).
  settlePending(state) {
    const p = this.pending;
    if (!p) return;
    const done = p.kind === 'start'
      ? Boolean(state && state.episode_id && DRIVABLE.has(state.state))
      : Boolean(state && !state.episode_id && state.state === 'idle');
    if (done) {
      this.pending = null;
    } else if (performance.now() - p.since > PENDING_TIMEOUT_MS) {
      this.pending = null;
      this.notify({ type: 'toast', text: 'the robot did not answer; try again' });
    }
  }

  onAssigned(message) {
    this.assignment = message;
    this.robotId = message.robot_id;
  }

  onReleased() {
    this.robotId = null;
    this.assignment = null;
    this.state = null;
    this.pending = null;
  }

  // The server refused something: nothing is pending any more.
  onError() {
    this.pending = null;
  }

  onState(state) {
    if (state.robot_id !== this.robotId) return;
    this.latency.observe(state, Date.now());
    this.stateTimes.push(performance.now());
    while (this.stateTimes.length > 50) this.stateTimes.shift();
    const wasRecording = this.recording;
    this.state = state;
    this.settlePending(state);
    if (wasRecording !== this.recording) this.resetEpisode();
  }

  resetEpisode() {
    this.gripper = [1, 1];
    this.marks = 0;
  }

  stateRateHz() {
    const t = this.stateTimes;
    if (t.length < 2 || performance.now() - t[t.length - 1] > 1000) return null;
    return ((t.length - 1) * 1000) / (t[t.length - 1] - t[0]);
  }

  // What the page shows, a few times a second.
  status() {
    const s = this.state;
    return {
      type: 'status',
      robotId: this.robotId,
      recording: this.recording,
      // 'start' or 'finish' while the robot resets for it, 'reset' for any other reset.
      pending: this.pending ? this.pending.kind : (s && s.state === 'resetting' ? 'reset' : null),
      state: s && {
        state: s.state, episode_id: s.episode_id, ee_pos: s.ee_pos, gripper: s.gripper,
        target_pos: s.target_pos, target_quat: s.target_quat,
        clamped: s.clamped, subtasks_done: s.subtasks_done, seq: s.seq,
      },
      latencyMs: this.latency.median(),
      stateRateHz: this.stateRateHz(),
      holding: this.recording && performance.now() - this.lastSentAt > DEADMAN_MS,
      clutch: this.clutch,
      gripperCommand: [...this.gripper],
      marks: this.marks,
      sent: this.sent,
      keys: this.keyboard.held.size,
      gamepad: this.gamepad.connected,
      dragging: this.gizmo.dragging,
      socketOpen: this.socket.open,
    };
  }
}
