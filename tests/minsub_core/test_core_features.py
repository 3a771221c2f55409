"""Length-fair features and scales (ALGORITHM.md section 1)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from minsub_core import episode_features, feature_scales

COSTS = np.array([[10.0, 2.0, 100.0], [10.0, 2.0, 0.0], [10.0, 2.0, 100.0]])
RATE = np.array([False, True, False])  # progress, torque, fall


def test_padding_by_hand() -> None:
    out = episode_features(COSTS, [50, 50, 100], [True, False, True], 100, RATE)
    # failed at T=50 < H=100: torque doubled; success: unchanged; failed at T = H: unchanged
    np.testing.assert_allclose(out, [[10, 4, 100], [10, 2, 0], [10, 2, 100]])
    assert out is not COSTS
    np.testing.assert_allclose(COSTS[0], [10, 2, 100])  # input untouched


def test_padding_off_and_per_episode_horizon() -> None:
    raw = episode_features(COSTS, [50, 50, 100], [True, False, True], 100, RATE, pad=False)
    np.testing.assert_allclose(raw, COSTS)
    assert raw.dtype == np.float64
    out = episode_features(COSTS, [50, 50, 100], [True, True, True], [200, 50, 400], RATE)
    np.testing.assert_allclose(out, [[10, 8, 100], [10, 2, 0], [10, 8, 100]])


def test_padding_accepts_int_flags_and_empty() -> None:
    out = episode_features(COSTS[:1], [25], np.array([1]), 100, np.array([0, 1, 0]))
    np.testing.assert_allclose(out, [[10, 8, 100]])
    empty = episode_features(np.zeros((0, 3)), np.zeros(0, dtype=int), np.zeros(0, bool), 10, RATE)
    assert empty.shape == (0, 3)


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"lengths": [0, 50, 100]}, "lengths"),
        ({"lengths": [50, 50, 101]}, "lengths"),
        ({"lengths": [50, 50]}, "lengths"),
        ({"failed": [True, False]}, "failed"),
        ({"failed": [0.5, 0.0, 1.0]}, "failed"),
        ({"horizon": 0}, "horizon"),
        ({"horizon": 2.5}, "horizon"),
        ({"rate": [True, False]}, "rate"),
        ({"costs": COSTS[:, :2]}, "rate"),
        ({"costs": np.array([[np.nan, 0, 0]] * 3)}, "costs"),
    ],
)
def test_features_bad_input(kwargs: dict[str, object], name: str) -> None:
    args: dict[str, object] = {
        "costs": COSTS,
        "lengths": [50, 50, 100],
        "failed": [True, False, True],
        "horizon": 100,
        "rate": RATE,
    }
    args.update(kwargs)
    with pytest.raises(ValueError, match=name):
        episode_features(**args)  # type: ignore[arg-type]


@settings(max_examples=40, deadline=None)
@given(
    st.integers(1, 8).flatmap(
        lambda e: st.tuples(
            hnp.arrays(np.float64, (e, 3), elements=st.floats(0, 100)),
            hnp.arrays(np.int64, (e,), elements=st.integers(1, 50)),
            hnp.arrays(np.bool_, (e,)),
        )
    ),
    hnp.arrays(np.bool_, (3,)),
)
def test_padding_touches_only_failed_rate_cells(
    ep: tuple[np.ndarray, np.ndarray, np.ndarray], rate: np.ndarray
) -> None:
    costs, lengths, failed = ep
    out = episode_features(costs, lengths, failed, 50, rate)
    touched = np.outer(failed & (lengths < 50), rate)
    np.testing.assert_array_equal(out[~touched], costs[~touched])
    assert np.all(out[touched] >= costs[touched])


def test_feature_scales() -> None:
    np.testing.assert_allclose(feature_scales([[0.0, 0.0], [2.0, 4.0]]), [1.0, 2.0])
    # constant columns (nobody fell; a saturated big cost) -> 1
    demos = np.array([[1.0, 361.0, 0.0], [3.0, 361.0, 0.0]])
    np.testing.assert_allclose(feature_scales(demos), [1.0, 1.0, 1.0])
    np.testing.assert_allclose(feature_scales([[5.0, 2.0]]), [1.0, 1.0])
    demos = np.array([[0.0, 1e-12], [0.0, -1e-12]])
    np.testing.assert_allclose(feature_scales(demos), [1.0, 1.0])
    np.testing.assert_allclose(feature_scales(demos, atol=0.0), [1.0, 1e-12])
