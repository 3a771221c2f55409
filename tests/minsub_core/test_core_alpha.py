"""The exact and EG alpha updates (ALGORITHM.md section 4)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from minsub_core import eg_alpha, exact_alpha


def objective(a: np.ndarray, d: np.ndarray, lam: float) -> np.ndarray:
    """g(a) of section 4 for a grid ``a`` and one feature's ``d = f* - f_j``."""
    return np.maximum(np.outer(a, d) + 1, 0).mean(axis=1) + 0.5 * lam * a**2


def alpha1(d: list[float], **kw: float) -> float:
    """exact alpha for one feature with learner 0 and demos -d."""
    demos = -np.asarray(d, dtype=float)[:, None]
    return float(exact_alpha([0.0], demos, **kw)[0])


@pytest.mark.parametrize(
    ("d", "lam", "lo", "hi", "expected"),
    [
        ([-1.0], 0.0, 0.0, 100.0, 1.0),  # flat zero for a >= 1: smallest minimiser
        ([-1.0], 0.5, 0.0, 100.0, 1.0),  # kink: slope -1 + a/2 < 0 left of 1
        ([-1.0], 2.0, 0.0, 100.0, 0.5),  # stationary point -1 + 2a = 0
        ([1.0], 0.01, 0.0, 100.0, 0.0),  # learner worse: increasing, floor
        ([1.0], 0.01, 0.5, 100.0, 0.5),
        ([-1.0, -2.0], 0.0, 0.0, 100.0, 1.0),
        ([-1.0, 1.0], 0.0, 0.0, 100.0, 0.0),  # flat on [0, 1]
        ([-1.0, 1.0], 0.0, 0.5, 100.0, 0.5),
        ([-1.0, -1.0, 1.0], 0.0, 0.0, 100.0, 1.0),
        ([-1.0, -1.0, 1.0], 1.0, 0.0, 100.0, 1.0 / 3.0),  # -1/3 + a = 0
        ([-0.01], 0.0, 0.0, 10.0, 10.0),  # clipped at alpha_max
        ([0.0, 0.0], 0.0, 0.0, 10.0, 0.0),  # constant: smallest
        ([0.0, 0.0], 0.3, 0.2, 10.0, 0.2),
    ],
)
def test_exact_alpha_by_hand(
    d: list[float], lam: float, lo: float, hi: float, expected: float
) -> None:
    assert alpha1(d, lam=lam, alpha_min=lo, alpha_max=hi) == pytest.approx(expected)


def test_exact_alpha_per_feature() -> None:
    learner = np.array([0.0, 1.0])
    demos = np.array([[1.0, 0.0], [2.0, 0.0]])  # d0 = [-1, -2], d1 = [1, 1]
    a = exact_alpha(learner, demos, lam=0.0, alpha_max=100.0, alpha_min=0.5)
    np.testing.assert_allclose(a, [1.0, 0.5])
    assert a.shape == (2,)


@st.composite
def one_feature(draw: st.DrawFn) -> np.ndarray:
    n = draw(st.integers(1, 15))
    grid_values = st.integers(-8, 8).map(lambda i: i / 4)  # many ties and exact zeros
    # no |d| in (0, 1e-3): a slope of 1e-132 cannot be seen in float values of g
    floats = st.floats(-5, 5).filter(lambda x: x == 0 or abs(x) > 1e-3)
    return draw(hnp.arrays(np.float64, (n,), elements=st.one_of(grid_values, floats)))


@settings(max_examples=80, deadline=None)
@given(one_feature(), st.sampled_from([0.0, 0.01, 0.3, 2.0]), st.sampled_from([1.0, 5.0, 30.0]))
def test_exact_alpha_never_beaten_by_a_grid(d: np.ndarray, lam: float, hi: float) -> None:
    a = alpha1(list(d), lam=lam, alpha_min=0.0, alpha_max=hi)
    assert 0.0 <= a <= hi
    grid = np.linspace(0.0, hi, 4001)
    best_grid = objective(grid, d, lam).min()
    assert objective(np.array([a]), d, lam)[0] <= best_grid + 1e-12


@settings(max_examples=50, deadline=None)
@given(one_feature(), st.sampled_from([0.0, 0.01]), st.sampled_from([0.1, 0.5, 2.0]))
def test_exact_alpha_with_floor(d: np.ndarray, lam: float, lo: float) -> None:
    hi = 20.0
    a = alpha1(list(d), lam=lam, alpha_min=lo, alpha_max=hi)
    assert lo <= a <= hi
    grid = np.linspace(lo, hi, 4001)
    ga = objective(np.array([a]), d, lam)[0]
    assert ga <= objective(grid, d, lam).min() + 1e-12
    if lam == 0.0 and a > lo:  # smallest minimiser: strictly worse just left of it
        assert objective(np.array([a - 1e-6]), d, lam)[0] > ga


def test_exact_alpha_large_n_matches_brute_force() -> None:
    rng = np.random.default_rng(3)
    demos = rng.normal(size=(2000, 3))
    learner = np.array([-0.5, 0.0, 1.0])
    a = exact_alpha(learner, demos, lam=0.01, alpha_max=100.0, alpha_min=0.0)
    grid = np.linspace(0.0, 10.0, 2001)
    for k in range(3):
        d = learner[k] - demos[:, k]
        assert objective(a[k : k + 1], d, 0.01)[0] <= objective(grid, d, 0.01).min() + 1e-12


def test_eg_alpha_by_hand() -> None:
    # d = [-1, -3]; alpha 0.5 -> hinges [0.5, 0] -> SV = {0}; g = -1/2 + lam * 0.5
    out = eg_alpha([0.0], [[1.0], [3.0]], [0.5], eta=1.0, lam=0.2, alpha_min=0.0, alpha_max=10.0)
    assert out[0] == pytest.approx(0.5 * math.exp(0.4))
    # clipped
    out = eg_alpha([0.0], [[1.0], [3.0]], [0.5], eta=10.0, lam=0.2, alpha_min=0.0, alpha_max=1.0)
    assert out[0] == 1.0
    # learner worse on every demo: g > 0, alpha shrinks to the floor
    out = eg_alpha([5.0], [[1.0], [3.0]], [0.5], eta=10.0, lam=0.0, alpha_min=0.5, alpha_max=1.0)
    assert out[0] == 0.5


def test_eg_alpha_uses_cap() -> None:
    # d = [-0.5, 1, 2] at alpha 1: hinges [0.5, 2, 3], all SV; cap 1/3 keeps only j = 2
    demos = [[0.5], [-1.0], [-2.0]]
    full = eg_alpha([0.0], demos, [1.0], eta=1.0, lam=0.0, alpha_min=0.0, alpha_max=50.0)
    capped = eg_alpha(
        [0.0], demos, [1.0], eta=1.0, lam=0.0, alpha_min=0.0, alpha_max=50.0, cap=1 / 3
    )
    assert full[0] == pytest.approx(math.exp(-2.5 / 3))
    assert capped[0] == pytest.approx(math.exp(-2.0 / 3))
