"""Feature scales of ALGORITHM.md section 1: ``f_k = c_k / s_k``."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from minsub_core import _validation as v
from minsub_core._validation import FloatArray


def feature_scales(demos: ArrayLike, *, atol: float = 1e-8) -> FloatArray:
    """Per-feature scales ``s_k`` over the initial pool's demonstration vectors, shape ``(K,)``.

    ``s_k`` is the population standard deviation (ddof = 0) of column k. Where it is
    numerically zero (as when no demonstrator ever fell) ``s_k = 1``. "Numerically zero" is
    ``std_k <= atol * max(1, mean_j |c_jk|)``: a relative test for large costs (a constant
    column of 361.0 has float noise in its std) and an absolute one for small costs. With a
    single demonstration every scale is 1.

    Args:
        demos: raw (unscaled) cost vectors ``(N, K)``, N >= 1. atol: >= 0.
    """
    d = v.matrix(demos, "demos")
    tol = v.scalar(atol, "atol", min_value=0.0)
    std = d.std(axis=0)
    ref = np.maximum(1.0, np.abs(d).mean(axis=0))
    return np.where(std <= tol * ref, 1.0, std)
