"""The Sonny robot and its workcell as MJCF, generated in Python.

Sonny (DF1 report, Fig. 3) is a stationary torso with a head and two 6-DoF arms of about
900 mm reach (shoulder to grasp point) sized to lift 5 kg, each ending in a 1-DoF parallel-jaw
gripper and a wrist camera; a third camera sits in the head. Geometry is primitives only so a
physics step stays cheap. Arm joints are position servos. The two fingers of a gripper are
driven by one actuator through a tendon on their mean opening and kept symmetric by a stiff
synchronizing tendon on their difference; a spring tendon, unlike an equality constraint,
adds no constraint rows, which keeps an idle robot's step free of the constraint solver.

Joint layout per arm (zero configuration points the arm straight forward, +x):
shoulder_yaw (z), shoulder_pitch (y, positive lowers the arm), elbow (y), forearm_roll (x),
wrist_pitch (y), wrist_roll (x). The last three axes meet at the wrist centre (spherical wrist).
"""

from __future__ import annotations

import mujoco
import numpy as np

from sim_fleet.frames import ARMS
from sim_fleet.robot import workcell

# Physics: a 10 ms step with implicitfast keeps the servos, the grasps (pyramidal cones plus
# noslip) and the 5 kg lift stable, and a 50 Hz control tick needs only 2 substeps, which
# the fleet's CPU budget requires; 5 ms also works at twice the physics cost per tick.
TIMESTEP_S = 0.01

SHOULDER_Z = 1.05
SHOULDER_HALF_SPAN_Y = 0.20
UPPER_ARM_M = 0.40
FOREARM_M = 0.38
# Wrist centre to the grasp point between the finger pads.
HAND_M = 0.143
REACH_M = UPPER_ARM_M + FOREARM_M + HAND_M

ARM_JOINTS = (
    "shoulder_yaw",
    "shoulder_pitch",
    "elbow",
    "forearm_roll",
    "wrist_pitch",
    "wrist_roll",
)
FINGER_JOINTS = ("finger_a", "finger_b")
CAMERA_NAMES = ("head_cam", "left_wrist_cam", "right_wrist_cam")
FINGER_TRAVEL_M = 0.05  # per finger, so the jaw opens to 100 mm (the stop sits 2 mm beyond)
GRIPPER_CTRL_CLOSED_M = -0.01  # squeezes past closed so a grasped object feels the full force

# Joint ranges in [rad]; the elbow bends one way only, which keeps IK in the elbow-up branch.
ARM_JOINT_RANGES = (
    (-1.7, 1.7),
    (-1.8, 1.8),
    (0.0, 2.8),
    (-3.1, 3.1),
    (-2.3, 2.3),
    (-3.1, 3.1),
)
# Peak joint speeds in [rad/s] used by the controller's velocity limit.
ARM_JOINT_SPEED_LIMITS = (2.5, 2.5, 3.0, 4.0, 4.0, 5.0)

# The grasp point at (0.40, ±0.22, 1.00) m pointing straight down (left arm;
# the right arm mirrors yaw and roll joints).
HOME_ARM_QPOS_LEFT = (0.05, -1.203, 2.032, 0.0, 0.741, 0.05)


def joint_names() -> tuple[str, ...]:
    """Names of the robot joints in the order of RobotFrame.qpos: left arm, left fingers,
    right arm, right fingers."""
    return tuple(f"{arm}_{j}" for arm in ARMS for j in (*ARM_JOINTS, *FINGER_JOINTS))


def home_arm_qpos() -> np.ndarray:
    """(2, 6) joint angles of the home pose in [rad] for the left and right arm."""
    left = np.array(HOME_ARM_QPOS_LEFT)
    right = left * np.array([-1.0, 1.0, 1.0, -1.0, 1.0, -1.0])
    return np.stack([left, right])


def _vec(values: tuple[float, ...] | np.ndarray) -> str:
    return " ".join(f"{v:.6g}" for v in values)


def _arm_mjcf(arm: str, side: float) -> str:
    """MJCF body tree of one arm; side is +1 for the left arm and -1 for the right."""
    p = f"{arm}_"
    r = ARM_JOINT_RANGES
    # The grasp site's z axis is the approach direction (hand +x); its y axis the jaw axis.
    site_quat = _vec((np.sqrt(0.5), 0.0, np.sqrt(0.5), 0.0))
    return f"""
<body name="{p}shoulder" pos="0 {side * SHOULDER_HALF_SPAN_Y:.3f} {SHOULDER_Z}" gravcomp="1">
  <joint name="{p}shoulder_yaw" axis="0 0 1" range="{_vec(r[0])}" class="arm_big"/>
  <geom type="cylinder" size="0.055 0.05" mass="1.5" class="link"/>
  <body name="{p}upper_arm" gravcomp="1">
    <joint name="{p}shoulder_pitch" axis="0 1 0" range="{_vec(r[1])}" class="arm_big"/>
    <geom type="capsule" fromto="0 0 0 {UPPER_ARM_M} 0 0" size="0.045" mass="2.5" class="link"/>
    <body name="{p}forearm" pos="{UPPER_ARM_M} 0 0" gravcomp="1">
      <joint name="{p}elbow" axis="0 1 0" range="{_vec(r[2])}" class="arm_big"/>
      <joint name="{p}forearm_roll" axis="1 0 0" range="{_vec(r[3])}" class="arm_small"/>
      <geom type="capsule" fromto="0 0 0 {FOREARM_M} 0 0" size="0.038" mass="1.8" class="link"/>
      <body name="{p}hand" pos="{FOREARM_M} 0 0" gravcomp="1">
        <joint name="{p}wrist_pitch" axis="0 1 0" range="{_vec(r[4])}" class="arm_small"/>
        <joint name="{p}wrist_roll" axis="1 0 0" range="{_vec(r[5])}" class="arm_small"/>
        <geom type="cylinder" fromto="0 0 0 0.04 0 0" size="0.035" mass="0.3" class="link"/>
        <geom name="{p}palm" type="box" pos="0.065 0 0" size="0.025 0.065 0.03" mass="0.5"
              class="hand"/>
        <camera name="{p}wrist_cam" pos="0.06 0 0.05" xyaxes="0 -1 0 0 0 1" fovy="70"/>
        <site name="{p}grasp" pos="{HAND_M} 0 0" quat="{site_quat}" size="0.008"/>
        <body name="{p}finger_a" pos="0.09 0 0" gravcomp="1">
          <joint name="{p}finger_a" axis="0 1 0" class="finger"/>
          <geom name="{p}pad_a" type="box" pos="0.0325 0.006 0" size="0.0325 0.006 0.015"
                class="pad"/>
        </body>
        <body name="{p}finger_b" pos="0.09 0 0" gravcomp="1">
          <joint name="{p}finger_b" axis="0 -1 0" class="finger"/>
          <geom name="{p}pad_b" type="box" pos="0.0325 -0.006 0" size="0.0325 0.006 0.015"
                class="pad"/>
        </body>
      </body>
    </body>
  </body>
</body>"""


def _arm_actuation_mjcf(arm: str) -> tuple[str, str, str]:
    """Tendon and actuator MJCF of one arm."""
    p = f"{arm}_"
    # The stiffness and the fingers' armature are paired: 2k/m keeps the synchronizing mode
    # below the stability limit of a 10 ms step, and 5000 N/m holds a 5 kg grasp centred.
    tendon = (
        f'<fixed name="{p}gripper"><joint joint="{p}finger_a" coef="0.5"/>'
        f'<joint joint="{p}finger_b" coef="0.5"/></fixed>'
        f'<fixed name="{p}finger_sync" stiffness="5000" damping="50" springlength="0 0">'
        f'<joint joint="{p}finger_a" coef="1"/><joint joint="{p}finger_b" coef="-1"/></fixed>'
    )
    servo_class = ("arm_big",) * 3 + ("arm_small",) * 3
    servos = "\n".join(
        f'<position name="{p}{j}" joint="{p}{j}" class="{c}" ctrlrange="{_vec(rng)}"/>'
        for j, c, rng in zip(ARM_JOINTS, servo_class, ARM_JOINT_RANGES, strict=True)
    )
    gripper = (
        f'<position name="{p}gripper" tendon="{p}gripper" class="gripper" '
        f'ctrlrange="{GRIPPER_CTRL_CLOSED_M} {FINGER_TRAVEL_M}"/>'
    )
    return tendon, servos, gripper


def _head_camera_xyaxes(cam_pos: np.ndarray, look_at: np.ndarray) -> str:
    """xyaxes of a camera at cam_pos looking at look_at (MuJoCo cameras look along -z)."""
    forward = look_at - cam_pos
    forward /= np.linalg.norm(forward)
    right = np.cross(forward, np.array([0.0, 0.0, 1.0]))
    right /= np.linalg.norm(right)
    up = np.cross(right, forward)
    return _vec(np.concatenate([right, up]))


def build_mjcf(timestep_s: float = TIMESTEP_S) -> str:
    """The MJCF text of Sonny in its workcell.

    Args:
        timestep_s: physics step in [s].
    """
    arms = "\n".join(_arm_mjcf(arm, side) for arm, side in zip(ARMS, (1.0, -1.0), strict=True))
    actuation = [_arm_actuation_mjcf(arm) for arm in ARMS]
    tendons = "\n".join(a[0] for a in actuation)
    actuators = "\n".join(f"{a[1]}\n{a[2]}" for a in actuation)
    head_pos = np.array([0.08, 0.0, 1.42])
    head_xyaxes = _head_camera_xyaxes(head_pos, np.array([0.55, 0.0, workcell.TABLE_TOP_Z]))
    sc, sa = workcell.SCENE_CONTYPE, workcell.SCENE_CONAFFINITY
    oc, oa = workcell.OBJECT_CONTYPE, workcell.OBJECT_CONAFFINITY
    gc, ga = workcell.GRIPPER_CONTYPE, workcell.GRIPPER_CONAFFINITY
    return f"""<mujoco model="sonny_workcell">
  <compiler angle="radian" autolimits="true"/>
  <!-- noslip removes the creep of soft friction, so a grasped object does not sag out of
       the fingers; it only costs time while there are contacts. -->
  <option timestep="{timestep_s}" integrator="implicitfast" iterations="20"
          ls_iterations="10" tolerance="1e-8" noslip_iterations="3">
    <!-- Resting objects fall asleep and drop out of the pipeline; contact wakes them. -->
    <flag sleep="enable"/>
  </option>
  <size memory="4M"/>
  <visual><global offwidth="640" offheight="480"/></visual>
  <default>
    <geom contype="0" conaffinity="0" rgba="0.75 0.75 0.78 1"/>
    <default class="link"><geom rgba="0.82 0.82 0.86 1"/></default>
    <default class="decor"><geom rgba="0.45 0.35 0.25 1"/></default>
    <default class="scene">
      <geom contype="{sc}" conaffinity="{sa}" friction="0.8 0.005 0.0001" rgba="0.6 0.5 0.4 1"/>
    </default>
    <default class="object">
      <geom contype="{oc}" conaffinity="{oa}" friction="1.0 0.005 0.0001"/>
    </default>
    <default class="hand"><geom contype="{gc}" conaffinity="{ga}" rgba="0.2 0.2 0.25 1"/></default>
    <default class="pad">
      <!-- Stiffer, harder contacts than the default so a firm squeeze barely penetrates. -->
      <geom contype="{gc}" conaffinity="{ga}" friction="1.5 0.01 0.0005" mass="0.05"
            solref="0.01 1" solimp="0.95 0.99 0.001" rgba="0.15 0.15 0.15 1"/>
    </default>
    <default class="arm_big">
      <joint armature="0.3" damping="60"/>
      <position kp="3000" forcerange="-250 250"/>
    </default>
    <default class="arm_small">
      <joint armature="0.05" damping="6"/>
      <position kp="400" forcerange="-50 50"/>
    </default>
    <default class="finger">
      <joint type="slide" range="0 {FINGER_TRAVEL_M + 0.002}" armature="0.5" damping="60"/>
    </default>
    <!-- 80 N on the tendon squeezes each finger with 40 N: a 5 kg box needs 16 N at μ 1.5. -->
    <default class="gripper"><position kp="2500" forcerange="-80 80"/></default>
  </default>
  <worldbody>
    <light pos="0.5 0 2.5" dir="0 0 -1" directional="true"/>
    <geom name="floor" type="plane" size="3 3 0.1" class="scene" rgba="0.3 0.32 0.35 1"/>
    <body name="torso" pos="0 0 0">
      <geom type="cylinder" pos="-0.05 0 0.3" size="0.12 0.3"/>
      <geom type="box" pos="-0.05 0 0.86" size="0.1 0.16 0.25"/>
      <body name="head" pos="0 0 1.25">
        <geom type="capsule" fromto="-0.02 0 0 -0.02 0 0.08" size="0.03"/>
        <geom type="box" pos="0 0 0.16" size="0.08 0.09 0.08"/>
        <camera name="head_cam" pos="{_vec(head_pos - np.array([0.0, 0.0, 1.25]))}"
                xyaxes="{head_xyaxes}" fovy="75"/>
      </body>
    </body>
    {arms}
    {workcell.workcell_mjcf()}
  </worldbody>
  <tendon>{tendons}</tendon>
  <actuator>{actuators}</actuator>
</mujoco>
"""


def build_model(timestep_s: float = TIMESTEP_S) -> mujoco.MjModel:
    """Compile Sonny in its workcell into an MjModel shared by every robot of a shard."""
    return mujoco.MjModel.from_xml_string(build_mjcf(timestep_s))
