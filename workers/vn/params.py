"""Inputs of velocity normalization: its parameters, the task statistics and one episode's motion.

All three validate themselves on construction and raise `VNInputError`, whose message quotes
the bad value and says what is accepted.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]

CHARACTERISTIC_WEIGHTINGS = ("time", "distance")


class VNInputError(ValueError):
    """Malformed arrays, parameters or task statistics given to velocity normalization."""


def _require(ok: bool, message: str) -> None:
    if not ok:
        raise VNInputError(message)


def _finite(name: str, value: float) -> float:
    _require(
        isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value),
        f"{name} must be a finite number, got {value!r}",
    )
    return float(value)


def _from_mapping(cls: type, data: dict[str, Any]) -> dict[str, Any]:
    """Check that `data` holds exactly the fields of dataclass `cls` and return it."""
    expected = {f.name for f in fields(cls)}
    got = set(data)
    _require(
        got == expected,
        f"{cls.__name__} needs keys {sorted(expected)}; "
        f"missing {sorted(expected - got)}, unknown {sorted(got - expected)}",
    )
    return dict(data)


@dataclass(frozen=True)
class VNParams:
    """Parameters of velocity normalization (defaults follow DF1 §4.2).

    rate_hz: output frame rate in [Hz], > 0.
    smoothing_s: width in [s] of the centered window the speed is measured over, >= 0
        (0 means neighbouring frames).
    moving_speed_m_s: speed in [m/s] from which a frame counts as moving, > 0.
    characteristic_percentile: percentile of moving-frame speeds that gives an episode's
        characteristic (cruising) speed, in (0, 100).
    characteristic_weighting: "time" (DF1: every moving frame counts once) or "distance"
        (frames weighted by speed; insensitive to the moving threshold).
    upper_percentile: percentile of frame speeds that gives the upper breakpoint M, in (0, 100).
    speedup_min, speedup_max: clamp of the stage-1 speedup, 0 < min <= 1 <= max.
    min_slope: smallest slope of the speed map H, in (0, 1]; 1 turns stage 2 off.
    gripper_window_s: half-width in [s] of the window around a gripper open/close that is
        taken at the normal rate, >= 0.
    gripper_threshold: gripper value in (0, 1) whose crossing counts as an open/close.
    gripper_idle_rate_per_s: gripper change rate in [1/s] below which the gripper is still, > 0.
    idle_tail_s: idle frames in the last `idle_tail_s` [s] of an episode are kept, >= 0.
    """

    rate_hz: float = 10.0
    smoothing_s: float = 0.1
    moving_speed_m_s: float = 0.01
    characteristic_percentile: float = 30.0
    characteristic_weighting: str = "time"
    upper_percentile: float = 80.0
    speedup_min: float = 0.75
    speedup_max: float = 1.5
    min_slope: float = 0.25
    gripper_window_s: float = 0.5
    gripper_threshold: float = 0.5
    gripper_idle_rate_per_s: float = 0.05
    idle_tail_s: float = 2.0

    def __post_init__(self) -> None:
        _require(
            self.characteristic_weighting in CHARACTERISTIC_WEIGHTINGS,
            f"characteristic_weighting must be one of {CHARACTERISTIC_WEIGHTINGS}, "
            f"got {self.characteristic_weighting!r}",
        )
        for f in fields(self):
            if f.name != "characteristic_weighting":
                _finite(f.name, getattr(self, f.name))
        positive = ("rate_hz", "moving_speed_m_s", "gripper_idle_rate_per_s")
        for name in positive:
            value = getattr(self, name)
            _require(value > 0, f"{name} must be > 0, got {value!r}")
        for name in ("smoothing_s", "gripper_window_s", "idle_tail_s"):
            value = getattr(self, name)
            _require(value >= 0, f"{name} must be >= 0, got {value!r}")
        for name in ("characteristic_percentile", "upper_percentile"):
            value = getattr(self, name)
            _require(0 < value < 100, f"{name} must be in (0, 100), got {value!r}")
        _require(
            0 < self.speedup_min <= 1 <= self.speedup_max,
            "speedup clamp must satisfy 0 < speedup_min <= 1 <= speedup_max, "
            f"got speedup_min={self.speedup_min!r}, speedup_max={self.speedup_max!r}",
        )
        _require(0 < self.min_slope <= 1, f"min_slope must be in (0, 1], got {self.min_slope!r}")
        _require(
            0 < self.gripper_threshold < 1,
            f"gripper_threshold must be in (0, 1), got {self.gripper_threshold!r}",
        )

    def to_dict(self) -> dict[str, float | str]:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> VNParams:
        return cls(**_from_mapping(cls, data))


@dataclass(frozen=True)
class TaskSpeedStats:
    """Speed statistics of one task, measured over its episodes and stored with a dataset.

    median_characteristic_speed_m_s: median over episodes of the characteristic speed [m/s];
        it is both the stage-1 target and the lower breakpoint m of the speed map H.
    upper_speed_m_s: upper breakpoint M [m/s], a percentile of the stage-1-aligned speeds
        of all moving frames of the task.
    n_episodes: episodes with motion that entered the statistics, >= 1.
    n_moving_frames: moving frames that entered M, >= 1.
    """

    median_characteristic_speed_m_s: float
    upper_speed_m_s: float
    n_episodes: int
    n_moving_frames: int

    def __post_init__(self) -> None:
        for name in ("median_characteristic_speed_m_s", "upper_speed_m_s"):
            value = _finite(name, getattr(self, name))
            _require(value > 0, f"{name} must be > 0 m/s, got {value!r}")
        for name in ("n_episodes", "n_moving_frames"):
            value = getattr(self, name)
            _require(
                isinstance(value, int) and not isinstance(value, bool) and value >= 1,
                f"{name} must be an integer >= 1, got {value!r}",
            )

    @property
    def lower_breakpoint_m_s(self) -> float:
        """m: speeds below it are left unchanged by the speed map [m/s]."""
        return self.median_characteristic_speed_m_s

    def to_dict(self) -> dict[str, float | int]:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> TaskSpeedStats:
        return cls(**_from_mapping(cls, data))


def check_motion_arrays(
    t_s: ArrayLike, ee_pos: ArrayLike, gripper: ArrayLike | None = None
) -> tuple[FloatArray, FloatArray, FloatArray | None]:
    """Validate one episode's arrays and return them as float64.

    t_s: (T,) strictly increasing timestamps [s], T >= 2.
    ee_pos: (T, 2, 3) end-effector positions of both arms [m].
    gripper: (T, 2) gripper states in [0, 1] (0 open, 1 closed), or None.
    Raises VNInputError naming the array and the shape or value that is wrong.
    """
    t = np.asarray(t_s, dtype=np.float64)
    pos = np.asarray(ee_pos, dtype=np.float64)
    _require(t.ndim == 1 and t.shape[0] >= 2, f"t_s must have shape (T,), T >= 2; got {t.shape}")
    n = t.shape[0]
    _require(pos.shape == (n, 2, 3), f"ee_pos must have shape ({n}, 2, 3), got {pos.shape}")
    _require(bool(np.isfinite(t).all()), "t_s must be finite")
    _require(bool(np.isfinite(pos).all()), "ee_pos must be finite")
    steps = np.diff(t)
    _require(
        bool((steps > 0).all()),
        f"t_s must be strictly increasing; smallest step is {float(steps.min())!r} s",
    )
    grip = None
    if gripper is not None:
        grip = np.asarray(gripper, dtype=np.float64)
        _require(grip.shape == (n, 2), f"gripper must have shape ({n}, 2), got {grip.shape}")
        _require(
            bool(np.isfinite(grip).all()) and bool(((grip >= 0) & (grip <= 1)).all()),
            "gripper values must lie in [0, 1]",
        )
    return t, pos, grip


@dataclass(frozen=True, eq=False)
class EpisodeMotion:
    """The telemetry VN reads from one episode; see `check_motion_arrays` for the shapes."""

    t_s: FloatArray
    ee_pos: FloatArray
    gripper: FloatArray

    def __post_init__(self) -> None:
        t, pos, grip = check_motion_arrays(self.t_s, self.ee_pos, self.gripper)
        object.__setattr__(self, "t_s", t)
        object.__setattr__(self, "ee_pos", pos)
        object.__setattr__(self, "gripper", grip)

    @property
    def duration_s(self) -> float:
        return float(self.t_s[-1] - self.t_s[0])
