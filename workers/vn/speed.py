"""The speed signal, characteristic speeds, the stage-1 speedup and the task statistics."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

from workers.vn.params import (
    CHARACTERISTIC_WEIGHTINGS,
    EpisodeMotion,
    FloatArray,
    TaskSpeedStats,
    VNInputError,
    VNParams,
    check_motion_arrays,
)

IntArray = NDArray[np.intp]


def window_bounds(t_s: FloatArray, smoothing_s: float) -> tuple[IntArray, IntArray]:
    """Index bounds (lo, hi), each (T,), of the centered window around every frame.

    The half-width h in frames is `smoothing_s / 2` over the median frame step, rounded to
    whole frames (at least one); the window is cut at the ends of the episode, so lo < hi.
    """
    n = t_s.shape[0]
    step_s = float(np.median(np.diff(t_s)))
    half = max(1, round(smoothing_s / (2.0 * step_s)))
    idx = np.arange(n)
    return np.maximum(idx - half, 0), np.minimum(idx + half, n - 1)


def speed_signal(t_s: FloatArray, ee_pos: FloatArray, smoothing_s: float = 0.1) -> FloatArray:
    """End-effector speed of the two arms together, (T,) in [m/s].

    t_s: (T,) strictly increasing timestamps [s]; ee_pos: (T, 2, 3) positions [m].
    The speed of frame i is the norm of the stacked 6-D displacement of both arms across the
    centered window [lo_i, hi_i] divided by its duration, i.e. the window-averaged velocity.
    Raises VNInputError for malformed arrays.
    """
    t, pos, _ = check_motion_arrays(t_s, ee_pos)
    lo, hi = window_bounds(t, smoothing_s)
    return _windowed_speed(t, pos.reshape(-1, 6), lo, hi)


def _windowed_speed(t: FloatArray, flat_pos: FloatArray, lo: IntArray, hi: IntArray) -> FloatArray:
    disp = flat_pos[hi] - flat_pos[lo]
    speed: FloatArray = np.sqrt(np.einsum("ij,ij->i", disp, disp)) / (t[hi] - t[lo])
    return speed


def characteristic_speed(
    speed_m_s: FloatArray,
    moving_speed_m_s: float,
    percentile: float = 30.0,
    weighting: str = "time",
) -> float:
    """Cruising speed of one episode [m/s]: a low percentile of its moving-frame speeds.

    speed_m_s: (T,) speed signal. Frames slower than `moving_speed_m_s` do not count, so
    pauses do not drag it down. weighting "time" (DF1) counts every moving frame once;
    "distance" weights each frame by its speed, i.e. by the distance it covers, so the frames
    just above the threshold barely count and the result no longer depends on where the
    threshold cuts the start and stop of each motion. Returns 0.0 for an episode without a
    moving frame. Raises VNInputError for an unknown weighting.
    """
    moving = speed_m_s[speed_m_s >= moving_speed_m_s]
    if weighting not in CHARACTERISTIC_WEIGHTINGS:
        raise VNInputError(
            f"weighting must be one of {CHARACTERISTIC_WEIGHTINGS}, got {weighting!r}"
        )
    if moving.size == 0:
        return 0.0
    if weighting == "time":
        return float(np.percentile(moving, percentile))
    ordered = np.sort(moving)
    # Midpoint rule: frame k sits at the centre of its share of the cumulative distance.
    cumulative = np.cumsum(ordered) - 0.5 * ordered
    return float(np.interp(percentile / 100.0 * ordered.sum(), cumulative, ordered))


def stage1_speedup(
    char_speed_m_s: float,
    stats: TaskSpeedStats,
    speedup_min: float = 0.75,
    speedup_max: float = 1.5,
) -> float:
    """Uniform speedup of one episode: task median / episode characteristic speed, clamped.

    An episode without motion (characteristic speed 0) gets 1.0: there is no pace to align.
    """
    if char_speed_m_s <= 0:
        return 1.0
    ratio = stats.median_characteristic_speed_m_s / char_speed_m_s
    return float(min(max(ratio, speedup_min), speedup_max))


def task_statistics(
    episodes: Sequence[EpisodeMotion], params: VNParams | None = None
) -> TaskSpeedStats:
    """Task statistics m and M over a task's episodes.

    m is the median of the episodes' characteristic speeds. M is the `upper_percentile` of the
    speeds of all moving frames of the task after each episode's stage-1 speedup, so that it
    lives in the same space as the speeds H is applied to. Episodes without motion are left
    out. Raises VNInputError when no episode moves.
    """
    params = params or VNParams()
    speeds = []
    chars = []
    for episode in episodes:
        speed = speed_signal(episode.t_s, episode.ee_pos, params.smoothing_s)
        moving = speed[speed >= params.moving_speed_m_s]
        if moving.size:
            speeds.append(moving)
            chars.append(
                characteristic_speed(
                    moving,
                    params.moving_speed_m_s,
                    params.characteristic_percentile,
                    params.characteristic_weighting,
                )
            )
    if not chars:
        raise VNInputError(
            f"task_statistics needs at least one episode that moves faster than "
            f"moving_speed_m_s={params.moving_speed_m_s!r}; got {len(episodes)} episodes without"
        )
    median_char = float(np.median(chars))
    provisional = TaskSpeedStats(median_char, median_char, len(chars), 1)
    aligned = np.concatenate(
        [
            speed * stage1_speedup(char, provisional, params.speedup_min, params.speedup_max)
            for speed, char in zip(speeds, chars, strict=True)
        ]
    )
    return TaskSpeedStats(
        median_characteristic_speed_m_s=median_char,
        upper_speed_m_s=float(np.percentile(aligned, params.upper_percentile)),
        n_episodes=len(chars),
        n_moving_frames=int(aligned.size),
    )
