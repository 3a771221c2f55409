"""Arms compared across run seeds (`orchestrator.across_seeds`), on numbers worked out by hand."""

from __future__ import annotations

import math

import numpy as np
import pytest

from orchestrator.across_seeds import holm, iqm_ci, paired, seeds_needed

# The audit's per-seed return differences of the first campaign, MinSub minus plain PPO.
AUDIT = {0: 56.0, 1: 7.0, 2: -40.0, 3: 63.0, 4: 9.0}


def test_paired_differences_on_the_common_seeds_with_exact_tests() -> None:
    minsub = {s: 100.0 + d for s, d in AUDIT.items()} | {7: 1e9}  # seed 7: MinSub only
    ppo = {s: 100.0 for s in AUDIT} | {9: -1e9}
    out = paired(minsub, ppo)
    assert out["seeds"] == [0, 1, 2, 3, 4]
    assert out["differences"] == pytest.approx([56, 7, -40, 63, 9])
    assert out["mean"] == pytest.approx(19.0)
    # The one negative difference has the middle rank (3 of 5): 5 of the 32 sign patterns have
    # a negative rank sum of 3 or less, two-sided 10 / 32.
    assert out["wilcoxon_p"] == pytest.approx(10 / 32)
    # 4 of 5 positive: 2 (C(5,4) + C(5,5)) / 32.
    assert out["sign_p"] == pytest.approx(12 / 32)
    assert out["min_p"] == pytest.approx(2 / 32)
    low, high = out["ci95"]
    assert low < 0 < 19 < high  # the audit's interval, [-11.4, 50.3], up to its resampling
    assert low == pytest.approx(-11.4, abs=3) and high == pytest.approx(50.3, abs=3)
    assert paired(minsub, ppo)["ci95"] == out["ci95"]  # seeded


def test_paired_without_common_seeds_or_differences() -> None:
    assert paired({0: 1.0}, {1: 1.0})["mean"] is None
    same = paired({0: 2.0, 1: 3.0}, {0: 2.0, 1: 3.0})
    assert same["differences"] == [0.0, 0.0] and same["ci95"] == [0.0, 0.0]
    assert same["wilcoxon_p"] is None and same["sign_p"] is None


def test_holm_steps_down_and_keeps_the_order() -> None:
    adjusted = holm({"a": 0.01, "b": 0.04, "c": 0.03, "none": None})
    # m = 3: 3 x 0.01; 2 x 0.03; max(0.06, 1 x 0.04) keeps the adjusted values monotone.
    assert adjusted == pytest.approx({"a": 0.03, "c": 0.06, "b": 0.06, "none": None})
    assert holm({"x": 0.6, "y": 0.7})["x"] == 1.0  # capped at 1


def test_seeds_needed_matches_the_power_tables() -> None:
    # Differences of mean 0.5 and standard deviation 1 (Cohen's d = 0.5): the textbook paired
    # t-test at alpha 0.05, power 0.8 needs 34 pairs.
    half = 1 / math.sqrt(2)
    assert seeds_needed([0.5 + half, 0.5 - half]) == 34
    # d = 1: 10 pairs; the sign of the mean does not matter.
    assert seeds_needed([-1 - half, -1 + half]) == 10
    assert seeds_needed([1.0, -1.0]) is None  # a mean of 0: no number of seeds
    assert seeds_needed([3.0]) is None


def test_iqm_ci_of_seeds() -> None:
    out = iqm_ci([1.0, 2.0, 3.0, 4.0, 50.0])
    assert out["iqm"] == pytest.approx(3.0) and out["n"] == 5
    assert out["ci95"][0] < 3.0 < out["ci95"][1] < 50.0
    assert iqm_ci(np.full(3, 7.0).tolist())["ci95"] == [7.0, 7.0]
