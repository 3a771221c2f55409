"""Subdominance J, hinge values and support vectors (ALGORITHM.md section 4).

With ``d_jk = f*_k - f_k(xi_j)`` (learner minus demonstration, lower cost is better)::

    hinge_jk = max(alpha_k * d_jk + 1, 0)
    J(f*, alpha) = (1/N) * sum_j sum_k hinge_jk + (lam/2) * sum_k alpha_k^2
    SV_k = { j : alpha_k * d_jk + 1 > 0 }     (optionally capped, see ``support_vectors``)

Shapes: learner ``(K,)``, demos ``(N, K)``, alpha ``(K,)``.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike

from minsub_core import _validation as v
from minsub_core._validation import BoolArray, FloatArray


def _diff_t(learner: FloatArray, demos: FloatArray) -> FloatArray:
    """``d_jk = f*_k - f_jk`` in feature-major layout: C-contiguous ``(K, N)``.

    The internals work on rows of length N (one per feature): sorts, counts and reductions over
    demonstrations then run on contiguous memory, which is several times faster than reducing
    the short axis of an ``(N, K)`` array.
    """
    out = np.empty((demos.shape[1], demos.shape[0]))
    np.subtract(learner[:, None], demos.T, out=out)
    return out


def _hinges_t(dt: FloatArray, alpha: FloatArray) -> FloatArray:
    """Unchecked ``max(alpha_k d_jk + 1, 0)`` from ``dt`` ``(K, N)``; returns ``(K, N)``."""
    h = dt * alpha[:, None]
    h += 1.0
    np.maximum(h, 0.0, out=h)
    return h


def _hinges(learner: FloatArray, demos: FloatArray, alpha: FloatArray) -> FloatArray:
    """Unchecked hinge values, shape ``(N, K)`` (a transposed view of the ``(K, N)`` array)."""
    return _hinges_t(_diff_t(learner, demos), alpha).T


def cap_limit(cap: float, n: int) -> int:
    """Number of support vectors kept per feature: ``ceil(cap * N)``, at least 1.

    ``cap * N`` is rounded to 9 decimals before the ceiling so that float noise
    (``0.1 * 30 == 3.0000000000000004``) does not keep one vector too many.
    """
    return max(1, math.ceil(round(cap * n, 9)))


def _support_t(hinges_t: FloatArray, cap: float) -> BoolArray:
    """Unchecked support vectors ``(K, N)`` from hinge values ``(K, N)`` (section 4, with cap)."""
    sv = hinges_t > 0.0
    n = hinges_t.shape[1]
    limit = cap_limit(cap, n)
    if limit >= n:
        return sv
    counts = np.count_nonzero(sv, axis=1)
    for k in np.flatnonzero(counts > limit):  # loop over features only (K is tiny)
        # O(N) selection instead of a sort: thr is the limit-th largest hinge (> 0 here since
        # more than `limit` hinges are positive). Keep every hinge above it, and of those equal
        # to it the ones with the lowest demonstration index, as a stable sort would.
        row = hinges_t[k]
        thr = np.partition(row, n - limit)[n - limit]
        above = row > thr
        tied = row == thr
        tied &= np.cumsum(tied) <= limit - np.count_nonzero(above)
        sv[k] = above | tied
    return sv


def _j(hinges: FloatArray, alpha: FloatArray, lam: float) -> float:
    """J from hinge values (either layout: only their sum is used)."""
    n = hinges.size // alpha.shape[0]
    return float(hinges.sum() / n + 0.5 * lam * float(np.dot(alpha, alpha)))


def hinge_values(learner: ArrayLike, demos: ArrayLike, alpha: ArrayLike) -> FloatArray:
    """Hinge values ``max(alpha_k * d_jk + 1, 0)``, shape ``(N, K)`` (section 4).

    Args:
        learner: the learner's feature vector ``f*``, shape ``(K,)``.
        demos: demonstration feature vectors, shape ``(N, K)``, N >= 1.
        alpha: per-feature margins' inverse scales, shape ``(K,)``, non-negative.
    """
    f, d = v.learner_and_demos(learner, demos)
    a = v.alpha_vector(alpha, f.shape[0])
    return _hinges(f, d, a)


def subdominance(
    learner: ArrayLike, demos: ArrayLike, alpha: ArrayLike, *, lam: float = 0.0
) -> float:
    """Subdominance ``J(f*, alpha)`` of section 4 (a float >= 0).

    ``J = (1/N) sum_j sum_k max(alpha_k d_jk + 1, 0) + (lam/2) sum_k alpha_k^2``; it equals the
    lam-term alone exactly when every hinge is inactive, i.e. the learner beats every
    demonstration on every feature k by at least the margin ``1/alpha_k``.

    Args:
        learner: shape ``(K,)``. demos: shape ``(N, K)``. alpha: shape ``(K,)``, >= 0.
        lam: the L2 coefficient lambda, >= 0.
    """
    f, d = v.learner_and_demos(learner, demos)
    a = v.alpha_vector(alpha, f.shape[0])
    lam_ = v.scalar(lam, "lam", min_value=0.0)
    return _j(_hinges(f, d, a), a, lam_)


def support_vectors(
    learner: ArrayLike, demos: ArrayLike, alpha: ArrayLike, *, cap: float = 1.0
) -> BoolArray:
    """Support vectors per feature, a boolean mask of shape ``(N, K)`` (section 4).

    ``SV_k = {j : alpha_k d_jk + 1 > 0}`` (strict: a hinge exactly at 0 is not a support
    vector). With ``cap < 1`` at most ``ceil(cap * N)`` are kept per feature, those with the
    largest hinge value; ties go to the lower demonstration index (stable sort).

    Args:
        learner: shape ``(K,)``. demos: shape ``(N, K)``. alpha: shape ``(K,)``, >= 0.
        cap: ``sv_cap`` in (0, 1]; 1 keeps every support vector.
    """
    f, d = v.learner_and_demos(learner, demos)
    a = v.alpha_vector(alpha, f.shape[0])
    c = v.cap_value(cap)
    return _support_t(_hinges_t(_diff_t(f, d), a), c).T
