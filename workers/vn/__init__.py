"""Velocity normalization (VN, DF1 report §4.2): speed-aware frame selection for downsampling.

Demonstrations of one task by different operators trace similar paths at different paces,
so plain downsampling gives training frames whose displacements disagree for similar states.
VN changes *which* source frames are selected so that the speed a policy perceives (the
displacement between consecutive output frames times the output rate) is consistent across
episodes. The recorded data is never modified. Pure functions over numpy arrays, no I/O.

Speed signal
    For frame i with centered window [lo_i, hi_i] of about `smoothing_s` (cut at the ends),
        v_i = || p_hi - p_lo || / (t_hi - t_lo),
    with p the stacked 6-D position of both end effectors: the window-averaged speed of the
    two arms together, i.e. the size of the bimanual action displacement. A frame moves when
    v_i >= moving_speed_m_s.

Stage 1 (align operators)
    Characteristic speed c_e of episode e = 30th percentile of v over its moving frames.
    m = median_e c_e. Speedup s_e = clip(m / c_e, 0.75, 1.5) (1 for an episode that never moves).
    By default every moving frame counts once (DF1). Because the start and stop of each
    motion spend many frames at low speed, that percentile shifts with where the moving
    threshold cuts them; `characteristic_weighting="distance"` weights frames by speed and
    makes c_e scale with the operator's pace whatever the threshold.

Stage 2 (compress fast motion)
    M = 80th percentile of the stage-1-aligned speeds s_e v_i of all moving frames of the task.
    With D = M - m, k = min_slope and u = x - m:
        H(x) = x                                  for x <= m,
        H(x) = m + k u + (1 - k) D u / (D + u)    for x > m,
        H^-1(y) = y for y <= m, else m + 2 w D / ((D - w) + sqrt((D - w)^2 + 4 k w D)),
        w = y - m.
    H is strictly increasing with slope H' = k + (1 - k) D^2 / (D + u)^2 in [k, 1], equal to 1
    at m (a continuous slope), H(x) <= x, and it saturates toward M as k -> 0. The minimum slope
    keeps H(x) / x >= k, so fast motion is slowed down at most 1/k times. If M <= m there is
    no fast band to compress and H is the identity. Unlike the curve of the report's Fig. 6, H
    never rises above the identity: stage 2 only slows fast motion down and stage 1 does all
    speeding up, which keeps H concave and its inverse in closed form.

Cursor
    Each source frame gets a playback rate r_i [source s per output s]:
        r_i = s_e H(s_e v_i) / v_i      other frames (= s_e where s_e v_i <= m),
        r_i = 1                         within 0.5 s of a gripper open/close (a crossing of
                                        `gripper_threshold`), and idle frames of the last 2 s,
        r_i = inf                       other idle frames: v_i below the moving speed and
                                        both grippers still; they are skipped.
    so that a moving frame is perceived at speed v_i r_i = H(s_e v_i). Finite rates are kept
    >= min(1, rate_hz dt) so a frame never needs showing twice. The output clock of frame i is
        tau_i = sum_{l < i} (t_{l+1} - t_l) / r_l    (a cumulative sum),
    and output frame j, at time j / rate_hz, takes the source frame whose tau is nearest
    (searchsorted): fast motion gets small steps, slow motion large ones.

Typical use::

    stats = task_statistics(episodes, params)          # once per task, stored as JSON
    selection = select_frames(t_s, ee_pos, gripper, stats, params)
    frames = selection.indices                         # source frames, one per output frame
"""

from workers.vn.measure import (
    SpeedVarianceComparison,
    median_perceived_speed,
    perceived_speed,
    perceived_speed_variance,
)
from workers.vn.params import EpisodeMotion, TaskSpeedStats, VNInputError, VNParams
from workers.vn.selection import (
    FrameSelection,
    gripper_event_times,
    playback_rate,
    select_frames,
    uniform_frames,
)
from workers.vn.speed import characteristic_speed, speed_signal, stage1_speedup, task_statistics
from workers.vn.speed_map import speed_map, speed_map_inverse

__all__ = [
    "EpisodeMotion",
    "FrameSelection",
    "SpeedVarianceComparison",
    "TaskSpeedStats",
    "VNInputError",
    "VNParams",
    "characteristic_speed",
    "gripper_event_times",
    "median_perceived_speed",
    "perceived_speed",
    "perceived_speed_variance",
    "playback_rate",
    "select_frames",
    "speed_map",
    "speed_map_inverse",
    "speed_signal",
    "stage1_speedup",
    "task_statistics",
    "uniform_frames",
]
