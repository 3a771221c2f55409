"""The rule of ALGORITHM.md 7.2 on scripted episodes: elimination, running to the cap, order,
and gamma counted only where every margin holds at the stated confidence."""

from __future__ import annotations

import numpy as np
import pytest

from minsub_core import dominance
from orchestrator.evidence import (
    Reference,
    SelectionRule,
    confident_dominance,
    contest,
    jackknife_error,
)


def _mean_cost(mean: np.ndarray) -> float:
    return float(mean.sum())


def _lowest(means: np.ndarray, contenders: object) -> int:
    return int(np.argmin(means.sum(axis=1)))


def _episodes(means: list[float], n: int, *, noise: float, seed: int = 0) -> list[np.ndarray]:
    """One model per mean, `(n, 1)` episodes; the noise is shared per seed index (paired)."""
    rng = np.random.default_rng(seed)
    common = rng.normal(0.0, noise, size=(n, 1))
    own = rng.normal(0.0, noise / 4, size=(len(means), n, 1))
    return [mu + common + own[i] for i, mu in enumerate(means)]


RULE = SelectionRule(first=5, round_episodes=5, max_episodes=40, confidence=0.9)


def test_the_looks_are_the_first_episodes_then_every_round_up_to_the_cap() -> None:
    assert RULE.looks() == (5, 10, 15, 20, 25, 30, 35, 40)
    assert SelectionRule(5, 10, 22, 0.9).looks() == (5, 15, 22)
    assert SelectionRule(5, 5, 5, 0.9).looks() == (5,)
    assert not SelectionRule(5, 5, 5, 0.9).sequential and RULE.sequential


@pytest.mark.parametrize(
    "fields", [(0, 5, 5, 0.9), (5, 0, 5, 0.9), (5, 5, 4, 0.9), (5, 5, 10, 1.0), (5, 5, 10, 0.0)]
)
def test_a_rule_that_cannot_work_is_refused(fields: tuple[int, int, int, float]) -> None:
    with pytest.raises(ValueError):
        SelectionRule(*fields)


def test_a_confidently_worse_candidate_leaves_after_one_round() -> None:
    episodes = _episodes([0.0, 5.0, 0.1], 40, noise=0.5)
    result = contest(episodes, statistic=_mean_cost, choose=_lowest, rule=RULE)
    assert result.left_at == {1: 5}
    assert result.used(3)[1] == 5


def test_two_equal_candidates_run_to_the_cap() -> None:
    same = np.random.default_rng(1).normal(size=(40, 2))
    result = contest([same, same.copy()], statistic=_mean_cost, choose=_lowest, rule=RULE)
    assert result.needed is None and result.episodes == 40
    assert result.contenders == (0, 1) and result.leader == 0


def test_missing_episodes_are_asked_for_and_nothing_is_decided_on_them() -> None:
    episodes = _episodes([0.0, 0.05], 40, noise=1.0)
    result = contest([e[:10] for e in episodes], statistic=_mean_cost, choose=_lowest, rule=RULE)
    assert result.needed == 15 and result.episodes == 10 and result.contenders == (0, 1)
    # Episodes stored past the next look (a reused evaluation) change nothing before it.
    longer = contest(
        [episodes[0][:10], episodes[1][:30]], statistic=_mean_cost, choose=_lowest, rule=RULE
    )
    assert longer == result


def test_the_order_episodes_arrive_in_does_not_matter() -> None:
    """Only the values by seed index are read: the models listed in another order (and their
    arrays copied) give the same contest, renamed."""
    episodes = _episodes([0.0, 0.3, 1.5, 0.2], 40, noise=1.0, seed=3)
    forward = contest(episodes, statistic=_mean_cost, choose=_lowest, rule=RULE)
    order = [2, 0, 3, 1]
    backward = contest(
        [episodes[i].copy() for i in order], statistic=_mean_cost, choose=_lowest, rule=RULE
    )
    assert order[backward.leader] == forward.leader
    assert {order[i]: n for i, n in backward.left_at.items()} == forward.left_at
    assert backward.episodes == forward.episodes


def test_the_fixed_rule_is_one_look_on_the_means() -> None:
    fixed = SelectionRule(first=5, round_episodes=5, max_episodes=5, confidence=0.9)
    episodes = _episodes([0.2, 0.0, 9.0], 5, noise=0.1)
    result = contest(episodes, statistic=_mean_cost, choose=_lowest, rule=fixed)
    assert result == contest(episodes, statistic=_mean_cost, choose=_lowest, rule=fixed)
    assert (result.leader, result.needed, result.left_at) == (1, None, {})


def test_the_jackknife_error_of_a_linear_statistic_is_the_paired_t_error() -> None:
    rng = np.random.default_rng(2)
    a, b = rng.normal(size=(12, 3)), rng.normal(size=(12, 3))
    paired = (a - b).sum(axis=1)
    assert jackknife_error(a, b, _mean_cost) == pytest.approx(paired.std(ddof=1) / np.sqrt(12))


def test_gamma_counts_a_row_only_where_every_margin_holds_at_the_confidence() -> None:
    rng = np.random.default_rng(4)
    learner = rng.normal(0.0, 0.1, size=(10, 2))
    clear = Reference(rng.normal(3.0, 0.1, size=(10, 2)))  # beaten by 3 on every feature
    wobble = np.tile([[0.0, 1.0], [0.0, -1.0]], (5, 1))  # mean 0, spread 1 on the second
    close = Reference(np.array([3.0, 0.5]) + wobble)
    assert confident_dominance(learner, [clear], tol=0.0, confidence=0.9) == 1.0
    # close's second margin is positive on the means, not at 90 %.
    assert close.episodes[:, 1].mean() - learner[:, 1].mean() > 0
    assert confident_dominance(learner, [clear, close], tol=0.0, confidence=0.9) == 0.5


def test_it_is_never_above_gamma_on_the_means() -> None:
    """The point estimate of each margin is the margin gamma reads: a bound below it cannot
    count a row that gamma does not."""
    rng = np.random.default_rng(6)
    for _ in range(50):
        learner = rng.normal(0.0, 1.0, size=(int(rng.integers(2, 30)), 3))
        rows = [Reference(rng.normal(0.3, 1.0, size=(5, 3))) for _ in range(4)]
        means = np.stack([r.episodes.mean(axis=0) for r in rows])
        gamma = dominance(learner.mean(axis=0), means, tol=0.01)
        assert confident_dominance(learner, rows, tol=0.01, confidence=0.5) <= gamma


def test_a_margin_without_spread_holds_on_its_value_and_one_episode_proves_nothing() -> None:
    learner = np.zeros((5, 2))
    exact = Reference(np.zeros((5, 2)))
    assert confident_dominance(learner, [exact], tol=0.01, confidence=0.99) == 1.0
    row = Reference(np.array([[1.0, 1.0]]))  # one episode: a row known exactly
    single = np.array([[0.0, 0.0]])
    assert confident_dominance(single, [row], tol=0.0, confidence=0.9) == 1.0  # no spread
    spread = np.array([[0.0, 0.0], [0.5, 0.5]])
    assert confident_dominance(spread, [row], tol=0.0, confidence=0.9) == 0.0  # t(1) is wide
    assert confident_dominance(spread, [row], tol=0.0, confidence=0.5) == 1.0


def test_both_sides_spread_counts() -> None:
    rng = np.random.default_rng(5)
    learner = rng.normal(0.0, 0.1, size=(20, 1))
    narrow = Reference(rng.normal(0.5, 0.1, size=(20, 1)))
    wide = Reference(rng.normal(0.5, 3.0, size=(20, 1)))
    assert confident_dominance(learner, [narrow], tol=0.0, confidence=0.95) == 1.0
    assert confident_dominance(learner, [wide], tol=0.0, confidence=0.95) == 0.0
