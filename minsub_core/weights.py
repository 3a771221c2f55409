"""The w update of ALGORITHM.md section 4 (exponentiated subgradient) and its learning rate.

``h_k = alpha_k * |SV_k| / N`` (support vectors after the cap), ``w_k <- w_k * exp(eta_t h_k)``,
then w is rescaled so that ``sum_k w_k = sum_k w_0,k``; ``eta_t = eta_0 / sqrt(1 + t)``.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike

from minsub_core import _libm
from minsub_core import _validation as v
from minsub_core._validation import BoolArray, FloatArray
from minsub_core.subdominance import _diff_t, _hinges_t, _support_t

_TINY = float(np.finfo(np.float64).tiny)


def learning_rate(eta0: float, t: int) -> float:
    """``eta_t = eta0 / sqrt(1 + t)`` for iteration ``t = 0, 1, ...`` (section 4)."""
    e = v.scalar(eta0, "eta0", min_value=0.0)
    t_ = v.integer(t, "t", min_value=0)
    return e / math.sqrt(1.0 + t_)


def _update_weights(
    w: FloatArray, alpha: FloatArray, support_t: BoolArray, eta: float, total: float
) -> FloatArray:
    """Unchecked update from the support-vector mask ``(K, N)`` at ``alpha``.

    Computed in log space with the largest exponent subtracted (the rescale makes that
    harmless), so exp never overflows; an entry that would underflow to 0 is floored at the
    smallest positive float so that w stays strictly positive.
    """
    n = support_t.shape[1]
    h = alpha * np.count_nonzero(support_t, axis=1) / n
    z = _libm.log(w) + eta * h
    z -= z.max()
    w_new = np.maximum(_libm.exp(z), _TINY)
    return w_new * (total / w_new.sum())


def update_weights(
    w: ArrayLike,
    learner: ArrayLike,
    demos: ArrayLike,
    alpha: ArrayLike,
    *,
    eta: float,
    w0: ArrayLike,
    cap: float = 1.0,
) -> FloatArray:
    """One w update of section 4 with the support vectors at ``alpha`` (after the cap).

    In the loop, ``alpha`` is alpha_{t+1} (section 4's order); this function just uses the
    alpha it is given.

    Args:
        w: current weights ``(K,)``, strictly positive. learner: ``(K,)``. demos: ``(N, K)``.
        alpha: ``(K,)``, >= 0. eta: eta_t >= 0. w0: initial weights ``(K,)``, strictly
        positive; only their sum is used. cap: ``sv_cap`` in (0, 1].

    Returns:
        the new weights ``(K,)``, strictly positive, with ``sum == sum(w0)``.
    """
    f, d = v.learner_and_demos(learner, demos)
    k = f.shape[0]
    w_ = v.positive_vector(w, k, "w")
    w0_ = v.positive_vector(w0, k, "w0")
    a = v.alpha_vector(alpha, k)
    eta_ = v.scalar(eta, "eta", min_value=0.0)
    c = v.cap_value(cap)
    sv = _support_t(_hinges_t(_diff_t(f, d), a), c)
    return _update_weights(w_, a, sv, eta_, float(w0_.sum()))
