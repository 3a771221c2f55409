"""The alpha updates of ALGORITHM.md section 4: ``exact`` (default) and ``eg``.

Per feature k the exact update minimises the convex, piecewise-quadratic function

    g_k(a) = (1/N) * sum_j max(a * d_jk + 1, 0) + (lam/2) * a^2,   a in [alpha_min, alpha_max]

with ``d_jk = f*_k - f_k(xi_j)``. Shapes: learner ``(K,)``, demos ``(N, K)``, alpha ``(K,)``.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from minsub_core import _libm
from minsub_core import _validation as v
from minsub_core._validation import BoolArray, FloatArray
from minsub_core.subdominance import _diff_t, _hinges_t, _support_t


def _exact_alpha(dt: FloatArray, lam: float, lo: float, hi: float) -> FloatArray:
    """Unchecked exact minimiser from ``dt = f* - f_j`` ``(K, N)``; one sort per feature.

    Loops over the K features (vectorised over N: no loop over demonstrations).

    For a >= 0 the hinge of j is active for every a when ``d_jk >= 0`` and for ``a < b_j``
    when ``d_jk < 0``, with breakpoint ``b_j = -1/d_jk``. Sorting ``d`` ascending sorts the
    breakpoints ascending too (``-1/d`` increases with d on d < 0) and puts the always-active
    ``d >= 0`` last. On segment i, ``[b_(i-1), b_i]`` (``b_(-1) = 0``, ``b_N = inf``), the
    active hinges are the sorted entries ``i, i+1, ...``, so the right-derivative is
    ``S_i/N + lam*a`` with ``S_i`` the suffix sum of sorted d (``S_N = 0``). g is convex, so
    its smallest minimiser on ``[0, inf)`` lies on the first segment whose derivative at the
    right end is >= 0: at that segment's left end if the derivative there is already >= 0,
    else at the stationary point ``-S_i / (N lam)``. For a convex g the smallest minimiser on
    ``[alpha_min, alpha_max]`` is that point clipped to the interval (with lam == 0, where g is
    piecewise linear and may be flat, this gives the smallest minimiser, as section 4 asks).
    """
    k, n = dt.shape
    out = np.empty(k)
    for r in range(k):  # loop over features only (K is tiny); each row stays in cache
        d = np.sort(dt[r])  # most negative first
        brk = np.full(n, np.inf)
        with np.errstate(over="ignore"):  # -1/d for subnormal d overflows to inf: never leaves
            np.divide(-1.0, d, out=brk, where=d < 0)
        suffix = np.cumsum(d[::-1])[::-1]  # S_0 .. S_(N-1)
        with np.errstate(over="ignore"):  # lam * (huge breakpoint) -> inf is the right answer
            # Right-end derivative >= 0 (lam == 0 compares the slope alone: 0 * inf is NaN).
            cond = (suffix + (n * lam) * brk >= 0) if lam > 0 else (suffix >= 0)
        # First segment that holds the minimiser; the last one (i = N, slope S_N = 0 plus
        # lam * a) always does, which also guards float noise in S.
        i = int(np.argmax(cond)) if cond.any() else n
        a = float(brk[i - 1]) if i > 0 else 0.0
        if lam > 0:
            s_i = float(suffix[i]) if i < n else 0.0
            a = max(a, -s_i / (n * lam))
        out[r] = a
    return np.clip(out, lo, hi)


def exact_alpha(
    learner: ArrayLike,
    demos: ArrayLike,
    *,
    lam: float,
    alpha_max: float,
    alpha_min: float = 0.0,
) -> FloatArray:
    """The ``exact`` alpha update of section 4: per feature, the argmin on [alpha_min, alpha_max].

    Minimises ``(1/N) sum_j max(a d_jk + 1, 0) + (lam/2) a^2`` exactly (sorted breakpoints
    ``-1/d_jk``, suffix sums for the slope of every segment), O(N log N) per feature, no loop
    over demonstrations. Where the minimum is flat (only possible with lam == 0) the smallest
    minimiser is returned. Note the run's config defaults ``alpha_min`` to 0.5 (section 4 on
    why the floor matters); this function's default of 0 is the bare mathematical problem.

    Args:
        learner: shape ``(K,)``. demos: shape ``(N, K)``, N >= 1.
        lam: lambda >= 0. alpha_max, alpha_min: ``0 <= alpha_min <= alpha_max``.

    Returns:
        alpha of shape ``(K,)``.
    """
    f, d = v.learner_and_demos(learner, demos)
    lam_ = v.scalar(lam, "lam", min_value=0.0)
    lo, hi = v.alpha_bounds(alpha_min, alpha_max)
    return _exact_alpha(_diff_t(f, d), lam_, lo, hi)


def _eg_alpha(
    dt: FloatArray,
    alpha: FloatArray,
    support_t: BoolArray,
    eta: float,
    lam: float,
    lo: float,
    hi: float,
) -> FloatArray:
    """Unchecked EG step from ``dt`` ``(K, N)`` and the support vectors ``(K, N)`` at alpha."""
    n = dt.shape[1]
    g = np.sum(dt, axis=1, where=support_t) / n + lam * alpha
    return np.clip(alpha * _libm.exp(-eta * g), lo, hi)


def eg_alpha(
    learner: ArrayLike,
    demos: ArrayLike,
    alpha: ArrayLike,
    *,
    eta: float,
    lam: float,
    alpha_min: float,
    alpha_max: float,
    cap: float = 1.0,
) -> FloatArray:
    """The ``eg`` alpha update of section 4 (the proposal's exponentiated-gradient rule).

    ``g_k = (1/N) sum_{j in SV_k} d_jk + lam alpha_k`` with the support vectors at the given
    alpha (after the cap), then ``alpha_k <- clip(alpha_k exp(-eta g_k), alpha_min, alpha_max)``.

    Args:
        learner: ``(K,)``. demos: ``(N, K)``. alpha: ``(K,)``, >= 0.
        eta: the learning rate eta_t >= 0. lam: lambda >= 0.
        alpha_min, alpha_max: ``0 <= alpha_min <= alpha_max``. cap: ``sv_cap`` in (0, 1].

    Returns:
        the new alpha, shape ``(K,)``.
    """
    f, d = v.learner_and_demos(learner, demos)
    a = v.alpha_vector(alpha, f.shape[0])
    eta_ = v.scalar(eta, "eta", min_value=0.0)
    lam_ = v.scalar(lam, "lam", min_value=0.0)
    lo, hi = v.alpha_bounds(alpha_min, alpha_max)
    c = v.cap_value(cap)
    dt = _diff_t(f, d)
    sv = _support_t(_hinges_t(dt, a), c)
    return _eg_alpha(dt, a, sv, eta_, lam_, lo, hi)
