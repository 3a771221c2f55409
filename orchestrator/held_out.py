"""What a run reports, on its held-out report episodes (ALGORITHM.md section 7.1): pure functions
of stored features; nothing here is read by any decision.

- `compare(learner, reference, ...)`: a model's report gammas against R's report vectors on the
  same seeds (models mode: each member's mean; trajectories mode: each episode);
- `summarise_result(...)`: the run's result, with a 95 % bootstrap interval of the mean return
  (scipy's `bootstrap`, percentile method, seeded from the run seed so that it is reproducible)
  and a 95 % Wilson interval of the fall (failure) rate (scipy's `binomtest`).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy import stats

from db.values import Member
from orchestrator.decisions import Dominance, by_feature, demonstration_matrix

FloatArray = NDArray[np.float64]
BOOTSTRAP_RESAMPLES = 10_000


def compare(
    learner: FloatArray,
    reference: Sequence[Member],
    reference_features: Mapping[int, FloatArray],
    *,
    mode: str,
    tol: float,
) -> Dominance:
    """The report gammas of a model whose report episodes are `learner` `(n, K)` against R, each
    member's first n report episodes (`reference_features[model]`, at least `(n, K)`)."""
    matrix = _reference_matrix(reference, reference_features, len(learner), mode=mode)
    return Dominance.of(learner.mean(axis=0), matrix, tol=tol)


def _reference_matrix(
    reference: Sequence[Member], features: Mapping[int, FloatArray], n: int, *, mode: str
) -> FloatArray:
    """R on its first n report episodes, in member order (section 3's D, on report seeds)."""
    firsts = {m.model_id: features[m.model_id][:n] for m in reference}
    matrix, _, _ = demonstration_matrix(firsts, reference, mode=mode)
    return matrix


def bootstrap_ci95(
    values: FloatArray, statistic: Callable[[FloatArray], Any], *, seed: int
) -> tuple[float, float]:
    """95 % percentile-bootstrap interval of `statistic` over `values` `(n,)`
    (`BOOTSTRAP_RESAMPLES` resamples drawn from `seed`); a constant or single value is its own
    interval."""
    if len(values) < 2 or np.ptp(values) == 0:
        point = float(statistic(values))
        return point, point
    interval = stats.bootstrap(
        (values,),
        statistic,
        confidence_level=0.95,
        n_resamples=BOOTSTRAP_RESAMPLES,
        method="percentile",
        random_state=np.random.default_rng(seed),
    ).confidence_interval
    return float(interval.low), float(interval.high)


def mean_ci95(values: FloatArray, *, seed: int) -> tuple[float, float]:
    """95 % percentile-bootstrap interval of the mean of `values` `(n,)`."""
    return bootstrap_ci95(values, np.mean, seed=seed)


def rate_ci95(events: int, trials: int) -> tuple[float, float]:
    """95 % Wilson interval of a proportion `events / trials`."""
    interval = stats.binomtest(events, trials).proportion_ci(confidence_level=0.95, method="wilson")
    return float(interval.low), float(interval.high)


def summarise_result(
    *,
    model_id: int,
    iteration: int,
    selection_gamma: float | None,
    features: Sequence[str],
    learner: FloatArray,
    returns: FloatArray,
    failed: NDArray[np.bool_],
    reference: Sequence[Member],
    reference_features: Mapping[int, FloatArray],
    mode: str,
    tol: float,
    seed: int,
) -> dict[str, Any]:
    """The `result` object of `status --json` (section 7.1): the result model on its n report
    episodes (`learner` `(n, K)` normalised features, `returns` and `failed` `(n,)`).

    `margins[k]` is the smallest cost of R on feature k minus the model's (normalised units):
    positive where the model beats even the best demonstrator on that feature."""
    n = len(learner)
    matrix = _reference_matrix(reference, reference_features, n, mode=mode)
    report = Dominance.of(learner.mean(axis=0), matrix, tol=tol)
    falls = int(np.count_nonzero(failed))
    return {
        "model": model_id,
        "iteration": iteration,
        "selection_gamma": selection_gamma,
        "report_gamma": report.gamma,
        "report_gamma_exact": report.exact,
        "report_gamma_strict": report.strict,
        "report_gamma_per_feature": by_feature(features, report.per_feature),
        "report_episodes": n,
        "report_return_mean": float(returns.mean()),
        "report_return_ci95": list(mean_ci95(returns, seed=seed)),
        "report_fall_rate": falls / n,
        "report_fall_rate_ci95": list(rate_ci95(falls, n)),
        "margins": by_feature(features, matrix.min(axis=0) - learner.mean(axis=0)),
    }
