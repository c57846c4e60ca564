// Forward kinematics of the workcell model (GET /api/replay/model) from a recorded frame,
// computed as MuJoCo's mj_kinematics does, so the browser draws exactly what MuJoCo would.
//
// Bodies come parents first. Each body starts at its parent's pose composed with its own
// pos/quat; its joints then apply in order: a slide moves the body along the joint axis
// (rotated into the world) by q - qpos0; a hinge rotates it by q - qpos0 about the axis
// through the joint's anchor (the anchor stays put). A free object's body takes its
// recorded pose as it is. A geom's world pose is its body's composed with the geom's
// pos/quat. Quaternions are (w, x, y, z) like MuJoCo's; lengths in m. No three.js here.

// a ⊗ b (Hamilton product), written into out (length 4) at offset o.
export function mulQuat(a, b, out = new Float64Array(4), o = 0) {
  const [aw, ax, ay, az] = [a[0], a[1], a[2], a[3]];
  const [bw, bx, by, bz] = [b[0], b[1], b[2], b[3]];
  out[o] = aw * bw - ax * bx - ay * by - az * bz;
  out[o + 1] = aw * bx + ax * bw + ay * bz - az * by;
  out[o + 2] = aw * by - ax * bz + ay * bw + az * bx;
  out[o + 3] = aw * bz + ax * by - ay * bx + az * bw;
  return out;
}

// v rotated by the unit quaternion q.
export function rotate(q, v, out = new Float64Array(3)) {
  const [w, x, y, z] = [q[0], q[1], q[2], q[3]];
  const [vx, vy, vz] = [v[0], v[1], v[2]];
  // t = 2 q_vec × v; v' = v + w t + q_vec × t
  const tx = 2 * (y * vz - z * vy);
  const ty = 2 * (z * vx - x * vz);
  const tz = 2 * (x * vy - y * vx);
  out[0] = vx + w * tx + (y * tz - z * ty);
  out[1] = vy + w * ty + (z * tx - x * tz);
  out[2] = vz + w * tz + (x * ty - y * tx);
  return out;
}

export function conjugate(q) {
  return [q[0], -q[1], -q[2], -q[3]];
}

export function normalize(q) {
  const n = Math.hypot(q[0], q[1], q[2], q[3]);
  if (!(n > 0)) return [1, 0, 0, 0];
  return [q[0] / n, q[1] / n, q[2] / n, q[3] / n];
}

function axisAngle(axis, angle) {
  const s = Math.sin(angle / 2);
  return [Math.cos(angle / 2), axis[0] * s, axis[1] * s, axis[2] * s];
}

export class Kinematics {
  // model: the /api/replay/model body; jointNames, objectNames: the replay's column and
  // row names (joints are looked up by name, so a file with another column order works).
  constructor(model, jointNames = model.joint_names, objectNames = model.object_names) {
    this.model = model;
    this.nbody = model.bodies.length;
    this.xpos = new Float64Array(this.nbody * 3);
    this.xquat = new Float64Array(this.nbody * 4);
    this.xquat[0] = 1;
    const columns = new Map(jointNames.map((name, i) => [name, i]));
    const rows = new Map(objectNames.map((name, i) => [name, i]));
    this.joints = model.bodies.map((body) => body.joints.map((joint) => ({
      ...joint,
      column: columns.has(joint.name) ? columns.get(joint.name) : joint.qpos_index,
    })));
    this.objectRow = model.bodies.map((body) => (
      body.object === null ? null : rows.get(model.object_names[body.object]) ?? body.object));
  }

  // Body poses of one frame. qpos: the frame's joint positions (indexable by column);
  // objectPos (m*3) and objectQuat (m*4): the frame's object poses, flat.
  update(qpos, objectPos, objectQuat) {
    const { xpos, xquat } = this;
    const pos = new Float64Array(3);
    const quat = new Float64Array(4);
    const tmp = new Float64Array(3);
    for (let b = 1; b < this.nbody; b++) {
      const body = this.model.bodies[b];
      const row = this.objectRow[b];
      if (row !== null) {
        const q = normalize([objectQuat[row * 4], objectQuat[row * 4 + 1],
          objectQuat[row * 4 + 2], objectQuat[row * 4 + 3]]);
        xpos.set([objectPos[row * 3], objectPos[row * 3 + 1], objectPos[row * 3 + 2]], b * 3);
        xquat.set(q, b * 4);
        continue;
      }
      const p = body.parent;
      const parentQuat = xquat.subarray(p * 4, p * 4 + 4);
      rotate(parentQuat, body.pos, tmp);
      for (let i = 0; i < 3; i++) pos[i] = xpos[p * 3 + i] + tmp[i];
      mulQuat(parentQuat, body.quat, quat);
      for (const joint of this.joints[b]) {
        const q = qpos[joint.column] - joint.qpos0;
        if (joint.type === 'slide') {
          rotate(quat, joint.axis, tmp);
          for (let i = 0; i < 3; i++) pos[i] += tmp[i] * q;
        } else {
          const anchor = rotate(quat, joint.pos);
          for (let i = 0; i < 3; i++) anchor[i] += pos[i];
          mulQuat(quat.slice(), axisAngle(joint.axis, q), quat);
          rotate(quat, joint.pos, tmp);
          for (let i = 0; i < 3; i++) pos[i] = anchor[i] - tmp[i];
        }
      }
      xpos.set(pos, b * 3);
      xquat.set(normalize(quat), b * 4);
    }
  }

  // World pose of a point rigidly attached to body b at local pos/quat.
  attached(b, localPos, localQuat) {
    const bodyQuat = this.xquat.subarray(b * 4, b * 4 + 4);
    const pos = rotate(bodyQuat, localPos);
    for (let i = 0; i < 3; i++) pos[i] += this.xpos[b * 3 + i];
    return { pos, quat: mulQuat(bodyQuat, localQuat) };
  }

  // World pose of geom g (an index into model.geoms) after the last update().
  geomPose(g) {
    const geom = this.model.geoms[g];
    return this.attached(geom.body, geom.pos, geom.quat);
  }

  // The ghost of one arm: its palm and pads moved rigidly so that the grasp site sits on
  // the commanded target. Returns [{geom, pos, quat}] after the last update().
  ghostPoses(arm, targetPos, targetQuat) {
    const ghost = this.model.ghost[arm];
    const site = this.attached(ghost.site_body, ghost.site_pos, ghost.site_quat);
    const move = mulQuat(normalize(targetQuat), conjugate(site.quat));
    return ghost.geoms.map((g) => {
      const pose = this.geomPose(g);
      const offset = [pose.pos[0] - site.pos[0], pose.pos[1] - site.pos[1], pose.pos[2] - site.pos[2]];
      const pos = rotate(move, offset);
      for (let i = 0; i < 3; i++) pos[i] += targetPos[i];
      return { geom: g, pos, quat: mulQuat(move, pose.quat) };
    });
  }
}
