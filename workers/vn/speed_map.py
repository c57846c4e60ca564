"""The stage-2 speed map H, its inverse and the playback-rate factor H(x)/x.

With D = M - m > 0, k = min_slope in (0, 1] and u = x - m:

    H(x) = x                                   x <= m
    H(x) = m + k u + (1 - k) D u / (D + u)     x >  m

    H^-1(y) = y                                y <= m
    H^-1(y) = m + u(w),  w = y - m             y >  m,
    u(w) = 2 w D / ((D - w) + sqrt((D - w)^2 + 4 k w D))

(u(w) is the positive root of k u^2 + (D - w) u - w D = 0, written so that it stays accurate
for small k.) When M <= m there is no band of fast speeds to compress and H is the identity.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from workers.vn.params import FloatArray, VNInputError


def _check(lower_m_s: float, min_slope: float) -> None:
    if not lower_m_s > 0:
        raise VNInputError(f"lower breakpoint m must be > 0 m/s, got {lower_m_s!r}")
    if not 0 < min_slope <= 1:
        raise VNInputError(f"min_slope must be in (0, 1], got {min_slope!r}")


def speed_map(
    v: ArrayLike, lower_m_s: float, upper_m_s: float, min_slope: float = 0.25
) -> FloatArray:
    """H(v): output speed [m/s] for input speed `v` [m/s], same shape as `v`.

    lower_m_s, upper_m_s: the breakpoints m and M [m/s]; min_slope: k in (0, 1].
    Strictly increasing with slope in [k, 1], continuous slope at m, identity below m; for
    k -> 0 it saturates at M. Raises VNInputError for m <= 0 or a bad min_slope.
    """
    _check(lower_m_s, min_slope)
    m = lower_m_s
    x = np.asarray(v, dtype=np.float64)
    if upper_m_s <= m:
        return x.copy()
    span = upper_m_s - m
    u = np.maximum(x - m, 0.0)
    compressed = m + min_slope * u + (1.0 - min_slope) * span * u / (span + u)
    return np.where(x > m, compressed, x)


def speed_map_inverse(
    y: ArrayLike, lower_m_s: float, upper_m_s: float, min_slope: float = 0.25
) -> FloatArray:
    """H^-1(y): the input speed [m/s] that `speed_map` sends to `y` [m/s], same shape as `y`.

    Arguments as for `speed_map`. Defined for every y, since H maps onto the reals.
    """
    _check(lower_m_s, min_slope)
    m = lower_m_s
    out = np.asarray(y, dtype=np.float64)
    if upper_m_s <= m:
        return out.copy()
    span = upper_m_s - m
    w = np.maximum(out - m, 0.0)
    gap = span - w
    root = np.sqrt(gap * gap + 4.0 * min_slope * w * span)
    # Two forms of one root: each avoids cancellation on its side of w = D.
    with np.errstate(divide="ignore", invalid="ignore"):
        u = np.where(
            gap >= 0,
            2.0 * w * span / (gap + root),
            (root - gap) / (2.0 * min_slope),
        )
    return np.where(out > m, m + u, out)


def rate_factor(x: FloatArray, lower_m_s: float, upper_m_s: float, min_slope: float) -> FloatArray:
    """H(x) / x for speeds x >= 0 [m/s], (T,): 1 below m, in [min_slope, 1) above it.

    Multiplying a playback rate by this factor turns perceived speed x into H(x).
    """
    mapped = speed_map(x, lower_m_s, upper_m_s, min_slope)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(x > lower_m_s, mapped / x, 1.0)
