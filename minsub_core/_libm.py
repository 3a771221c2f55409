"""exp and log with the same bits on every CPU (ALGORITHM.md section 8).

numpy runs float64 ``exp`` and ``log`` on kernels of its own where the CPU has AVX-512 (its
run-time dispatch) and on the C library's functions elsewhere, and the two round differently
in the last bit now and then: the w updates of results/results.db were made on an AVX-512
machine, and 2 of its 122 come out one ulp apart on an AVX2 one (docs/DESIGN-NOTES.md,
"numpy's exp and log"). CPython's `math` calls the C library's on every CPU (glibc's build for
FMA on every CPU with AVX2, which the numeric pin assumes; a run records its C library). The
vectors here have K entries (a handful), so the loop costs nothing that matters.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from minsub_core._validation import FloatArray


def _exp(t: float) -> float:
    try:
        return math.exp(t)
    except OverflowError:  # numpy's answer, without its warning
        return math.inf


def _log(t: float) -> float:
    if t > 0.0 or math.isnan(t):
        return math.log(t)
    return -math.inf if t == 0.0 else math.nan


def _each(f: Callable[[float], float], x: FloatArray) -> FloatArray:
    return np.array([f(t) for t in x.ravel().tolist()], dtype=np.float64).reshape(x.shape)


def exp(x: FloatArray) -> FloatArray:
    """``np.exp(x)`` for float64 ``x`` of any shape, through the C library on every CPU."""
    return _each(_exp, x)


def log(x: FloatArray) -> FloatArray:
    """``np.log(x)`` for float64 ``x`` of any shape, through the C library on every CPU
    (0 gives -inf and a negative number nan, as numpy's)."""
    return _each(_log, x)
