"""Arms of a campaign (or of a sweep) compared across run seeds: pure functions of per-seed values.

A campaign's arm gives one number per run seed (a result's mean return over its 100 held-out
report episodes, say). Two arms run on the same seeds share each seed's novice pool and report
seeds, so they are compared seed by seed (issue 26: the per-seed intervals of a result measure one
policy's episode noise, not training variability).

- `paired(a, b)`: the per-seed differences `a[s] - b[s]` on the seeds both have, their mean with
  a 95 % percentile-bootstrap interval, the exact Wilcoxon signed-rank p and the sign test's p;
- `holm(p)`: Holm's step-down adjustment of a family of p-values;
- `seeds_needed(d)`: how many seeds a paired t-test needs to see a mean difference of `d`'s size
  with power 0.8 at alpha 0.05;
- `iqm_ci(x)`: the interquartile mean over seeds with its 95 % percentile-bootstrap interval
  (rliable's stratified bootstrap with one task).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from scipy import stats

from minsub_core import interquartile_mean
from orchestrator.held_out import bootstrap_ci95

ALPHA = 0.05
POWER = 0.8
MAX_SEEDS = 10_000


def iqm_ci(values: Sequence[float], *, seed: int = 0) -> dict[str, Any]:
    """Interquartile mean of `values` `(n,)` with its 95 % percentile-bootstrap interval over
    them (`held_out.bootstrap_ci95`); a constant or single value is its own interval."""
    x = np.asarray(values, dtype=float)
    low, high = bootstrap_ci95(x, interquartile_mean, seed=seed)
    return {"iqm": float(interquartile_mean(x)), "ci95": [low, high], "n": len(x)}


def paired(a: Mapping[int, float], b: Mapping[int, float], *, seed: int = 0) -> dict[str, Any]:
    """Arm `a` against arm `b` on the run seeds both have (`{seed: value}` each).

    `differences`: `a[s] - b[s]` per common seed, in seed order; `mean` with `ci95`, a
    percentile bootstrap of the mean over those seeds (with 5 seeds it is narrower than the
    t interval: a bootstrap of n values cannot see tails it has not drawn); `wilcoxon_p`, the
    two-sided exact signed-rank p (None under 1 nonzero difference); `sign_p`, the two-sided
    binomial test of the positive differences among the nonzero ones; `min_p`, the smallest
    two-sided p the signed-rank test can give on this many nonzero differences, 2 / 2^n (0.0625
    with 5: no 5-seed comparison reaches 0.05 on it, whatever the differences)."""
    seeds = sorted(set(a) & set(b))
    d = np.asarray([a[s] - b[s] for s in seeds], dtype=float)
    out: dict[str, Any] = {"seeds": seeds, "differences": d.tolist(), "n": len(d)}
    if len(d) == 0:
        return out | {"mean": None, "ci95": None, "wilcoxon_p": None, "sign_p": None, "min_p": None}
    nonzero = d[d != 0]
    out["mean"] = float(d.mean())
    out["ci95"] = list(bootstrap_ci95(d, np.mean, seed=seed))
    out["wilcoxon_p"] = (
        float(stats.wilcoxon(nonzero, method="exact").pvalue) if len(nonzero) >= 1 else None
    )
    out["sign_p"] = (
        float(stats.binomtest(int((nonzero > 0).sum()), len(nonzero)).pvalue)
        if len(nonzero)
        else None
    )
    out["min_p"] = min(1.0, 2.0 / 2 ** len(nonzero))
    return out


def holm(pvalues: Mapping[str, float | None]) -> dict[str, float | None]:
    """Holm's step-down adjusted p-values of a family (`{comparison: p}`; a None stays None and
    does not count): the k-th smallest of m is `max_{j <= k} min(1, (m - j + 1) p_(j))`. A
    comparison stands at level alpha when its adjusted p is below alpha."""
    present = sorted((p, name) for name, p in pvalues.items() if p is not None)
    m = len(present)
    adjusted: dict[str, float | None] = {name: None for name in pvalues}
    running = 0.0
    for j, (p, name) in enumerate(present):
        running = max(running, min(1.0, (m - j) * p))
        adjusted[name] = running
    return adjusted


def seeds_needed(
    differences: Sequence[float], *, alpha: float = ALPHA, power: float = POWER
) -> int | None:
    """The fewest seeds at which a two-sided paired t-test at `alpha` has power `power` against
    a true mean difference equal to the mean of `differences` `(n,)` with their standard
    deviation (ddof 1): the power at n seeds is `P(|T| > t_{1 - alpha/2, n - 1})` for T
    noncentral t with n - 1 degrees of freedom and noncentrality `sqrt(n) mean / sd`. None when
    it cannot be estimated (under 2 differences, a mean of 0) or exceeds `MAX_SEEDS`."""
    d = np.asarray(differences, dtype=float)
    if len(d) < 2 or d.mean() == 0:
        return None
    sd = d.std(ddof=1)
    if sd == 0:
        return 2
    effect = abs(d.mean()) / sd
    # The t-test needs a few seeds more than the normal approximation's n: start just under it.
    normal = ((stats.norm.ppf(1 - alpha / 2) + stats.norm.ppf(power)) / effect) ** 2
    if normal > MAX_SEEDS:
        return None
    for n in range(max(2, int(normal) - 1), MAX_SEEDS + 1):
        df = n - 1
        critical = stats.t.ppf(1 - alpha / 2, df)
        nc = effect * np.sqrt(n)
        reached = stats.nct.sf(critical, df, nc) + stats.nct.cdf(-critical, df, nc)
        if reached >= power:
            return n
    return None
