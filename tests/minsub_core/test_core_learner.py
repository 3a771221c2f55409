"""Choosing the learner, the best-so-far order, the leaving demonstrator (sections 5, 6)."""

from __future__ import annotations

import numpy as np
import pytest

from minsub_core import best_learner_key, choose_learner, demonstrator_to_remove, is_better


def test_choose_learner_lowest_j_then_lowest_seed() -> None:
    demos = np.array([[1.0, 1.0], [2.0, 0.0]])
    cands = np.array([[3.0, 3.0], [0.0, 0.0], [0.0, 0.0], [5.0, 5.0]])
    assert choose_learner(cands, demos, [1.0, 1.0], lam=0.01, seeds=[0, 9, 4, 1]) == 2
    assert choose_learner(cands, demos, [1.0, 1.0], lam=0.01, seeds=[0, 4, 9, 1]) == 1
    assert choose_learner(cands[:1], demos, [1.0, 1.0], lam=0.0, seeds=[3]) == 0


def test_choose_learner_checks() -> None:
    with pytest.raises(ValueError, match="seeds"):
        choose_learner([[0.0]], [[1.0]], [1.0], lam=0.0, seeds=[1, 2])
    with pytest.raises(ValueError, match="demos"):
        choose_learner([[0.0]], [[1.0, 2.0]], [1.0], lam=0.0, seeds=[1])


def test_best_learner_order() -> None:
    records = [(0.5, 2.0, 0), (0.7, 3.0, 1), (0.7, 1.0, 2), (0.7, 1.0, 3)]
    best = min(records, key=lambda r: best_learner_key(*r))
    assert best == (0.7, 1.0, 2)
    assert is_better((0.1, 9.0, 5), None)
    assert is_better((0.7, 3.0, 1), (0.5, 2.0, 0))
    assert not is_better((0.7, 1.0, 3), (0.7, 1.0, 2))
    assert is_better((0.7, 1.0, 2), (0.7, 1.0, 3))
    assert is_better((0.7, 0.5, 9), (0.7, 1.0, 2))


def test_demonstrator_to_remove() -> None:
    demos = np.array([[1.0, 0.0], [3.0, 0.0], [0.0, 1.0], [5.0, 5.0]])
    assert demonstrator_to_remove(demos, [7, 7, 2, 9], [1.0, 1.0]) == 9
    # owner 7 averages its vectors: mean [2, 0] -> cost 20 under w = [10, 0.1]; owner 9: 50.5
    assert demonstrator_to_remove(demos, [7, 7, 2, 9], [10.0, 0.1]) == 9
    assert demonstrator_to_remove(demos[:3], [7, 7, 2], [10.0, 1.0]) == 7
    # exact tie: lowest owner id
    assert demonstrator_to_remove([[1.0, 0.0], [0.0, 1.0]], [3, 1], [1.0, 1.0]) == 1
    with pytest.raises(ValueError, match="owners"):
        demonstrator_to_remove(demos, [1, 2], [1.0, 1.0])
    with pytest.raises(ValueError, match="w"):
        demonstrator_to_remove(demos, [1, 2, 3, 4], [1.0])
