"""Synthetic demonstrations of one bimanual pick-and-place task by operators of mixed styles.

Each demonstration is a script of segments played with minimum-jerk profiles: both arms
transit from home to above their objects, then each arm in turn descends slowly, closes its
gripper, lifts, transits fast to its place, descends, opens and lifts, and both return home.
An operator style sets the overall pace (0.5-2x), how much faster the transits and how much
slower the precision moves near grasps are, waiting-to-act pauses before segments, failed
grasps that are re-grasped, and a rest at the end. Object positions vary by a few centimetres
between demonstrations and the recorded positions carry sub-millimetre noise.

Used by the tests, the variance measurement and the benchmark of velocity normalization.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from workers.vn import EpisodeMotion

TRANSIT_SPEED_M_S = 0.30
PRECISION_SPEED_M_S = 0.06
HOVER_HEIGHT_M = 0.10
GRIP_CLOSE_S = 0.4
GRIP_OPEN_S = 0.3

_HOME = np.array([[0.30, 0.25, 0.30], [0.30, -0.25, 0.30]])
_PICK = np.array([[0.50, 0.15, 0.05], [0.50, -0.15, 0.05]])
_PLACE = np.array([[0.45, 0.35, 0.05], [0.45, -0.35, 0.05]])
_UP = np.array([0.0, 0.0, HOVER_HEIGHT_M])


@dataclass(frozen=True)
class OperatorStyle:
    """How one operator demonstrates the task.

    speed_factor: overall pace, 1 = nominal (transit 0.30 m/s, precision 0.06 m/s mean).
    transit_factor, precision_factor: extra pace of free-space transits and of the slow moves
        near grasps and places.
    segment_jitter: log-normal sigma of the pace of each segment around the style's pace.
    pause_probability: chance of a waiting-to-act pause before each segment.
    pause_s: (min, max) duration of a pause [s].
    regrasp_probability: chance that a grasp fails and is opened, lifted and retried.
    final_rest_s: idle time after the task is done [s].
    """

    speed_factor: float = 1.0
    transit_factor: float = 1.0
    precision_factor: float = 1.0
    segment_jitter: float = 0.0
    pause_probability: float = 0.0
    pause_s: tuple[float, float] = (0.5, 2.5)
    regrasp_probability: float = 0.0
    final_rest_s: float = 2.5


def random_style(rng: np.random.Generator) -> OperatorStyle:
    """An operator drawn from a mixed population: pace log-uniform in [0.5, 2]x."""
    return OperatorStyle(
        speed_factor=float(np.exp(rng.uniform(np.log(0.5), np.log(2.0)))),
        transit_factor=float(rng.uniform(0.7, 1.5)),
        precision_factor=float(rng.uniform(0.6, 1.3)),
        segment_jitter=0.15,
        pause_probability=float(rng.uniform(0.0, 0.35)),
        regrasp_probability=float(rng.uniform(0.0, 0.5)),
        final_rest_s=float(rng.uniform(2.5, 4.0)),
    )


@dataclass
class _Script:
    """Segments appended one after another; each ends at the given arm and gripper state."""

    pos: np.ndarray
    grip: np.ndarray = field(default_factory=lambda: np.zeros(2))
    durations: list[float] = field(default_factory=list)
    ends_pos: list[np.ndarray] = field(default_factory=list)
    ends_grip: list[np.ndarray] = field(default_factory=list)

    def hold(self, duration_s: float) -> None:
        self.move(self.pos, duration_s)

    def move(self, pos: np.ndarray, duration_s: float, grip: np.ndarray | None = None) -> None:
        self.pos = np.array(pos, dtype=np.float64)
        if grip is not None:
            self.grip = np.array(grip, dtype=np.float64)
        self.durations.append(duration_s)
        self.ends_pos.append(self.pos)
        self.ends_grip.append(self.grip)


def _min_jerk(tau: np.ndarray) -> np.ndarray:
    return tau**3 * (10.0 - 15.0 * tau + 6.0 * tau**2)


def _play(script: _Script, start_pos: np.ndarray, rate_hz: float) -> tuple[np.ndarray, ...]:
    durations = np.asarray(script.durations)
    ends = np.cumsum(durations)
    t = np.arange(0.0, ends[-1], 1.0 / rate_hz)
    seg = np.searchsorted(ends, t, side="right").clip(0, durations.size - 1)
    tau = np.clip((t - (ends[seg] - durations[seg])) / durations[seg], 0.0, 1.0)
    shape = _min_jerk(tau)
    p1 = np.stack(script.ends_pos)
    p0 = np.concatenate([start_pos[None], p1[:-1]])
    g1 = np.stack(script.ends_grip)
    g0 = np.concatenate([np.zeros((1, 2)), g1[:-1]])
    pos = p0[seg] + shape[:, None, None] * (p1[seg] - p0[seg])
    grip = g0[seg] + shape[:, None] * (g1[seg] - g0[seg])
    return t, pos, grip


def demonstration(
    style: OperatorStyle,
    rng: np.random.Generator,
    rate_hz: float = 50.0,
    scene_jitter_m: float = 0.02,
    noise_m: float = 1e-4,
) -> EpisodeMotion:
    """One demonstration recorded at `rate_hz` [Hz] by an operator of the given style."""
    pick = _PICK + rng.uniform(-scene_jitter_m, scene_jitter_m, size=(2, 3)) * [1, 1, 0]
    place = _PLACE + rng.uniform(-scene_jitter_m, scene_jitter_m, size=(2, 3)) * [1, 1, 0]
    script = _Script(pos=_HOME.copy())

    def pace(kind_factor: float, nominal_m_s: float) -> float:
        jitter = np.exp(rng.normal(0.0, style.segment_jitter)) if style.segment_jitter else 1.0
        return nominal_m_s * style.speed_factor * kind_factor * jitter

    def maybe_pause() -> None:
        if rng.random() < style.pause_probability:
            script.hold(float(rng.uniform(*style.pause_s)))

    def go(target: np.ndarray, transit: bool) -> None:
        maybe_pause()
        distance = float(np.linalg.norm(target - script.pos, axis=1).max())
        speed = pace(
            style.transit_factor if transit else style.precision_factor,
            TRANSIT_SPEED_M_S if transit else PRECISION_SPEED_M_S,
        )
        script.move(target, max(distance / speed, 0.2))

    def set_gripper(arm: int, closed: float) -> None:
        maybe_pause()
        grip = script.grip.copy()
        grip[arm] = closed
        base_s = GRIP_CLOSE_S if closed else GRIP_OPEN_S
        script.move(script.pos, base_s / np.sqrt(style.speed_factor), grip)

    def with_arm(arm: int, target: np.ndarray) -> np.ndarray:
        pos = script.pos.copy()
        pos[arm] = target
        return pos

    go(np.stack([pick[0] + _UP, pick[1] + _UP]), transit=True)
    for arm in (0, 1):
        go(with_arm(arm, pick[arm]), transit=False)
        set_gripper(arm, 1.0)
        while rng.random() < style.regrasp_probability:
            # A failed grasp: open, back off a few centimetres, come down again and close.
            set_gripper(arm, 0.0)
            go(with_arm(arm, pick[arm] + 0.3 * _UP), transit=False)
            go(with_arm(arm, pick[arm]), transit=False)
            set_gripper(arm, 1.0)
        go(with_arm(arm, pick[arm] + _UP), transit=False)
        go(with_arm(arm, place[arm] + _UP), transit=True)
        go(with_arm(arm, place[arm]), transit=False)
        set_gripper(arm, 0.0)
        go(with_arm(arm, place[arm] + _UP), transit=False)
    go(_HOME, transit=True)
    script.hold(style.final_rest_s)

    t, pos, grip = _play(script, _HOME, rate_hz)
    pos = pos + rng.normal(0.0, noise_m, size=pos.shape)
    return EpisodeMotion(t_s=t, ee_pos=pos, gripper=grip)


def mixed_style_demonstrations(
    n_episodes: int = 30, seed: int = 0, rate_hz: float = 50.0
) -> list[EpisodeMotion]:
    """`n_episodes` demonstrations of the task, each by a fresh operator from `random_style`."""
    rng = np.random.default_rng(seed)
    return [demonstration(random_style(rng), rng, rate_hz) for _ in range(n_episodes)]
