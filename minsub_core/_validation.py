"""Shared argument checks for ``minsub_core`` (private).

Every public function of the package converts and checks its array arguments through these
helpers, so that a bad shape, a NaN or a negative alpha raises ``ValueError`` with a message
that names the offending argument (docs/INTERFACES.md).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]
IntArray = NDArray[np.int64]


def _to_float(x: Any, name: str) -> FloatArray:
    try:
        arr = np.asarray(x, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name}: cannot be converted to a float array ({exc})") from None
    return arr


def _check_finite(arr: FloatArray, name: str) -> None:
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name}: contains NaN or infinite values")


def vector(x: Any, name: str, *, length: int | None = None, min_length: int = 1) -> FloatArray:
    """``x`` as a finite float64 array of shape ``(length,)`` (any length >= min_length if None)."""
    arr = _to_float(x, name)
    if arr.ndim != 1:
        raise ValueError(f"{name}: expected a 1-D array, got shape {arr.shape}")
    if length is not None and arr.shape[0] != length:
        raise ValueError(f"{name}: expected shape ({length},), got {arr.shape}")
    if arr.shape[0] < min_length:
        raise ValueError(f"{name}: expected at least {min_length} entries, got {arr.shape[0]}")
    _check_finite(arr, name)
    return arr


def matrix(x: Any, name: str, *, cols: int | None = None, min_rows: int = 1) -> FloatArray:
    """``x`` as a finite float64 array of shape ``(rows, cols)`` with ``rows >= min_rows``."""
    arr = _to_float(x, name)
    if arr.ndim != 2:
        raise ValueError(f"{name}: expected a 2-D array, got shape {arr.shape}")
    if cols is not None and arr.shape[1] != cols:
        raise ValueError(f"{name}: expected {cols} columns (features), got shape {arr.shape}")
    if arr.shape[1] < 1:
        raise ValueError(f"{name}: expected at least one column, got shape {arr.shape}")
    if arr.shape[0] < min_rows:
        raise ValueError(f"{name}: expected at least {min_rows} rows, got shape {arr.shape}")
    _check_finite(arr, name)
    return arr


def learner_and_demos(learner: Any, demos: Any) -> tuple[FloatArray, FloatArray]:
    """The learner ``(K,)`` and the demonstrations ``(N, K)``, N >= 1, checked together."""
    f = vector(learner, "learner")
    d = matrix(demos, "demos", cols=f.shape[0])
    return f, d


def alpha_vector(alpha: Any, k: int, name: str = "alpha") -> FloatArray:
    """alpha ``(K,)``: finite and non-negative."""
    a = vector(alpha, name, length=k)
    if np.any(a < 0):
        raise ValueError(f"{name}: must be non-negative, got {a.tolist()}")
    return a


def positive_vector(x: Any, k: int, name: str) -> FloatArray:
    """A ``(K,)`` vector of finite, strictly positive entries (reward weights)."""
    v = vector(x, name, length=k)
    if np.any(v <= 0):
        raise ValueError(f"{name}: must be strictly positive, got {v.tolist()}")
    return v


def scalar(
    x: Any,
    name: str,
    *,
    min_value: float | None = None,
    max_value: float | None = None,
    min_inclusive: bool = True,
) -> float:
    """A finite Python float, optionally bounded below (inclusive or not) and above (inclusive)."""
    if isinstance(x, bool):
        raise ValueError(f"{name}: expected a number, got a bool")
    try:
        v = float(x)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: expected a number, got {x!r}") from None
    if not math.isfinite(v):
        raise ValueError(f"{name}: must be finite, got {v}")
    if min_value is not None:
        if min_inclusive and v < min_value:
            raise ValueError(f"{name}: must be >= {min_value}, got {v}")
        if not min_inclusive and v <= min_value:
            raise ValueError(f"{name}: must be > {min_value}, got {v}")
    if max_value is not None and v > max_value:
        raise ValueError(f"{name}: must be <= {max_value}, got {v}")
    return v


def integer(x: Any, name: str, *, min_value: int | None = None) -> int:
    """A Python int (numpy integers accepted, bools and floats refused)."""
    if isinstance(x, bool) or not isinstance(x, int | np.integer):
        raise ValueError(f"{name}: expected an integer, got {x!r}")
    v = int(x)
    if min_value is not None and v < min_value:
        raise ValueError(f"{name}: must be >= {min_value}, got {v}")
    return v


def cap_value(cap: Any, name: str = "cap") -> float:
    """The support-vector cap, in (0, 1]."""
    return scalar(cap, name, min_value=0.0, max_value=1.0, min_inclusive=False)


def alpha_bounds(alpha_min: Any, alpha_max: Any) -> tuple[float, float]:
    """``0 <= alpha_min <= alpha_max``, both finite."""
    lo = scalar(alpha_min, "alpha_min", min_value=0.0)
    hi = scalar(alpha_max, "alpha_max", min_value=0.0)
    if lo > hi:
        raise ValueError(f"alpha_min: must be <= alpha_max, got alpha_min={lo}, alpha_max={hi}")
    return lo, hi


def bool_vector(x: Any, name: str, *, length: int) -> BoolArray:
    """A ``(length,)`` boolean array; integer 0/1 arrays are accepted too."""
    arr = np.asarray(x)
    if arr.ndim != 1 or arr.shape[0] != length:
        raise ValueError(f"{name}: expected shape ({length},), got {arr.shape}")
    if arr.dtype == np.bool_:
        return arr.astype(np.bool_, copy=True)
    if np.issubdtype(arr.dtype, np.integer) and np.all((arr == 0) | (arr == 1)):
        return arr.astype(np.bool_)
    raise ValueError(f"{name}: expected booleans, got dtype {arr.dtype}")


def int_vector(x: Any, name: str, *, length: int | None = None) -> IntArray:
    """A 1-D integer array (float arrays with integral values are accepted)."""
    arr = np.asarray(x)
    if arr.ndim != 1 or (length is not None and arr.shape[0] != length):
        want = f"({length},)" if length is not None else "a 1-D array"
        raise ValueError(f"{name}: expected shape {want}, got {arr.shape}")
    if arr.dtype == np.bool_:
        raise ValueError(f"{name}: expected integers, got booleans")
    if np.issubdtype(arr.dtype, np.integer):
        return arr.astype(np.int64)
    if np.issubdtype(arr.dtype, np.floating):
        if not np.all(np.isfinite(arr)) or not np.all(arr == np.round(arr)):
            raise ValueError(f"{name}: expected integer values")
        return arr.astype(np.int64)
    raise ValueError(f"{name}: expected integers, got dtype {arr.dtype}")


def readonly(arr: np.ndarray) -> np.ndarray:
    """Mark ``arr`` read-only (used for arrays held by frozen result objects) and return it."""
    arr.flags.writeable = False
    return arr
