// The teleop page's control worker: the tutor socket and the 50 Hz command loop, off the
// page's thread so drawing the 3D view never delays a command.

import { TeleopController } from './controller.js';
import { TutorSocket } from './socket.js';

const STATUS_MS = 100;
const post = (message) => self.postMessage(message);
const socket = new TutorSocket();
const ctl = new TeleopController(socket, post);

// Server messages the page needs as they happen (the rest arrives as status snapshots).
const FORWARDED = ['assigned', 'released', 'episode', 'queue', 'error'];

socket
  .on('assigned', (m) => ctl.onAssigned(m))
  .on('released', () => ctl.onReleased())
  .on('state', (m) => ctl.onState(m))
  .on('episode', () => ctl.resetEpisode())
  .on('error', (m) => { if (m.code !== 'rate_limited') ctl.onError(); })
  .on('viewer_target', (m) => { if (m.robot_id === ctl.robotId) ctl.gizmo.onViewerTarget(m); })
  .on('*', (m) => { if (FORWARDED.includes(m.type)) post({ type: 'server', message: m }); })
  .on('open', () => post({ type: 'socket', open: true }))
  .on('close', (m) => post({ type: 'socket', open: false, code: m.code }));

self.onmessage = ({ data }) => {
  if (data.type === 'key') {
    if (data.down) ctl.keyboard.press(data.code, data.repeat);
    else ctl.keyboard.release(data.code);
  } else if (data.type === 'blur') {
    ctl.keyboard.releaseAll();
  } else if (data.type === 'gamepad') {
    ctl.gamepad.update(data.snapshot);
  } else if (data.type === 'action') {
    ctl.action(data.name, Boolean(data.confirmed));
  } else if (data.type === 'send') {
    socket.send(data.message);
  }
};

socket.connect();
ctl.start();
setInterval(() => post(ctl.status()), STATUS_MS);
