"""Damped-least-squares inverse kinematics over arrays, with no simulator calls.

Every function accepts any number of leading batch dimensions (for example (K, 2) for K robots
with two arms each), so a fleet shard solves all arms with one set of numpy calls. Positions
are in [m] and the world frame, angles in [rad], quaternions (w, x, y, z). The Jacobians come
from MuJoCo (`mj_jacSite`): rows 0-2 linear velocity [m/rad], rows 3-5 angular velocity.
"""

from __future__ import annotations

import numpy as np

_EPS = 1e-12
_TINY = 1e-300  # a floor for divisors far below any scale that matters


def quat_multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product a ⊗ b of (..., 4) quaternions."""
    aw, ax, ay, az = np.moveaxis(a, -1, 0)
    bw, bx, by, bz = np.moveaxis(b, -1, 0)
    return np.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        axis=-1,
    )


def quat_conjugate(q: np.ndarray) -> np.ndarray:
    """Conjugate (the inverse of a unit quaternion) of (..., 4) quaternions."""
    return q * np.array([1.0, -1.0, -1.0, -1.0])


def quat_normalize(q: np.ndarray) -> np.ndarray:
    """(..., 4) unit quaternions with w >= 0 (one of the two equivalent signs)."""
    q = q / np.maximum(np.linalg.norm(q, axis=-1, keepdims=True), _EPS)
    return np.where(q[..., :1] < 0.0, -q, q)


def _mat_to_candidates() -> tuple[np.ndarray, np.ndarray]:
    """The four pivot candidates of `mat_to_quat` as a linear map of a rotation matrix.

    Returns (A, b), (9, 16) and (16,): row-major matrix entries ``m`` give ``m @ A + b``,
    the (4, 4) candidates flattened, where row k is the quaternion times 4 q_k.
    """
    entry = {f"m{r}{c}": 3 * r + c for r in range(3) for c in range(3)}

    def linear(one: float = 0.0, **coefficients: float) -> np.ndarray:
        column = np.zeros(10)
        column[9] = one
        for name, value in coefficients.items():
            column[entry[name]] = value
        return column

    # Four times the squares of w, x, y, z.
    d_w = linear(1.0, m00=1, m11=1, m22=1)
    d_x = linear(1.0, m00=1, m11=-1, m22=-1)
    d_y = linear(1.0, m00=-1, m11=1, m22=-1)
    d_z = linear(1.0, m00=-1, m11=-1, m22=1)
    s_w, s_x, s_y = linear(m21=1, m12=-1), linear(m02=1, m20=-1), linear(m10=1, m01=-1)
    a_xy, a_xz, a_yz = linear(m01=1, m10=1), linear(m02=1, m20=1), linear(m12=1, m21=1)
    rows = [
        [d_w, s_w, s_x, s_y],
        [s_w, d_x, a_xy, a_xz],
        [s_x, a_xy, d_y, a_yz],
        [s_y, a_xz, a_yz, d_z],
    ]
    table = np.stack([column for row in rows for column in row], axis=1)
    return table[:9], table[9]


_CANDIDATES_A, _CANDIDATES_B = _mat_to_candidates()
_CANDIDATE_DIAG = np.array([0, 5, 10, 15])


def mat_to_quat(mat: np.ndarray) -> np.ndarray:
    """(..., 3, 3) rotation matrices to (..., 4) unit quaternions with w >= 0.

    Shepperd's method: the largest of |w|, |x|, |y|, |z| comes from the diagonal and the others
    from off-diagonal sums and differences, which stays exact for half turns (w = 0), the
    orientation of a gripper pointing straight down. All four candidates come from one matrix
    product, so a batch of a few matrices costs about as little as one (the fleet converts
    each group of robots it steps at once).
    """
    mat = np.asarray(mat)
    batch = mat.shape[:-2]
    flat = mat.reshape(-1, 9)
    candidates = flat @ _CANDIDATES_A + _CANDIDATES_B
    pivot = np.argmax(candidates[:, _CANDIDATE_DIAG], axis=-1)
    q = candidates.reshape(-1, 4, 4)[np.arange(len(flat)), pivot]
    q /= np.maximum(np.sqrt(np.einsum("ij,ij->i", q, q)), _EPS)[:, None]
    q *= np.where(q[:, :1] < 0.0, -1.0, 1.0)
    dtype = np.float32 if mat.dtype == np.float32 else np.float64
    return q.reshape(*batch, 4).astype(dtype, copy=False)


def quat_to_mat(q: np.ndarray) -> np.ndarray:
    """(..., 4) unit quaternions to (..., 3, 3) rotation matrices."""
    w, x, y, z = np.moveaxis(q, -1, 0)
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        axis=-2,
    )


def quat_to_rotvec(q: np.ndarray) -> np.ndarray:
    """(..., 4) unit quaternions to (..., 3) rotation vectors (axis times angle in [rad]),
    taking the shorter of the two equivalent rotations."""
    return _rotvec_of(np.asarray(q, dtype=float))


def _rotvec_of(q: np.ndarray) -> np.ndarray:
    """`quat_to_rotvec` of (..., 4) float quaternions, in few numpy calls.

    The rotation vector is v / |v| times the angle 2 atan2(|v|, |w|), which does not change
    when q is scaled, so q needs no normalization; the sign of w picks the shorter rotation
    (w = 0 counts as positive). atan2 stays exact for small angles, where the scale
    2 atan2(|v|, |w|) / |v| tends to 2 / |w|, so no separate small-angle branch is needed.
    """
    w, v = q[..., 0], q[..., 1:]
    sin_half = np.sqrt(np.einsum("...i,...i->...", v, v))
    scale = np.arctan2(sin_half, np.abs(w))
    scale *= np.where(w < 0.0, -2.0, 2.0)
    # Zero rotations (v = 0) get a zero vector; the floor only avoids dividing by zero.
    scale /= np.maximum(sin_half, _TINY)
    return v * scale[..., None]


def rotvec_to_quat(rotvec: np.ndarray) -> np.ndarray:
    """(..., 3) rotation vectors in [rad] to (..., 4) unit quaternions."""
    angle = np.linalg.norm(rotvec, axis=-1, keepdims=True)
    axis = rotvec / np.maximum(angle, _EPS)
    return np.concatenate([np.cos(angle / 2), axis * np.sin(angle / 2)], axis=-1)


def orientation_error(target_quat: np.ndarray, current_quat: np.ndarray) -> np.ndarray:
    """Rotation vector that turns the current orientation into the target one.

    Args:
        target_quat: (..., 4) target orientations.
        current_quat: (..., 4) current orientations.

    Returns:
        (..., 3) rotation vector in [rad], world frame: target = exp(err) * current.
    """
    return _rotvec_of(_times_conjugate(np.asarray(target_quat), np.asarray(current_quat)))


# target ⊗ conj(current) = M(target) @ current, where M's entry (k, j) is
# _TIMES_CONJ_SIGN[k, j] * target[_TIMES_CONJ_INDEX[k, j]].
_TIMES_CONJ_INDEX = np.array([[0, 1, 2, 3], [1, 0, 3, 2], [2, 3, 0, 1], [3, 2, 1, 0]])
_TIMES_CONJ_SIGN = np.array(
    [[1.0, 1.0, 1.0, 1.0], [1.0, -1.0, 1.0, -1.0], [1.0, -1.0, -1.0, 1.0], [1.0, 1.0, -1.0, -1.0]]
)


def _times_conjugate(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a ⊗ conj(b) of (..., 4) quaternions (broadcast), as one batched matrix-vector product."""
    return np.matmul(a[..., _TIMES_CONJ_INDEX] * _TIMES_CONJ_SIGN, b[..., None])[..., 0]


def pose_error(
    target_pos: np.ndarray,
    target_quat: np.ndarray,
    current_pos: np.ndarray,
    current_quat: np.ndarray,
) -> np.ndarray:
    """(..., 6) task-space error: position error in [m] then orientation error in [rad]."""
    return np.concatenate(
        [target_pos - current_pos, orientation_error(target_quat, current_quat)], axis=-1
    )


def hinge_jacobian(axes: np.ndarray, anchors: np.ndarray, point: np.ndarray) -> np.ndarray:
    """Geometric Jacobian of a point moved by a chain of hinge joints.

    Column j is (axis_j x (point - anchor_j), axis_j): the point's linear and angular
    velocity per unit joint speed. Same as MuJoCo's mj_jacSite for hinge-only chains.

    Args:
        axes: (..., n, 3) joint axes in the world frame (MjData.xaxis).
        anchors: (..., n, 3) joint anchors in [m] (MjData.xanchor).
        point: (..., 3) the point in [m].

    Returns:
        (..., 6, n) Jacobian: rows 0-2 in [m/rad], rows 3-5 dimensionless. It is the
        transposed view of a C-contiguous (..., n, 6) array, whose rows `dls_step` uses as is.
    """
    axes = np.asarray(axes, dtype=float)
    arm = np.asarray(point)[..., None, :] - anchors  # (..., n, 3)
    rows = np.empty((*np.broadcast_shapes(axes.shape, arm.shape)[:-1], 6))
    # The cross product component by component: each operand is a strided view that numpy
    # walks in one loop, where np.cross pays for moving axes and for temporaries.
    a_x, a_y, a_z = axes[..., 0], axes[..., 1], axes[..., 2]
    r_x, r_y, r_z = arm[..., 0], arm[..., 1], arm[..., 2]
    l_x, l_y, l_z = rows[..., 0], rows[..., 1], rows[..., 2]
    np.multiply(a_y, r_z, out=l_x)
    l_x -= a_z * r_y
    np.multiply(a_z, r_x, out=l_y)
    l_y -= a_x * r_z
    np.multiply(a_x, r_y, out=l_z)
    l_z -= a_y * r_x
    rows[..., 3:] = axes
    return np.swapaxes(rows, -1, -2)


def dls_step(jac: np.ndarray, err: np.ndarray, damping: float) -> np.ndarray:
    """Damped least squares: dq = J^T (J J^T + λ² I)^-1 e.

    Args:
        jac: (..., 6, n) task Jacobian.
        err: (..., 6) task-space error ([m] and [rad]).
        damping: λ; larger values trade accuracy near singularities for smaller steps.

    Returns:
        (..., n) joint step in [rad].
    """
    jac_c, jac_t = _contiguous_pair(jac)
    return _dls_step(jac_c, jac_t, err, damping)


def _contiguous_pair(jac: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """C-contiguous copies of (..., 6, n) J and of its transpose (..., n, 6).

    Batched matrix products of small matrices are several times faster on contiguous
    operands; at most one of the two needs a copy when jac comes from `hinge_jacobian`.
    """
    jac = np.asarray(jac, dtype=float)
    return np.ascontiguousarray(jac), np.ascontiguousarray(np.swapaxes(jac, -1, -2))


def _dls_step(jac: np.ndarray, jac_t: np.ndarray, err: np.ndarray, damping: float) -> np.ndarray:
    """`dls_step` with (..., 6, n) J and (..., n, 6) J^T both C-contiguous."""
    jjt = np.matmul(jac, jac_t)
    diagonal = np.einsum("...ii->...i", jjt)  # a writable view of the diagonals
    diagonal += damping**2
    y = np.linalg.solve(jjt, err[..., None])
    return np.matmul(jac_t, y)[..., 0]


def _times(jac: np.ndarray, x: np.ndarray) -> np.ndarray:
    """J x of (..., m, n) J and (..., n) x: (..., m)."""
    return np.matmul(jac, x[..., None])[..., 0]


def limit_joint_step(dq: np.ndarray, max_step: np.ndarray) -> np.ndarray:
    """Scale each joint step uniformly so that no joint exceeds its limit.

    Uniform scaling keeps the direction of the end-effector motion, unlike clipping joints
    one by one.

    Args:
        dq: (..., n) joint steps in [rad].
        max_step: (..., n) largest allowed magnitude per joint in [rad] (broadcastable).

    Returns:
        (..., n) the scaled steps.
    """
    ratios = np.abs(dq)
    ratios /= max_step
    # A running maximum over the few joints: numpy's reductions along a short last axis
    # cost several times more per row.
    ratio = ratios[..., :1].copy()
    for j in range(1, ratios.shape[-1]):
        np.maximum(ratio, ratios[..., j : j + 1], out=ratio)
    return dq / np.maximum(ratio, 1.0, out=ratio)


def clamp_to_box(pos: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> tuple[np.ndarray, ...]:
    """Clamp positions into an axis-aligned box.

    Args:
        pos: (..., 3) positions in [m].
        lower: (..., 3) lower corner in [m] (broadcastable).
        upper: (..., 3) upper corner in [m] (broadcastable).

    Returns:
        (clamped (..., 3), was_clamped (...,) bool).
    """
    clamped = np.clip(pos, lower, upper)
    return clamped, np.any(clamped != pos, axis=-1)


def ik_joint_update(
    q_cmd: np.ndarray,
    q_meas: np.ndarray,
    jac: np.ndarray,
    ee_pos: np.ndarray,
    ee_quat: np.ndarray,
    target_pos: np.ndarray,
    target_quat: np.ndarray,
    joint_lower: np.ndarray,
    joint_upper: np.ndarray,
    max_step: np.ndarray,
    damping: float = 0.03,
    iterations: int = 1,
) -> tuple[np.ndarray, np.ndarray]:
    """One control tick of IK: move the commanded joints toward the pose target.

    The pose at the commanded joints is predicted from the measured pose with the Jacobian,
    x(q_cmd) ≈ x(q_meas) + J (q_cmd - q_meas), so no extra forward kinematics is needed and a
    servo lagging behind its command does not make the command run away.

    Args:
        q_cmd: (..., n) joint command from the previous tick in [rad].
        q_meas: (..., n) measured joint angles in [rad] at which jac and ee_* were taken.
        jac: (..., 6, n) Jacobian at q_meas.
        ee_pos: (..., 3) measured end-effector position in [m].
        ee_quat: (..., 4) measured end-effector orientation.
        target_pos: (..., 3) target position in [m].
        target_quat: (..., 4) target orientation.
        joint_lower: (..., n) lower joint limits in [rad].
        joint_upper: (..., n) upper joint limits in [rad].
        max_step: (..., n) largest joint change per tick in [rad] (velocity limit × period).
        damping: DLS damping λ.
        iterations: Gauss-Newton iterations on the linearized model.

    Returns:
        (new q_cmd (..., n) in [rad], predicted residual error (..., 6)).
    """
    jac, jac_t = _contiguous_pair(jac)
    base_err = pose_error(target_pos, target_quat, ee_pos, ee_quat)
    q_new = q_cmd
    for _ in range(iterations):
        err = base_err - _times(jac, q_new - q_meas)
        q_trial = q_new + _dls_step(jac, jac_t, err, damping)
        # The velocity limit bounds the whole tick's change, however many iterations ran.
        q_new = q_cmd + limit_joint_step(q_trial - q_cmd, max_step)
        # np.clip's two ufuncs without its wrapper's cost.
        np.minimum(np.maximum(q_new, joint_lower, out=q_new), joint_upper, out=q_new)
    residual = base_err - _times(jac, q_new - q_meas)
    return q_new, residual
