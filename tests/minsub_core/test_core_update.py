"""minsub_update and MinSubParams (ALGORITHM.md section 4's order, section 7's metrics)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import minsub_core as mc
from minsub_core import IterationUpdate, MinSubParams, minsub_update

RNG = np.random.default_rng(7)
DEMOS = RNG.normal(size=(40, 3))
REF = RNG.normal(size=(25, 3))
LEARNER = np.array([-0.3, 0.2, 0.0])
ALPHA = np.array([1.0, 0.5, 3.0])
W = np.array([1.0, 2.0, 0.5])
W0 = np.array([1.0, 1.0, 1.0])


def _run(params: MinSubParams, t: int = 3) -> IterationUpdate:
    return minsub_update(
        t=t, learner=LEARNER, demos=DEMOS, alpha=ALPHA, w=W, w0=W0, reference=REF, params=params
    )


def test_params_defaults_and_validation() -> None:
    p = MinSubParams()
    assert (p.lam, p.alpha_min, p.alpha_max, p.eta0, p.sv_cap) == (0.01, 0.5, 100.0, 0.5, 1.0)
    assert (p.alpha_update, p.dominance_tol) == ("exact", 0.01)
    with pytest.raises(dataclasses.FrozenInstanceError):
        p.lam = 1.0  # type: ignore[misc]
    for kwargs, name in [
        ({"lam": -1.0}, "lam"),
        ({"alpha_min": -0.1}, "alpha_min"),
        ({"alpha_min": 5.0, "alpha_max": 1.0}, "alpha_min"),
        ({"eta0": float("nan")}, "eta0"),
        ({"sv_cap": 0.0}, "sv_cap"),
        ({"alpha_update": "adam"}, "alpha_update"),
        ({"dominance_tol": -0.01}, "dominance_tol"),
    ]:
        with pytest.raises(ValueError, match=name):
            MinSubParams(**kwargs)  # type: ignore[arg-type]


@pytest.mark.parametrize("cap", [1.0, 0.3])
def test_exact_update_matches_composition(cap: float) -> None:
    p = MinSubParams(sv_cap=cap)
    u = _run(p)
    eta = mc.learning_rate(0.5, 3)
    assert u.eta == pytest.approx(eta)
    j = u.J
    assert j == pytest.approx(mc.subdominance(LEARNER, DEMOS, ALPHA, lam=0.01))
    np.testing.assert_array_equal(u.support, mc.support_vectors(LEARNER, DEMOS, ALPHA, cap=cap))
    np.testing.assert_allclose(u.hinges, mc.hinge_values(LEARNER, DEMOS, ALPHA))
    np.testing.assert_array_equal(u.sv_counts, u.support.sum(axis=0))
    a_next = mc.exact_alpha(LEARNER, DEMOS, lam=0.01, alpha_max=100.0, alpha_min=0.5)
    np.testing.assert_allclose(u.alpha_next, a_next)
    np.testing.assert_array_equal(
        u.support_next, mc.support_vectors(LEARNER, DEMOS, a_next, cap=cap)
    )
    # w_{t+1} uses alpha_{t+1} and the support vectors under alpha_{t+1}
    w_next = mc.update_weights(W, LEARNER, DEMOS, a_next, eta=eta, w0=W0, cap=cap)
    np.testing.assert_allclose(u.w_next, w_next)
    assert u.gamma == mc.dominance(LEARNER, REF, tol=0.01)
    assert u.gamma_exact == mc.dominance(LEARNER, REF)
    assert u.gamma_strict == mc.strict_dominance(LEARNER, REF)
    np.testing.assert_allclose(u.gamma_k, mc.dominance_per_feature(LEARNER, REF, tol=0.01))
    np.testing.assert_array_equal(u.alpha, ALPHA)


def test_eg_update_matches_composition() -> None:
    p = MinSubParams(alpha_update="eg", sv_cap=0.5, alpha_min=0.1, alpha_max=5.0)
    u = _run(p, t=0)
    a_next = mc.eg_alpha(
        LEARNER, DEMOS, ALPHA, eta=0.5, lam=0.01, alpha_min=0.1, alpha_max=5.0, cap=0.5
    )
    np.testing.assert_allclose(u.alpha_next, a_next)
    w_next = mc.update_weights(W, LEARNER, DEMOS, a_next, eta=0.5, w0=W0, cap=0.5)
    np.testing.assert_allclose(u.w_next, w_next)


def test_update_is_frozen_and_read_only() -> None:
    u = _run(MinSubParams())
    with pytest.raises(dataclasses.FrozenInstanceError):
        u.J = 0.0  # type: ignore[misc]
    with pytest.raises(ValueError):
        u.w_next[0] = 1.0
    assert u.w_next.sum() == pytest.approx(W0.sum())


def test_update_validation() -> None:
    with pytest.raises(ValueError, match="reference"):
        minsub_update(
            t=0,
            learner=LEARNER,
            demos=DEMOS,
            alpha=ALPHA,
            w=W,
            w0=W0,
            reference=REF[:, :2],
            params=MinSubParams(),
        )
    with pytest.raises(ValueError, match=r"^t\b"):
        minsub_update(
            t=-1,
            learner=LEARNER,
            demos=DEMOS,
            alpha=ALPHA,
            w=W,
            w0=W0,
            reference=REF,
            params=MinSubParams(),
        )
    with pytest.raises(ValueError, match="params"):
        minsub_update(
            t=0,
            learner=LEARNER,
            demos=DEMOS,
            alpha=ALPHA,
            w=W,
            w0=W0,
            reference=REF,
            params={"lam": 0.1},  # type: ignore[arg-type]
        )
    with pytest.raises(ValueError, match="alpha"):
        minsub_update(
            t=0,
            learner=LEARNER,
            demos=DEMOS,
            alpha=-ALPHA,
            w=W,
            w0=W0,
            reference=REF,
            params=MinSubParams(),
        )
