"""Cross-episode speed variance as a policy sees it, with and without VN.

The perceived speed of output step j is the 6-D end-effector displacement between output
frames j and j+1 times the output rate [m/s]: the speed implied by consecutive training frames.
Each episode is summarized by the median perceived speed over its moving steps (at least
`moving_speed_m_s`), so pauses do not enter the summary. The cross-episode speed variance is
the variance (ddof 0) of those medians across episodes, and the log-variance that of their
natural logarithms; the baseline is uniform downsampling to the same rate.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass

import numpy as np
from numpy.typing import ArrayLike

from workers.vn.params import EpisodeMotion, FloatArray, TaskSpeedStats, VNInputError, VNParams
from workers.vn.selection import select_frames, uniform_frames
from workers.vn.speed import task_statistics


def perceived_speed(ee_pos: ArrayLike, indices: ArrayLike, rate_hz: float) -> FloatArray:
    """(N-1,) perceived speed [m/s] between consecutive selected frames.

    ee_pos: (T, 2, 3) positions [m]; indices: (N,) selected source frames; rate_hz: output rate.
    """
    flat = np.asarray(ee_pos, dtype=np.float64).reshape(-1, 6)
    disp = np.diff(flat[np.asarray(indices)], axis=0)
    speed: FloatArray = np.sqrt(np.einsum("ij,ij->i", disp, disp)) * rate_hz
    return speed


def median_perceived_speed(
    ee_pos: ArrayLike, indices: ArrayLike, rate_hz: float, moving_speed_m_s: float
) -> float:
    """Median perceived speed [m/s] over moving output steps; nan when no step moves."""
    speed = perceived_speed(ee_pos, indices, rate_hz)
    moving = speed[speed >= moving_speed_m_s]
    return float(np.median(moving)) if moving.size else float("nan")


@dataclass(frozen=True)
class SpeedVarianceComparison:
    """Cross-episode speed variance of baseline downsampling and of VN.

    Variances are in [m^2/s^2]; log-variances are of ln(speed in m/s), unitless. The median
    tuples hold one median perceived speed [m/s] per episode, in input order.
    """

    n_episodes: int
    baseline_variance: float
    vn_variance: float
    baseline_log_variance: float
    vn_log_variance: float
    baseline_medians_m_s: tuple[float, ...]
    vn_medians_m_s: tuple[float, ...]

    @property
    def variance_reduction(self) -> float:
        """1 - VN variance / baseline variance: 0.62 is the cut DF1 reports."""
        return 1.0 - self.vn_variance / self.baseline_variance

    @property
    def log_variance_reduction(self) -> float:
        return 1.0 - self.vn_log_variance / self.baseline_log_variance

    def to_dict(self) -> dict[str, object]:
        data: dict[str, object] = asdict(self)
        data["variance_reduction"] = self.variance_reduction
        data["log_variance_reduction"] = self.log_variance_reduction
        return data


def perceived_speed_variance(
    episodes: Sequence[EpisodeMotion],
    stats: TaskSpeedStats | None = None,
    params: VNParams | None = None,
) -> SpeedVarianceComparison:
    """Compare cross-episode speed variance of uniform downsampling and of VN.

    stats default to `task_statistics(episodes, params)`. Episodes with no moving output step
    under either selection are left out of both. Raises VNInputError when fewer than two
    episodes remain.
    """
    params = params or VNParams()
    stats = stats or task_statistics(episodes, params)
    baseline, normalized = [], []
    for ep in episodes:
        uniform = uniform_frames(ep.t_s, params.rate_hz).indices
        vn = select_frames(ep.t_s, ep.ee_pos, ep.gripper, stats, params).indices
        b = median_perceived_speed(ep.ee_pos, uniform, params.rate_hz, params.moving_speed_m_s)
        v = median_perceived_speed(ep.ee_pos, vn, params.rate_hz, params.moving_speed_m_s)
        if np.isfinite(b) and np.isfinite(v):
            baseline.append(b)
            normalized.append(v)
    if len(baseline) < 2:
        raise VNInputError(
            f"speed variance needs at least two moving episodes, got {len(baseline)}"
        )
    b_arr, v_arr = np.asarray(baseline), np.asarray(normalized)
    return SpeedVarianceComparison(
        n_episodes=len(baseline),
        baseline_variance=float(np.var(b_arr)),
        vn_variance=float(np.var(v_arr)),
        baseline_log_variance=float(np.var(np.log(b_arr))),
        vn_log_variance=float(np.var(np.log(v_arr))),
        baseline_medians_m_s=tuple(baseline),
        vn_medians_m_s=tuple(normalized),
    )
