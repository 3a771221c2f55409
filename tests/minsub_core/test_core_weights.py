"""The w update and learning rate (ALGORITHM.md section 4)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from minsub_core import learning_rate, update_weights


def test_learning_rate() -> None:
    assert learning_rate(0.5, 0) == 0.5
    assert learning_rate(0.5, 3) == pytest.approx(0.25)


def test_update_weights_by_hand() -> None:
    learner = np.array([0.0, 0.0])
    demos = np.array([[1.0, -1.0], [1.0, -1.0]])  # d = [[-1, 1], [-1, 1]]
    alpha = np.array([2.0, 1.0])  # feature 0: no SV; feature 1: both
    # h = [0, 1]; eta = ln 2 -> w = [1, 2] -> rescaled to sum 2
    w = update_weights([1.0, 1.0], learner, demos, alpha, eta=math.log(2), w0=[1.0, 1.0])
    np.testing.assert_allclose(w, [2 / 3, 4 / 3])


def test_update_weights_cap_and_w0_sum() -> None:
    learner = np.array([0.0, 0.0])
    demos = np.array([[0.0, 0.0], [0.0, 0.0], [0.0, 0.0], [0.0, 0.0]])
    alpha = np.array([1.0, 0.5])
    # all hinges active; cap 0.5 -> |SV| = 2 per feature; h = [0.5, 0.25]
    w = update_weights([1.0, 3.0], learner, demos, alpha, eta=2.0, w0=[2.0, 2.0], cap=0.5)
    raw = np.array([1.0 * math.exp(1.0), 3.0 * math.exp(0.5)])
    np.testing.assert_allclose(w, raw * 4.0 / raw.sum())


def test_update_weights_no_overflow() -> None:
    w = update_weights([1.0, 1.0], [0.0, 0.0], [[0.0, 0.0]], [100.0, 0.0], eta=1e3, w0=[1, 1])
    assert np.all(np.isfinite(w)) and np.all(w > 0)
    assert w.sum() == pytest.approx(2.0)


@settings(max_examples=60, deadline=None)
@given(
    st.integers(1, 10).flatmap(
        lambda n: st.tuples(
            hnp.arrays(np.float64, (3,), elements=st.floats(-5, 5)),
            hnp.arrays(np.float64, (n, 3), elements=st.floats(-5, 5)),
        )
    ),
    hnp.arrays(np.float64, (3,), elements=st.floats(0, 100)),
    hnp.arrays(np.float64, (3,), elements=st.floats(1e-3, 10)),
    hnp.arrays(np.float64, (3,), elements=st.floats(1e-3, 10)),
    st.floats(0, 5),
    st.floats(0.05, 1.0),
)
def test_w_positive_and_sum_preserved(
    ld: tuple[np.ndarray, np.ndarray],
    alpha: np.ndarray,
    w: np.ndarray,
    w0: np.ndarray,
    eta: float,
    cap: float,
) -> None:
    learner, demos = ld
    out = update_weights(w, learner, demos, alpha, eta=eta, w0=w0, cap=cap)
    assert out.shape == (3,)
    assert np.all(out > 0)
    assert out.sum() == pytest.approx(w0.sum(), rel=1e-12)
