"""Choosing the iteration's learner and the run's best learner (ALGORITHM.md section 5)."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from minsub_core import _validation as v
from minsub_core.subdominance import _diff_t, _hinges_t, _j


def choose_learner(
    candidates: ArrayLike, demos: ArrayLike, alpha: ArrayLike, *, lam: float, seeds: ArrayLike
) -> int:
    """Index of the candidate with the lowest ``J(f*, alpha_t)`` against D (section 5, step 3).

    Ties (exactly equal J) go to the lowest seed, then to the lower index. ``combine = mean``
    is the caller's business: it passes the single mixed learner.

    Args:
        candidates: candidates' feature vectors ``(S, K)``, S >= 1. demos: ``(N, K)``.
        alpha: alpha_t ``(K,)``, >= 0. lam: lambda >= 0. seeds: ``(S,)`` integers.
    """
    c = v.matrix(candidates, "candidates")
    s, k = c.shape
    d = v.matrix(demos, "demos", cols=k)
    a = v.alpha_vector(alpha, k)
    lam_ = v.scalar(lam, "lam", min_value=0.0)
    sd = v.int_vector(seeds, "seeds", length=s)
    js = np.array([_j(_hinges_t(_diff_t(c[i], d), a), a, lam_) for i in range(s)])  # S is small
    order = np.lexsort((np.arange(s), sd, js))
    return int(order[0])


def best_learner_key(gamma: float, j: float, iteration: int) -> tuple[float, float, int]:
    """Sort key for the run's "best learner so far" (section 5): the smallest key is best.

    Order: highest gamma against R, then lowest J, then earliest iteration. The key is
    ``(-gamma, J, iteration)``, so ``min(records, key=lambda r: best_learner_key(...))`` picks
    the best.
    """
    g = v.scalar(gamma, "gamma", min_value=0.0, max_value=1.0)
    jj = v.scalar(j, "j")
    it = v.integer(iteration, "iteration", min_value=0)
    return (-g, jj, it)


def is_better(
    candidate: tuple[float, float, int], incumbent: tuple[float, float, int] | None
) -> bool:
    """Whether ``candidate`` = (gamma, J, iteration) beats ``incumbent`` (None: always true).

    Uses ``best_learner_key``: higher gamma, then lower J, then earlier iteration.
    """
    if incumbent is None:
        return True
    return best_learner_key(*candidate) < best_learner_key(*incumbent)
