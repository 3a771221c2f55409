"""Metrics of ALGORITHM.md section 7: gamma (dominance) and its variants, interquartile mean.

Shapes: learner ``(K,)``, demos (here usually the reference set R) ``(N, K)``. Lower feature
values are better.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike

from minsub_core import _validation as v
from minsub_core._validation import FloatArray


def _ref_t(demos: FloatArray) -> FloatArray:
    """Feature-major ``(K, N)`` copy: the reductions below run on contiguous rows."""
    return np.ascontiguousarray(demos.T)


def _all_fraction(mask_t: np.ndarray) -> float:
    """Fraction of columns j of a ``(K, N)`` mask that are true for every feature."""
    return np.count_nonzero(np.logical_and.reduce(mask_t, axis=0)) / mask_t.shape[1]


def _weak_t(learner: FloatArray, ref_t: FloatArray, tol: float) -> np.ndarray:
    return learner[:, None] <= ref_t + tol


def dominance(learner: ArrayLike, demos: ArrayLike, *, tol: float = 0.0) -> float:
    """gamma: the fraction of demonstrations weakly dominated on every feature (section 7).

    Demonstration j counts when ``f*_k <= f_k(xi_j) + tol`` for every k. The run's config
    defaults ``dominance_tol`` to 0.01 (normalised units); ``tol = 0`` gives gamma_exact.

    Args:
        learner: ``(K,)``. demos: ``(N, K)``, N >= 1. tol: >= 0.
    """
    f, d = v.learner_and_demos(learner, demos)
    t = v.scalar(tol, "tol", min_value=0.0)
    return _all_fraction(_weak_t(f, _ref_t(d), t))


def dominance_per_feature(learner: ArrayLike, demos: ArrayLike, *, tol: float = 0.0) -> FloatArray:
    """gamma_k: per feature k, the fraction of j with ``f*_k <= f_k(xi_j) + tol``; ``(K,)``."""
    f, d = v.learner_and_demos(learner, demos)
    t = v.scalar(tol, "tol", min_value=0.0)
    return np.count_nonzero(_weak_t(f, _ref_t(d), t), axis=1) / d.shape[0]


def strict_dominance(learner: ArrayLike, demos: ArrayLike) -> float:
    """gamma_strict: the fraction of j with ``f*_k < f_k(xi_j)`` on every feature k."""
    f, d = v.learner_and_demos(learner, demos)
    return _all_fraction(f[:, None] < _ref_t(d))


def _dominance_stats(
    learner: FloatArray, reference: FloatArray, tol: float
) -> tuple[float, float, float, FloatArray]:
    """Unchecked (gamma, gamma_exact, gamma_strict, gamma_k) against ``reference`` ``(M, K)``."""
    ref_t = _ref_t(reference)
    weak = _weak_t(learner, ref_t, tol)
    gamma_k = np.count_nonzero(weak, axis=1) / ref_t.shape[1]
    exact = _weak_t(learner, ref_t, 0.0)
    strict = learner[:, None] < ref_t
    return _all_fraction(weak), _all_fraction(exact), _all_fraction(strict), gamma_k


def interquartile_mean(x: ArrayLike) -> float:
    """Interquartile mean: the mean of the middle 50% of the values (section 7, across seeds).

    Same semantics as ``scipy.stats.trim_mean(x, 0.25)``: sort, drop ``floor(n/4)`` values at
    each end, average the rest. For n < 4 nothing is dropped, so it is the plain mean (with
    the S = 1 to 3 seeds of a small run there is no quartile to drop).

    Args:
        x: a 1-D array of at least one finite value.
    """
    a = np.sort(v.vector(x, "x"))
    cut = math.floor(a.shape[0] * 0.25)
    return float(np.mean(a[cut : a.shape[0] - cut]))
