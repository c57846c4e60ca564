"""Frame selection: the cursor that marches through an episode at a speed-dependent rate."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from workers.vn.params import (
    FloatArray,
    TaskSpeedStats,
    VNInputError,
    VNParams,
    check_motion_arrays,
)
from workers.vn.speed import _windowed_speed, characteristic_speed, stage1_speedup, window_bounds
from workers.vn.speed_map import rate_factor

IntArray = NDArray[np.intp]


@dataclass(frozen=True, eq=False)
class FrameSelection:
    """Frames chosen from one episode.

    indices: (N,) nondecreasing source frame indices, one per output frame.
    out_t_s: (N,) output timestamps [s], j / rate_hz from the start of the output episode.
    speedup: the stage-1 speedup the episode received (1.0 for plain downsampling).
    """

    indices: IntArray
    out_t_s: FloatArray
    speedup: float


def gripper_event_times(t_s: FloatArray, gripper: FloatArray, threshold: float = 0.5) -> FloatArray:
    """Times [s], (E,) sorted, at which either gripper crosses `threshold` (opens or closes).

    t_s: (T,) timestamps [s]; gripper: (T, 2) states in [0, 1]. An event is stamped at the
    first frame on the new side of the threshold.
    """
    closed = gripper >= threshold
    changed = (closed[1:] != closed[:-1]).any(axis=1)
    times: FloatArray = t_s[1:][changed]
    return times


def near_events(t_s: FloatArray, event_times_s: FloatArray, window_s: float) -> NDArray[np.bool_]:
    """(T,) mask of frames within `window_s` [s] of any event in the sorted `event_times_s`."""
    if event_times_s.size == 0:
        return np.zeros(t_s.shape, dtype=bool)
    last = event_times_s.size - 1
    after = np.searchsorted(event_times_s, t_s)
    before = np.clip(after - 1, 0, last)
    after = np.clip(after, 0, last)
    gap = np.minimum(np.abs(t_s - event_times_s[before]), np.abs(t_s - event_times_s[after]))
    near: NDArray[np.bool_] = gap <= window_s
    return near


def playback_rate(
    t_s: ArrayLike,
    ee_pos: ArrayLike,
    gripper: ArrayLike,
    stats: TaskSpeedStats,
    params: VNParams | None = None,
) -> tuple[FloatArray, float]:
    """Source seconds the cursor advances per output second at each frame, and the speedup.

    Returns (rate, speedup): rate is (T,) and holds
      s * H(s v) / v   for moving frames (v the speed, s the stage-1 speedup),
      1                within `gripper_window_s` of a gripper open/close and for idle frames
                       in the last `idle_tail_s` of the episode,
      inf              for other idle frames (no motion and a still gripper), which are skipped.
    The rate is kept at or above rate_hz x frame step (capped at 1), so that slowing fast
    motion down never has to show one source frame twice.
    Raises VNInputError for malformed arrays.
    """
    params = params or VNParams()
    t, pos, grip = check_motion_arrays(t_s, ee_pos, gripper)
    assert grip is not None  # a gripper array was given, so one comes back
    lo, hi = window_bounds(t, params.smoothing_s)
    speed = _windowed_speed(t, pos.reshape(-1, 6), lo, hi)
    grip_rate = np.abs(grip[hi] - grip[lo]).max(axis=1) / (t[hi] - t[lo])

    char = characteristic_speed(
        speed,
        params.moving_speed_m_s,
        params.characteristic_percentile,
        params.characteristic_weighting,
    )
    speedup = stage1_speedup(char, stats, params.speedup_min, params.speedup_max)
    m = stats.lower_breakpoint_m_s
    rate = speedup * rate_factor(speedup * speed, m, stats.upper_speed_m_s, params.min_slope)
    frame_step_s = float(np.median(np.diff(t)))
    rate = np.maximum(rate, min(1.0, params.rate_hz * frame_step_s))

    idle = (speed < params.moving_speed_m_s) & (grip_rate < params.gripper_idle_rate_per_s)
    tail = t >= t[-1] - params.idle_tail_s
    events = gripper_event_times(t, grip, params.gripper_threshold)
    protected = near_events(t, events, params.gripper_window_s)
    rate[protected | (idle & tail)] = 1.0
    rate[idle & ~tail & ~protected] = np.inf
    return rate, speedup


def _march(t: FloatArray, rate: FloatArray, rate_hz: float) -> tuple[IntArray, FloatArray]:
    """Cursor march: the source frame nearest to each uniform output time.

    tau_i = sum_{l < i} (t_{l+1} - t_l) / rate_l is the output time at which source frame i is
    reached (an infinite rate adds nothing, so skipped frames share one tau); output frame j
    at j / rate_hz takes the frame whose tau is nearest.
    """
    tau = np.empty_like(t)
    tau[0] = 0.0
    np.cumsum(np.diff(t) / rate[:-1], out=tau[1:])
    # The epsilon keeps an output frame that lands exactly on the last tau despite rounding.
    n_out = int(np.floor(tau[-1] * rate_hz + 1e-9)) + 1
    out_t = np.arange(n_out, dtype=np.float64) / rate_hz
    right = np.searchsorted(tau, out_t).clip(1, t.size - 1)
    left = right - 1
    take_left = out_t - tau[left] <= tau[right] - out_t
    return np.where(take_left, left, right), out_t


def select_frames(
    t_s: ArrayLike,
    ee_pos: ArrayLike,
    gripper: ArrayLike,
    stats: TaskSpeedStats,
    params: VNParams | None = None,
) -> FrameSelection:
    """Velocity-normalized frame selection of one episode.

    t_s: (T,) timestamps [s]; ee_pos: (T, 2, 3) end-effector positions [m]; gripper: (T, 2)
    states in [0, 1]; stats: the task's statistics. Output frames are uniform at
    `params.rate_hz`. Raises VNInputError for malformed arrays.
    """
    params = params or VNParams()
    rate, speedup = playback_rate(t_s, ee_pos, gripper, stats, params)
    indices, out_t = _march(np.asarray(t_s, dtype=np.float64), rate, params.rate_hz)
    return FrameSelection(indices=indices, out_t_s=out_t, speedup=speedup)


def uniform_frames(t_s: ArrayLike, rate_hz: float) -> FrameSelection:
    """Plain downsampling: the source frame nearest to each multiple of 1 / rate_hz [s]."""
    t = np.asarray(t_s, dtype=np.float64)
    if t.ndim != 1 or t.size < 2 or not bool((np.diff(t) > 0).all()):
        raise VNInputError(
            f"t_s must be strictly increasing with shape (T,), T >= 2; got shape {t.shape}"
        )
    if not rate_hz > 0:
        raise VNInputError(f"rate_hz must be > 0, got {rate_hz!r}")
    indices, out_t = _march(t, np.ones_like(t), rate_hz)
    return FrameSelection(indices=indices, out_t_s=out_t, speedup=1.0)
