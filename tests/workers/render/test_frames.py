"""Video frame selection: steady video time over any recording rate."""

from __future__ import annotations

import numpy as np
import pytest

from workers.render.frames import select_frames


def test_a_50_hz_recording_at_10_fps_shows_every_fifth_frame_to_the_end() -> None:
    t_s = np.arange(501, dtype=np.float32) * np.float32(0.02)  # 10 s at 50 Hz, float32
    indices = select_frames(t_s, 10)
    assert len(indices) == 101
    assert np.array_equal(indices, np.arange(0, 501, 5))


def test_frames_repeat_above_the_recording_rate_and_never_run_ahead() -> None:
    t_s = np.array([0.0, 0.1, 0.35, 0.4])
    indices = select_frames(t_s, 20)
    video_t = np.arange(len(indices)) / 20
    assert len(indices) == 9
    assert np.all(t_s[indices] <= video_t + 1e-9)
    assert np.all(np.diff(indices) >= 0)


def test_an_empty_episode_has_no_frames_and_a_bad_rate_is_refused() -> None:
    assert select_frames(np.zeros(0), 10).shape == (0,)
    with pytest.raises(ValueError, match="fps must be positive"):
        select_frames(np.zeros(3), 0)
