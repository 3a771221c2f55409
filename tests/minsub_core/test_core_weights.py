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


@pytest.mark.parametrize(
    ("w", "alpha", "counts", "eta", "expected", "stored"),
    [
        (  # results/results.db run 5 (minsub/seed=1), iteration 2
            ["0x1.3fc1083f93774p+0", "0x1.838a4432d3c05p-1", "0x1.fcf3ab4e05516p-1"],
            ["0x1.a4c954ffe6901p+1", "0x1.33ffd841193fep+2", "0x1.0000000000000p-1"],
            [3, 2, 4],
            "0x1.279a74590331dp-2",
            ["0x1.773109c26780fp+0", "0x1.bf0312d869d5dp-1", "0x1.529ad9a2c7284p-1"],
            ["0x1.773109c26780fp+0", "0x1.bf0312d869d5dp-1", "0x1.529ad9a2c7283p-1"],
        ),
        (  # run 24 (minsub-s4/seed=0), iteration 3
            ["0x1.65e47740eaaf8p-1", "0x1.9a1b88bf15508p+0", "0x1.65e47740eaaf8p-1"],
            ["0x1.0000000000000p-1", "0x1.1b274715a56eap+1", "0x1.0000000000000p-1"],
            [3, 0, 3],
            "0x1.0000000000000p-2",
            ["0x1.77da73bd71556p-1", "0x1.88258c428eaabp+0", "0x1.77da73bd71556p-1"],
            ["0x1.77da73bd71555p-1", "0x1.88258c428eaabp+0", "0x1.77da73bd71555p-1"],
        ),
    ],
)
def test_the_update_has_the_same_bits_on_every_cpu(
    w: list[str],
    alpha: list[str],
    counts: list[int],
    eta: str,
    expected: list[str],
    stored: list[str],
) -> None:
    """The two w updates of results/results.db whose stored bits (numpy's exp and log on an
    AVX-512 machine) differ from the C library's in the last place: the update gives the C
    library's bits, whatever CPU runs it (ALGORITHM.md section 8)."""
    from minsub_core.weights import _update_weights

    support = np.array([[slot < c for slot in range(4)] for c in counts])
    got = _update_weights(
        np.array([float.fromhex(x) for x in w]),
        np.array([float.fromhex(x) for x in alpha]),
        support,
        float.fromhex(eta),
        3.0,
    )
    assert [x.hex() for x in got.tolist()] == expected
    np.testing.assert_array_max_ulp(got, np.array([float.fromhex(x) for x in stored]), maxulp=1)
