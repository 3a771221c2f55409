"""minsub_core's exp and log: numpy's answers, through the C library on every CPU."""

from __future__ import annotations

import math

import numpy as np
import pytest

from minsub_core import _libm


@pytest.mark.parametrize("shape", [(0,), (3,), (2, 3)])
def test_exp_and_log_keep_the_shape_and_give_the_c_library_s_bits(shape: tuple[int, ...]) -> None:
    x = np.random.default_rng(0).uniform(0.01, 20.0, size=shape)
    for ours, theirs in ((_libm.exp, math.exp), (_libm.log, math.log)):
        got = ours(x)
        assert got.shape == shape and got.dtype == np.float64
        assert got.tolist() == np.array([theirs(t) for t in x.ravel()]).reshape(shape).tolist()


def test_the_edges_are_numpy_s_without_an_exception() -> None:
    assert _libm.exp(np.array([1000.0, -1000.0, -math.inf])).tolist() == [math.inf, 0.0, 0.0]
    got = _libm.log(np.array([0.0, -1.0, math.inf, math.nan]))
    assert got[0] == -math.inf and math.isnan(got[1]) and got[2] == math.inf and math.isnan(got[3])
    assert math.isnan(_libm.exp(np.array([math.nan]))[0])
