"""One MinSub update (ALGORITHM.md sections 4 and 7), as a pure function.

``minsub_update`` takes the iteration's chosen learner and returns a frozen ``IterationUpdate``
with everything section 5 step 6 records about the update. Order (section 4, last paragraph):
J and the support vectors with alpha_t; then alpha_{t+1}; then w_{t+1} with alpha_{t+1} and the
support vectors recomputed under alpha_{t+1}. Shapes: learner ``(K,)``, demos D ``(N, K)``,
reference R ``(M, K)``, alpha, w, w0 ``(K,)``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike

from minsub_core import _validation as v
from minsub_core._validation import BoolArray, FloatArray
from minsub_core.alpha import _eg_alpha, _exact_alpha
from minsub_core.metrics import _dominance_stats
from minsub_core.subdominance import _diff_t, _hinges_t, _j, _support_t
from minsub_core.weights import _update_weights, learning_rate


@dataclass(frozen=True)
class MinSubParams:
    """Options of the MinSub updates (ALGORITHM.md section 4), validated on construction.

    All values are in normalised feature units (section 1).
    """

    lam: float = 0.01
    """lambda, the L2 coefficient on alpha in J; >= 0."""
    alpha_min: float = 0.5
    """Floor of alpha, >= 0. Must be > 0 for the loop not to stall (section 4)."""
    alpha_max: float = 100.0
    """Ceiling of alpha, >= alpha_min."""
    eta0: float = 0.5
    """Base learning rate eta_0 >= 0: ``eta_t = eta0 / sqrt(1 + t)`` (w update; alpha for eg)."""
    sv_cap: float = 1.0
    """Support-vector cap in (0, 1]: at most ``ceil(sv_cap * N)`` per feature; 1 = no cap."""
    alpha_update: Literal["exact", "eg"] = "exact"
    """``"exact"`` (per-feature exact argmin, default) or ``"eg"`` (exponentiated gradient)."""
    dominance_tol: float = 0.01
    """Tolerance of gamma's weak dominance (section 7), >= 0; gamma_exact uses 0."""

    def __post_init__(self) -> None:
        # Normalise numeric fields to Python floats (frozen: via object.__setattr__).
        object.__setattr__(self, "lam", v.scalar(self.lam, "lam", min_value=0.0))
        lo, hi = v.alpha_bounds(self.alpha_min, self.alpha_max)
        object.__setattr__(self, "alpha_min", lo)
        object.__setattr__(self, "alpha_max", hi)
        object.__setattr__(self, "eta0", v.scalar(self.eta0, "eta0", min_value=0.0))
        object.__setattr__(self, "sv_cap", v.cap_value(self.sv_cap, "sv_cap"))
        if self.alpha_update not in ("exact", "eg"):
            raise ValueError(f"alpha_update: must be 'exact' or 'eg', got {self.alpha_update!r}")
        tol = v.scalar(self.dominance_tol, "dominance_tol", min_value=0.0)
        object.__setattr__(self, "dominance_tol", tol)


@dataclass(frozen=True, eq=False)
class IterationUpdate:
    """What one update produces (ALGORITHM.md sections 4, 5 step 6 and 7).

    Arrays are read-only. Support-vector masks are ``(N, K)`` bool over D's rows.
    """

    t: int
    """The iteration t."""
    eta: float
    """The learning rate eta_t = eta0 / sqrt(1 + t) used by this update."""
    J: float
    """Subdominance J(f*, alpha_t) against D, with the lambda term."""
    hinges: FloatArray
    """``max(alpha_t,k d_jk + 1, 0)``, ``(N, K)``."""
    support: BoolArray
    """Support vectors at alpha_t (after the cap), ``(N, K)``."""
    sv_counts: np.ndarray
    """|SV_k| at alpha_t, ``(K,)`` ints."""
    alpha: FloatArray
    """alpha_t (a copy of the input), ``(K,)``."""
    alpha_next: FloatArray
    """alpha_{t+1}, ``(K,)``."""
    support_next: BoolArray
    """Support vectors at alpha_{t+1} (after the cap), used by the w update, ``(N, K)``."""
    w_next: FloatArray
    """w_{t+1}, ``(K,)``, positive, summing to sum(w0)."""
    gamma: float
    """Fraction of R weakly dominated on every feature within ``dominance_tol``."""
    gamma_exact: float
    """The same with tolerance 0."""
    gamma_strict: float
    """Fraction of R strictly dominated on every feature."""
    gamma_k: FloatArray
    """Per-feature gamma (with ``dominance_tol``), ``(K,)``."""


def minsub_update(
    *,
    t: int,
    learner: ArrayLike,
    demos: ArrayLike,
    alpha: ArrayLike,
    w: ArrayLike,
    w0: ArrayLike,
    reference: ArrayLike,
    params: MinSubParams,
) -> IterationUpdate:
    """One MinSub update for the chosen learner ``f*`` (section 4's order), vectorised.

    Args:
        t: the iteration, >= 0. learner: f* ``(K,)``. demos: the working set D ``(N, K)``.
        alpha: alpha_t ``(K,)``, >= 0. w: w_t ``(K,)`` > 0. w0: w_0 ``(K,)`` > 0 (its sum is
        kept). reference: the frozen reference set R ``(M, K)`` for the gamma metrics.
        params: the options.

    Returns:
        the frozen ``IterationUpdate``.
    """
    if not isinstance(params, MinSubParams):
        raise ValueError(f"params: expected MinSubParams, got {type(params).__name__}")
    f, d = v.learner_and_demos(learner, demos)
    k = f.shape[0]
    a = v.alpha_vector(alpha, k)
    w_ = v.positive_vector(w, k, "w")
    w0_ = v.positive_vector(w0, k, "w0")
    ref = v.matrix(reference, "reference", cols=k)
    eta = learning_rate(params.eta0, t)

    dt = _diff_t(f, d)  # (K, N) feature-major internals; results are (N, K) views
    hinges_t = _hinges_t(dt, a)
    j = _j(hinges_t, a, params.lam)
    sv_t = _support_t(hinges_t, params.sv_cap)

    if params.alpha_update == "exact":
        a_next = _exact_alpha(dt, params.lam, params.alpha_min, params.alpha_max)
    else:
        a_next = _eg_alpha(dt, a, sv_t, eta, params.lam, params.alpha_min, params.alpha_max)

    sv_next_t = _support_t(_hinges_t(dt, a_next), params.sv_cap)
    w_next = _update_weights(w_, a_next, sv_next_t, eta, float(w0_.sum()))

    gamma, gamma_exact, gamma_strict, gamma_k = _dominance_stats(f, ref, params.dominance_tol)

    return IterationUpdate(
        t=int(t),
        eta=eta,
        J=j,
        hinges=v.readonly(hinges_t.T),
        support=v.readonly(sv_t.T),
        sv_counts=v.readonly(np.count_nonzero(sv_t, axis=1)),
        alpha=v.readonly(a.copy()),
        alpha_next=v.readonly(a_next),
        support_next=v.readonly(sv_next_t.T),
        w_next=v.readonly(w_next),
        gamma=float(gamma),
        gamma_exact=float(gamma_exact),
        gamma_strict=float(gamma_strict),
        gamma_k=v.readonly(gamma_k),
    )
