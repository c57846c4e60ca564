"""Which recorded frames a video of a chosen frame rate shows.

Pure functions over arrays: no I/O, no MuJoCo.
"""

from __future__ import annotations

import numpy as np

_TOLERANCE_S = 1e-5


def select_frames(t_s: np.ndarray, fps: float) -> np.ndarray:
    """Indices of the recorded frames a video at ``fps`` [Hz] shows, one per video frame.

    Video frame k is at ``t_s[0] + k / fps``; it shows the last recorded frame at or before
    that time, so a video covers the whole episode at a steady rate whatever the recording
    rate (frames repeat when ``fps`` is above it).

    Args:
        t_s: (T,) recorded frame times in [s], non-decreasing.
        fps: video frame rate in [Hz], > 0.

    Returns:
        (N,) int64 indices into ``t_s``, N = floor(duration * fps) + 1; empty when T = 0.

    Raises:
        ValueError: ``fps`` is not positive.
    """
    if fps <= 0:
        raise ValueError(f"fps must be positive, got {fps}")
    if t_s.shape[0] == 0:
        return np.zeros(0, dtype=np.int64)
    duration_s = float(t_s[-1] - t_s[0])
    # Times stored as float32 are off by up to ~1 µs; the tolerance keeps a frame that falls
    # exactly on a video frame's time (and the last one) from slipping to the previous one.
    count = int(np.floor((duration_s + _TOLERANCE_S) * fps)) + 1
    times = float(t_s[0]) + np.arange(count) / fps
    indices = np.searchsorted(t_s, times + _TOLERANCE_S, side="right") - 1
    return np.clip(indices, 0, t_s.shape[0] - 1).astype(np.int64)
