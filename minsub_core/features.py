"""Length-fair episode features of ALGORITHM.md section 1 (option ``pad``, default on)."""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from minsub_core import _validation as v
from minsub_core._validation import FloatArray


def episode_features(
    costs: ArrayLike,
    lengths: ArrayLike,
    failed: ArrayLike,
    horizon: Any,
    rate: ArrayLike,
    *,
    pad: bool = True,
) -> FloatArray:
    """Feature costs of E episodes from their raw records, shape ``(E, C)`` (a new array).

    For an episode that ended by failure after ``T < H`` steps (H the env's step limit), every
    rate component (``rate[c]`` true; BipedalWalker: ``torque``) is extrapolated to the full
    horizon, ``c <- c * H / T``. Other components (telescoping progress/posture, the one-off
    fall cost) and episodes that ended by success or by the time limit are unchanged. With
    ``pad=False`` the raw costs are returned (as a float copy). The costs are not scaled here
    (see ``feature_scales``).

    Args:
        costs: raw episode costs ``c = -sum_t r_t`` per component, ``(E, C)``.
        lengths: episode lengths T ``(E,)``, integers >= 1 and <= the horizon.
        failed: ``(E,)`` bool, true for episodes that ended by failure.
        horizon: the step limit H, an int >= 1 or ``(E,)`` ints >= 1.
        rate: ``(C,)`` bool, true for rate components.
        pad: apply the padding (default True).

    Raises:
        ValueError: on a bad shape, NaN, a length < 1 or a length above the horizon.
    """
    c = v.matrix(costs, "costs", min_rows=0).copy()
    e, n_comp = c.shape
    t = v.int_vector(lengths, "lengths", length=e)
    if np.any(t < 1):
        raise ValueError("lengths: every episode length must be >= 1")
    fail = v.bool_vector(failed, "failed", length=e)
    h_arr = np.asarray(horizon)
    h = (
        np.full(e, v.integer(horizon, "horizon"), dtype=np.int64)
        if h_arr.ndim == 0
        else v.int_vector(horizon, "horizon", length=e)
    )
    if np.any(h < 1):
        raise ValueError("horizon: must be >= 1")
    if np.any(t > h):
        raise ValueError("lengths: an episode length exceeds its horizon")
    r = v.bool_vector(rate, "rate", length=n_comp)
    if not pad:
        return c
    rows = fail & (t < h)
    if np.any(rows) and np.any(r):
        factor = h[rows].astype(np.float64) / t[rows]
        c[np.ix_(rows, r)] *= factor[:, None]
    return c
