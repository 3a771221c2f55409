"""Deciding on enough evidence (ALGORITHM.md section 7.2): pure functions of stored episodes.

A decision compares models on paired selection episodes: row m of every model's `(n, K)`
array is its episode on selection seed index m. `contest` replays the rounds a `SelectionRule`
prescribes on what is stored and says either which model leads once the contest is decided, or
how many episodes the models still in contention need before the next look; `confident_dominance`
is gamma counted only where every margin holds at the rule's confidence, against R's rows as
gamma has them (so it is never above gamma). Neither reads the
order in which episodes were stored, nor anything but their values: a run resumed in the middle
of a round replays the same contest. docs/DESIGN-NOTES.md ("Deciding on enough evidence") gives
the statistics and what the simulation measured of them.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from functools import cache

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class SelectionRule:
    """How many selection episodes a decision may spend (config table `[selection]`).

    Looks happen after `first` episodes (M, what every training job evaluates), then after
    every `round_episodes` more, up to `max_episodes`. `max_episodes == first` is the fixed rule:
    one look, on the means (section 7.1).
    """

    first: int
    round_episodes: int
    max_episodes: int
    confidence: float

    def __post_init__(self) -> None:
        if self.first < 1 or self.round_episodes < 1:
            raise ValueError("first and round_episodes must be >= 1")
        if self.max_episodes < self.first:
            raise ValueError(f"max_episodes ({self.max_episodes}) < first ({self.first})")
        if not 0.0 < self.confidence < 1.0:
            raise ValueError(f"confidence must be in (0, 1), got {self.confidence}")

    @property
    def sequential(self) -> bool:
        """More than one look: decisions test their margins instead of reading means alone."""
        return self.max_episodes > self.first

    def looks(self) -> tuple[int, ...]:
        """The episode counts at which the rule looks: M, M + r, ..., `max_episodes`."""
        counts = list(range(self.first, self.max_episodes, self.round_episodes))
        return (*counts, self.max_episodes)

    def test_error(self, comparisons: int) -> float:
        """The error allowed to one test: 1 - confidence shared (Bonferroni) among every look
        and `comparisons` tests per look, so that all of them together keep the truly best with
        probability >= confidence (when each test holds its level)."""
        return (1.0 - self.confidence) / (len(self.looks()) * max(comparisons, 1))


@cache
def _t_quantile(probability: float, df: int) -> float:
    from scipy.stats import t  # loaded only by a run that tests margins

    return float(t.ppf(probability, df))


def jackknife_error(
    first: FloatArray, second: FloatArray, statistic: Callable[[FloatArray], float]
) -> float:
    """The jackknife standard error of `statistic(mean(first)) - statistic(mean(second))` over
    the paired rows `(n, K)` of both (leave row m out of both, n >= 2). For a linear statistic it
    is the paired t-test's standard error exactly; J of section 4 is piecewise linear."""
    n = len(first)
    sum_first, sum_second = first.sum(axis=0), second.sum(axis=0)
    left_out = np.array(
        [
            statistic((sum_first - first[m]) / (n - 1))
            - statistic((sum_second - second[m]) / (n - 1))
            for m in range(n)
        ]
    )
    return float(np.sqrt((n - 1) / n * np.sum((left_out - left_out.mean()) ** 2)))


def confidently_worse(
    model: FloatArray,
    leader: FloatArray,
    statistic: Callable[[FloatArray], float],
    *,
    error: float,
) -> bool:
    """Whether `model` is worse than `leader` at level 1 - `error`, on their paired rows
    `(n, K)`: `statistic(mean(model)) - statistic(mean(leader))` (lower is better) exceeds zero
    by the one-sided Student t quantile of `error` (n - 1 degrees of freedom) times its jackknife
    standard error (`jackknife_error`). Never with n < 2: one episode has no spread to test."""
    n = len(model)
    if n < 2:
        return False
    gap = statistic(model.mean(axis=0)) - statistic(leader.mean(axis=0))
    return gap > _t_quantile(1.0 - error, n - 1) * jackknife_error(model, leader, statistic)


@dataclass(frozen=True)
class Contest:
    """Where a contest among models stands after replaying its rounds on the stored episodes."""

    leader: int
    """the index (into the models compared) of the leader at the last look made; the winner
    when `needed` is None"""
    contenders: tuple[int, ...]
    """the models still in contention, leader included, in index order"""
    episodes: int
    """the episodes each contender was compared on at the last look"""
    needed: int | None
    """the episodes every contender must have for the next look; None: decided"""
    left_at: dict[int, int] = field(default_factory=dict)
    """model index -> the episode count at whose look it left, confidently worse"""

    def used(self, models: int) -> tuple[int, ...]:
        """The episodes each of `models` models was compared on (its last look)."""
        return tuple(self.left_at.get(i, self.episodes) for i in range(models))


def contest(
    episodes: Sequence[FloatArray],
    *,
    statistic: Callable[[FloatArray], float],
    choose: Callable[[FloatArray, Sequence[int]], int],
    rule: SelectionRule,
) -> Contest:
    """Successive elimination among models on paired episodes (ALGORITHM.md 7.2).

    At each look n of `rule.looks()` that every contender has the episodes for, the leader is
    `choose(means, contenders)` (an index into `contenders`; `means` `(C, K)` over rows
    `[0, n)`), and a contender leaves when it is `confidently_worse` than the leader at the
    error `rule.test_error` (a Bonferroni share for each rival at each look). It is decided when
    one contender is left or the last look is made; otherwise the contenders need the next
    look's episodes.

    Args:
        episodes: per model, its normalised selection episodes `(n_i, K)` by seed index, every
            n_i >= `rule.first`.
    """
    if not episodes or any(len(e) < rule.first for e in episodes):
        raise ValueError(f"every model needs at least {rule.first} selection episodes")
    contenders = list(range(len(episodes)))
    left_at: dict[int, int] = {}
    looks = rule.looks()
    error = rule.test_error(len(episodes) - 1)
    leader = contenders[0]
    for look, n in enumerate(looks):
        if any(len(episodes[i]) < n for i in contenders):
            return Contest(leader, tuple(contenders), looks[look - 1], n, left_at)
        means = np.stack([episodes[i][:n].mean(axis=0) for i in contenders])
        leader = contenders[choose(means, contenders)]
        if n == looks[-1]:
            return Contest(leader, tuple(contenders), n, None, left_at)
        for i in [c for c in contenders if c != leader]:
            if confidently_worse(episodes[i][:n], episodes[leader][:n], statistic, error=error):
                contenders.remove(i)
                left_at[i] = n
        if len(contenders) == 1:
            return Contest(leader, (leader,), n, None, left_at)
    raise AssertionError("the last look always decides")  # pragma: no cover


@dataclass(frozen=True)
class Evidence:
    """What an iteration's decisions stand on (ALGORITHM.md 7.2): its learner contest, the
    episodes its chosen learner is judged on, and what is still missing."""

    contest: Contest
    judged: int
    """the chosen learner's episodes that its gamma, its f* and the best-so-far comparison read"""
    needed: dict[int, tuple[int, int]] = field(default_factory=dict)
    """model id -> (episodes it has, episodes it needs) before the iteration can be decided;
    empty: decided"""


@dataclass(frozen=True)
class Reference:
    """One demonstration row of R for `confident_dominance`."""

    episodes: FloatArray
    """`(m, K)`: the episodes whose mean is the row (`models` mode: a member's, as R's matrix
    has them), or one episode `(1, K)` (`trajectories` mode: the row is that episode, known
    exactly)"""


def margin_lower_bounds(
    learner: FloatArray, reference: Reference, *, tol: float, error: float
) -> FloatArray:
    """One-sided lower confidence bounds `(K,)`, each at level 1 - `error`, of the margins
    `mean(r_k) - mean(f*_k) + tol` of section 7 (the row's mean and the learner's, whatever
    their counts: the point estimate is the margin gamma reads), from both sides' variances
    (Welch's standard error) with the smaller side's n - 1 degrees of freedom (a side of one
    episode adds no variance and no degrees of freedom). With none, a margin with any spread is
    unbounded below; a margin without spread holds on its value."""
    rows = reference.episodes
    centre = rows.mean(axis=0) - learner.mean(axis=0) + tol
    variance = np.zeros(len(centre))
    sizes = []
    for side in (rows, learner):
        if len(side) > 1:
            variance = variance + side.var(axis=0, ddof=1) / len(side)
            sizes.append(len(side))
    spread = np.sqrt(variance)
    if not sizes:
        return centre
    bound = centre - _t_quantile(1.0 - error, min(sizes) - 1) * spread
    return np.where(spread == 0, centre, bound)


def confident_dominance(
    learner: FloatArray, reference: Sequence[Reference], *, tol: float, confidence: float
) -> float:
    """gamma at `confidence` (ALGORITHM.md 7.2): the fraction of R's rows on which every margin's
    lower bound is positive, each margin tested at `(1 - confidence) / (N K)` (Bonferroni), so
    that 1 means: every margin holds at once with probability >= `confidence`.

    Args:
        learner: the learner's normalised selection episodes `(n, K)`.
        reference: R's rows.
    """
    if not reference:
        raise ValueError("R is empty")
    error = (1.0 - confidence) / (len(reference) * learner.shape[1])
    held = [
        bool(np.all(margin_lower_bounds(learner, r, tol=tol, error=error) > 0)) for r in reference
    ]
    return float(np.mean(held))
