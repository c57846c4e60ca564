"""Summary statistics of one episode's end-effector motion. Pure functions, no I/O.

Definitions, over the T-1 control intervals between consecutive frames (dt_i = t_{i+1} - t_i):

- duration_s: t_{T-1} - t_0 in [s].
- path_length_m: distance travelled by the left plus the right end effector in [m].
- ee speed of interval i: norm of the stacked 6-D displacement of both end effectors over dt_i,
  in [m/s] -- the same "both arms together" speed velocity normalization uses
  (``workers.vn.speed_signal``), here without smoothing.
- mean_ee_speed_m_s: time-weighted mean of the ee speed.
- p95_ee_speed_m_s: 95th percentile of the ee speed over intervals.
- idle_fraction: share of the duration spent in idle intervals, where neither arm moves
  faster than ``idle_speed_m_s`` and neither gripper changes faster than
  ``gripper_still_rate_per_s`` (defaults match VN's moving and gripper-still thresholds).

Intervals with dt <= 0 (a repeated timestamp) carry no time and count as still.
"""

from __future__ import annotations

from array import array
from dataclasses import asdict, dataclass

import numpy as np
from numpy.typing import ArrayLike

__all__ = ["EpisodeStats", "MotionTrace", "ee_interval_speeds", "summarize_motion"]


@dataclass(frozen=True, slots=True)
class EpisodeStats:
    """Summary of one episode's motion; units in the field names."""

    duration_s: float
    path_length_m: float
    mean_ee_speed_m_s: float
    p95_ee_speed_m_s: float
    idle_fraction: float

    def as_dict(self) -> dict[str, float]:
        """The stats as a JSON-ready dict (the keys of ``episode.summary``)."""
        return asdict(self)


def _check(t_s: ArrayLike, ee_pos: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    t = np.asarray(t_s, dtype=np.float64)
    pos = np.asarray(ee_pos, dtype=np.float64)
    if t.ndim != 1 or pos.shape != (t.shape[0], 2, 3):
        raise ValueError(
            f"expected t_s of shape (T,) and ee_pos of shape (T, 2, 3); "
            f"got {t.shape} and {pos.shape}"
        )
    return t, pos


def ee_interval_speeds(t_s: ArrayLike, ee_pos: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    """Per-interval speeds: (T-1,) stacked 6-D ee speed and (T-1, 2) per-arm speed, [m/s].

    Args:
        t_s: (T,) frame times in [s], non-decreasing.
        ee_pos: (T, 2, 3) end-effector positions in [m].

    Raises:
        ValueError: for mismatched shapes.
    """
    t, pos = _check(t_s, ee_pos)
    dt = np.diff(t)
    step = np.diff(pos, axis=0)  # (T-1, 2, 3)
    arm_distance = np.linalg.norm(step, axis=2)  # (T-1, 2)
    both_distance = np.linalg.norm(step.reshape(-1, 6), axis=1)
    safe_dt = np.where(dt > 0, dt, np.inf)  # a zero-length interval has no speed
    return both_distance / safe_dt, arm_distance / safe_dt[:, None]


def summarize_motion(
    t_s: ArrayLike,
    ee_pos: ArrayLike,
    gripper: ArrayLike | None = None,
    idle_speed_m_s: float = 0.01,
    gripper_still_rate_per_s: float = 0.05,
) -> EpisodeStats:
    """Duration, path length, mean and p95 ee speed and idle fraction (see module docstring).

    Args:
        t_s: (T,) frame times in [s], non-decreasing.
        ee_pos: (T, 2, 3) end-effector positions in [m].
        gripper: (T, 2) gripper openings in [0, 1], or None to ignore the grippers.
        idle_speed_m_s: arm speed in [m/s] below which an arm is still, > 0.
        gripper_still_rate_per_s: opening change rate in [1/s] below which a gripper is
            still, > 0.

    Raises:
        ValueError: for mismatched shapes or non-positive thresholds.
    """
    if idle_speed_m_s <= 0 or gripper_still_rate_per_s <= 0:
        raise ValueError(
            "idle_speed_m_s and gripper_still_rate_per_s must be > 0, got "
            f"{idle_speed_m_s!r} and {gripper_still_rate_per_s!r}"
        )
    t, pos = _check(t_s, ee_pos)
    if t.shape[0] < 2:
        return EpisodeStats(0.0, 0.0, 0.0, 0.0, 0.0)
    dt = np.diff(t)
    duration_s = float(t[-1] - t[0])
    speed, arm_speed = ee_interval_speeds(t, pos)
    path_length_m = float(np.linalg.norm(np.diff(pos, axis=0), axis=2).sum())

    still = arm_speed.max(axis=1) < idle_speed_m_s
    if gripper is not None:
        grip = np.asarray(gripper, dtype=np.float64)
        if grip.shape != (t.shape[0], 2):
            raise ValueError(f"expected gripper of shape ({t.shape[0]}, 2); got {grip.shape}")
        safe_dt = np.where(dt > 0, dt, np.inf)
        grip_rate = np.abs(np.diff(grip, axis=0)).max(axis=1) / safe_dt
        still &= grip_rate < gripper_still_rate_per_s

    if duration_s <= 0:
        return EpisodeStats(0.0, path_length_m, 0.0, 0.0, 0.0)
    timed = dt > 0
    return EpisodeStats(
        duration_s=duration_s,
        path_length_m=path_length_m,
        mean_ee_speed_m_s=float(np.sum(speed * np.where(timed, dt, 0.0)) / duration_s),
        p95_ee_speed_m_s=float(np.percentile(speed[timed], 95)),
        idle_fraction=float(np.sum(dt[still & timed]) / duration_s),
    )


class MotionTrace:
    """The frame times, end-effector positions and gripper openings of an episode as it is
    recorded, so its `EpisodeStats` need not be read back from the file.

    Rows are 9 float64 values, t_s, ee_pos (2×3), gripper (2), kept flat in one growing
    ``array("d")``: appending a row's bytes to it costs a fraction of writing a numpy row.
    """

    ROW_BYTES = 9 * 8

    def __init__(self) -> None:
        self._values = array("d")

    def __len__(self) -> int:
        return len(self._values) // 9

    def append(self, t_s: float, ee_pos: np.ndarray, gripper: np.ndarray) -> None:
        """Add one frame: ee_pos (2, 3) in [m], gripper (2,) in [0, 1]."""
        ee = np.asarray(ee_pos, dtype=np.float64)
        grip = np.asarray(gripper, dtype=np.float64)
        if ee.size != 6 or grip.size != 2:
            raise ValueError(
                f"expected ee_pos (2, 3) and gripper (2,); got {ee.shape} {grip.shape}"
            )
        self._values.append(t_s)
        self._values.frombytes(ee.tobytes())
        self._values.frombytes(grip.tobytes())

    @staticmethod
    def batch_rows(t_s: np.ndarray, ee_pos: np.ndarray, gripper: np.ndarray) -> bytes:
        """The rows of n frames for `append_row`, ``ROW_BYTES`` each (9 native float64):
        t_s (n,) in [s], ee_pos (n, 2, 3) in [m], gripper (n, 2) in [0, 1]."""
        rows = np.empty((t_s.shape[0], 9))
        rows[:, 0] = t_s
        rows[:, 1:7] = ee_pos.reshape(-1, 6)
        rows[:, 7:9] = gripper
        return rows.tobytes()

    def append_row(self, row: bytes) -> None:
        """Add one frame given as a row of `batch_rows`; the same as `append`."""
        self._values.frombytes(row)

    def summary(self) -> EpisodeStats:
        """`summarize_motion` of the frames appended so far."""
        rows = np.frombuffer(self._values, dtype=np.float64).reshape(-1, 9).copy()
        return summarize_motion(rows[:, 0], rows[:, 1:7].reshape(-1, 2, 3), rows[:, 7:9])
