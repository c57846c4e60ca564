// One-to-one pose mapping with a clutch, as pure functions (no DOM, no I/O).
//
// A mapping starts from a reference: where the hand (gizmo, tracked controller) and the
// gripper target were at that instant. Afterwards the target moves exactly as the hand moved
// since then: the same distance in metres, the same rotation. Pressing the clutch stops the
// mapping; releasing it takes a new reference, so the operator can re-centre the hand while
// the gripper stays put. Poses are {pos: [x, y, z] in m, quat: [w, x, y, z]}, robot frame.

export function quatMultiply(a, b) {
  const [aw, ax, ay, az] = a;
  const [bw, bx, by, bz] = b;
  return [
    aw * bw - ax * bx - ay * by - az * bz,
    aw * bx + ax * bw + ay * bz - az * by,
    aw * by - ax * bz + ay * bw + az * bx,
    aw * bz + ax * by - ay * bx + az * bw,
  ];
}

export function quatConjugate([w, x, y, z]) {
  return [w, -x, -y, -z];
}

export function quatNormalize(q) {
  const n = Math.hypot(...q) || 1;
  const s = q[0] < 0 ? -1 / n : 1 / n; // w >= 0: one of the two equal signs
  return q.map((v) => v * s);
}

export function beginMapping(hand, target) {
  return {
    hand: { pos: [...hand.pos], quat: [...hand.quat] },
    target: { pos: [...target.pos], quat: [...target.quat] },
  };
}

// The target for the current hand pose: reference target moved by the hand's motion.
export function mapPose(reference, hand) {
  const pos = reference.target.pos.map((v, i) => v + hand.pos[i] - reference.hand.pos[i]);
  const turn = quatMultiply(hand.quat, quatConjugate(reference.hand.quat));
  return { pos, quat: quatNormalize(quatMultiply(turn, reference.target.quat)) };
}

export function distance(a, b) {
  return Math.hypot(...a.map((v, i) => v - b[i]));
}
