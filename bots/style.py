"""Operator styles of bot tutors: seeded parameters and the pure functions that apply them.

A style makes one bot's demonstrations look like one person's: an overall speed, faster
transit and slower approach near objects, a reaction time before moving, "waiting-to-act"
pauses, occasional fumbled grasps (close in the air above the object, reopen, go back down)
and, now and then, a subtask button pressed too early or an episode given up as a failure.

Everything here is a function of the style, a seeded generator and times in [s]; there is
no I/O, so the same style replayed on the same seed produces the same episode plan.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

SPEED_RANGE = (0.5, 2.0)
TRANSIT_GAIN_RANGE = (1.0, 1.5)
APPROACH_GAIN_RANGE = (0.45, 0.9)
REACTION_RANGE_S = (0.2, 1.5)
PAUSE_RATE_RANGE_HZ = (0.0, 0.15)
PAUSE_MAX_RANGE_S = (0.5, 2.0)
PAUSE_MIN_S = 0.3
REGRASP_PROBABILITY_RANGE = (0.0, 0.3)
WRONG_PRESS_PROBABILITY_RANGE = (0.0, 0.15)
FAILURE_PROBABILITY_RANGE = (0.0, 0.15)
PRESS_DELAY_RANGE_S = (0.1, 0.8)

# The clock rate the planner is driven at never leaves this band, whatever the style: beyond
# 2.5x the arm no longer tracks the commanded target, below 0.3x motion looks frozen.
MIN_RATE, MAX_RATE = 0.3, 2.5
# Within NEAR_M of an object (or of a drop point while carrying) the operator is fully in
# "approach" mode; beyond FAR_M fully in "transit" mode; linear in between.
NEAR_M, FAR_M = 0.06, 0.20

# A fumbled grasp, at 1x: rise with the jaw open, close in the air, reopen, go back down.
FUMBLE_LIFT_M = 0.07
FUMBLE_PHASES_S = (0.5, 0.6, 0.4, 0.6)


def _check_range(name: str, value: float, bounds: tuple[float, float]) -> None:
    if not bounds[0] <= value <= bounds[1]:
        raise ValueError(f"{name} must lie in [{bounds[0]}, {bounds[1]}], got {value}")


@dataclass(frozen=True, slots=True)
class OperatorStyle:
    """How one bot operates the robot.

    Attributes:
        speed: overall speed factor in [0.5, 2].
        transit_gain: extra speed factor far from objects, in [1, 1.5].
        approach_gain: speed factor near objects and drop points, in [0.45, 0.9].
        reaction_s: wait before the first motion of an episode in [s].
        pause_rate_hz: "waiting-to-act" pauses per second of episode time in [1/s].
        pause_max_s: longest pause in [s] (pauses last PAUSE_MIN_S up to this).
        regrasp_probability: chance that a grasp is fumbled and redone, per grasp.
        wrong_press_probability: chance per episode of pressing a subtask button too early.
        failure_probability: chance per episode of giving up (finish with failure).
        press_delay_s: delay between seeing a subtask done and pressing its button in [s].
    """

    speed: float = 1.0
    transit_gain: float = 1.2
    approach_gain: float = 0.7
    reaction_s: float = 0.5
    pause_rate_hz: float = 0.05
    pause_max_s: float = 1.0
    regrasp_probability: float = 0.1
    wrong_press_probability: float = 0.05
    failure_probability: float = 0.05
    press_delay_s: float = 0.3

    def __post_init__(self) -> None:
        _check_range("speed", self.speed, SPEED_RANGE)
        _check_range("transit_gain", self.transit_gain, TRANSIT_GAIN_RANGE)
        _check_range("approach_gain", self.approach_gain, APPROACH_GAIN_RANGE)
        _check_range("reaction_s", self.reaction_s, REACTION_RANGE_S)
        _check_range("pause_rate_hz", self.pause_rate_hz, PAUSE_RATE_RANGE_HZ)
        _check_range("pause_max_s", self.pause_max_s, PAUSE_MAX_RANGE_S)
        _check_range("regrasp_probability", self.regrasp_probability, REGRASP_PROBABILITY_RANGE)
        _check_range(
            "wrong_press_probability", self.wrong_press_probability, WRONG_PRESS_PROBABILITY_RANGE
        )
        _check_range("failure_probability", self.failure_probability, FAILURE_PROBABILITY_RANGE)
        _check_range("press_delay_s", self.press_delay_s, PRESS_DELAY_RANGE_S)


def sample_style(seed: int) -> OperatorStyle:
    """A random operator style, the same for the same seed.

    Speed is log-uniform in [0.5, 2] so slow and fast operators are equally common around 1x.
    """
    rng = np.random.default_rng([seed, 0x57_1E])

    def uniform(bounds: tuple[float, float]) -> float:
        return float(rng.uniform(*bounds))

    low, high = SPEED_RANGE
    speed = float(np.clip(math.exp(rng.uniform(math.log(low), math.log(high))), low, high))
    return OperatorStyle(
        speed=speed,
        transit_gain=uniform(TRANSIT_GAIN_RANGE),
        approach_gain=uniform(APPROACH_GAIN_RANGE),
        reaction_s=uniform(REACTION_RANGE_S),
        pause_rate_hz=uniform(PAUSE_RATE_RANGE_HZ),
        pause_max_s=uniform(PAUSE_MAX_RANGE_S),
        regrasp_probability=uniform(REGRASP_PROBABILITY_RANGE),
        wrong_press_probability=uniform(WRONG_PRESS_PROBABILITY_RANGE),
        failure_probability=uniform(FAILURE_PROBABILITY_RANGE),
        press_delay_s=uniform(PRESS_DELAY_RANGE_S),
    )


# A clumsy operator: slow, hesitant near objects, often waiting, fumbling one grasp in four
# and giving up now and then (the low-quality end of every range above).
CLUMSY_SPEED_RANGE = (0.5, 0.8)
CLUMSY_APPROACH_GAIN_RANGE = (0.45, 0.55)
CLUMSY_PAUSE_RATE_RANGE_HZ = (0.1, 0.15)
CLUMSY_PAUSE_MAX_RANGE_S = (1.5, 2.0)
CLUMSY_REGRASP_PROBABILITY_RANGE = (0.25, 0.3)
CLUMSY_FAILURE_PROBABILITY_RANGE = (0.1, 0.15)


def clumsy_style(seed: int) -> OperatorStyle:
    """A random clumsy operator (slow, dawdling, fumbling), the same for the same seed: the
    low-quality half of a mixed-quality demonstration set."""
    rng = np.random.default_rng([seed, 0xC1_0B])

    def uniform(bounds: tuple[float, float]) -> float:
        return float(rng.uniform(*bounds))

    return OperatorStyle(
        speed=uniform(CLUMSY_SPEED_RANGE),
        transit_gain=uniform(TRANSIT_GAIN_RANGE),
        approach_gain=uniform(CLUMSY_APPROACH_GAIN_RANGE),
        reaction_s=uniform(REACTION_RANGE_S),
        pause_rate_hz=uniform(CLUMSY_PAUSE_RATE_RANGE_HZ),
        pause_max_s=uniform(CLUMSY_PAUSE_MAX_RANGE_S),
        regrasp_probability=uniform(CLUMSY_REGRASP_PROBABILITY_RANGE),
        wrong_press_probability=uniform(WRONG_PRESS_PROBABILITY_RANGE),
        failure_probability=uniform(CLUMSY_FAILURE_PROBABILITY_RANGE),
        press_delay_s=uniform(PRESS_DELAY_RANGE_S),
    )


def pace(style: OperatorStyle, distance_m: float) -> float:
    """Clock rate the planner runs at (1 = its nominal speed) at distance_m in [m] from the
    nearest object or drop point: transit speed far away, approach speed close by."""
    nearness = float(np.clip((FAR_M - distance_m) / (FAR_M - NEAR_M), 0.0, 1.0))
    gain = style.approach_gain * nearness + style.transit_gain * (1.0 - nearness)
    return float(np.clip(style.speed * gain, MIN_RATE, MAX_RATE))


@dataclass(frozen=True, slots=True)
class Pause:
    """The operator waits: planner time stands still from start_s for duration_s, in [s]."""

    start_s: float
    duration_s: float

    @property
    def end_s(self) -> float:
        return self.start_s + self.duration_s


def sample_pauses(
    style: OperatorStyle, rng: np.random.Generator, horizon_s: float
) -> tuple[Pause, ...]:
    """The reaction pause at t = 0, then Poisson-distributed pauses up to horizon_s in [s]."""
    pauses = [Pause(0.0, style.reaction_s)]
    if style.pause_rate_hz <= 0.0:
        return tuple(pauses)
    t = pauses[0].end_s
    while True:
        t += float(rng.exponential(1.0 / style.pause_rate_hz))
        if t >= horizon_s:
            return tuple(pauses)
        duration = float(rng.uniform(PAUSE_MIN_S, style.pause_max_s))
        pauses.append(Pause(t, duration))
        t += duration


def is_paused(pauses: tuple[Pause, ...], t_s: float) -> bool:
    """Whether t_s in [s] falls inside one of the pauses."""
    return any(p.start_s <= t_s < p.end_s for p in pauses)


@dataclass(frozen=True, slots=True)
class EpisodePlan:
    """The mistakes planned for one episode (None: that mistake does not happen).

    Attributes:
        give_up_at_s: episode time in [s] at which the operator finishes with failure.
        early_press_at_s: episode time in [s] at which the next subtask button is pressed
            before that subtask is done.
    """

    give_up_at_s: float | None
    early_press_at_s: float | None


def plan_episode(
    style: OperatorStyle, rng: np.random.Generator, nominal_duration_s: float
) -> EpisodePlan:
    """Draw this episode's mistakes; times scale with the task's nominal duration in [s]."""
    expected_s = nominal_duration_s / style.speed + style.reaction_s
    give_up = rng.random() < style.failure_probability
    early = rng.random() < style.wrong_press_probability
    return EpisodePlan(
        give_up_at_s=float(rng.uniform(0.3, 0.8) * expected_s) if give_up else None,
        early_press_at_s=float(rng.uniform(0.1, 0.6) * expected_s) if early else None,
    )


def fumble_duration_s(speed: float) -> float:
    """How long a fumbled grasp takes in [s] at speed factor `speed`."""
    return sum(FUMBLE_PHASES_S) / speed


def fumble_pose(elapsed_s: float, speed: float) -> tuple[float, bool] | None:
    """Where a fumbled grasp is after elapsed_s in [s]: (height above the grasp pose in [m],
    whether the jaw is closed), or None once it is over and the real grasp may go on."""
    rise, close, reopen, lower = (phase / speed for phase in FUMBLE_PHASES_S)
    t = elapsed_s
    if t < 0.0:
        return 0.0, False
    if t < rise:
        return FUMBLE_LIFT_M * t / rise, False
    t -= rise
    if t < close:
        return FUMBLE_LIFT_M, True
    t -= close
    if t < reopen:
        return FUMBLE_LIFT_M, False
    t -= reopen
    if t < lower:
        return FUMBLE_LIFT_M * (1.0 - t / lower), False
    return None
