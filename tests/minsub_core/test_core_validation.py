"""Bad shapes, NaN and negative alpha raise ValueError naming the argument."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import pytest

import minsub_core as mc

L = np.array([0.0, 1.0])
D = np.array([[1.0, 1.0], [0.0, 2.0], [3.0, 0.5]])
A = np.array([1.0, 2.0])
NAN_D = D.copy()
NAN_D[1, 0] = np.nan


def _j(**kw: Any) -> Any:
    args = {"learner": L, "demos": D, "alpha": A} | kw
    return mc.subdominance(args["learner"], args["demos"], args["alpha"], lam=kw.get("lam", 0.0))


CASES: list[tuple[Callable[[], Any], str]] = [
    (lambda: mc.subdominance(L[:1], D, A), "demos"),
    (lambda: mc.subdominance(np.ones((2, 2)), D, A), "learner"),
    (lambda: mc.subdominance(L, D[0], A), "demos"),
    (lambda: mc.subdominance(L, np.zeros((0, 2)), A), "demos"),
    (lambda: mc.subdominance(L, NAN_D, A), "demos"),
    (lambda: mc.subdominance([np.nan, 0.0], D, A), "learner"),
    (lambda: mc.subdominance(L, D, [1.0, -1.0]), "alpha"),
    (lambda: mc.subdominance(L, D, [1.0, np.nan]), "alpha"),
    (lambda: mc.subdominance(L, D, [1.0]), "alpha"),
    (lambda: mc.subdominance(L, D, A, lam=-1.0), "lam"),
    (lambda: mc.subdominance(L, [["a", "b"]], A), "demos"),
    (lambda: mc.hinge_values(L, D, [-1.0, 0.0]), "alpha"),
    (lambda: mc.support_vectors(L, D, A, cap=0.0), "cap"),
    (lambda: mc.support_vectors(L, D, A, cap=1.5), "cap"),
    (lambda: mc.support_vectors(L, D, [0.0, -2.0]), "alpha"),
    (lambda: mc.exact_alpha(L, D, lam=0.0, alpha_max=1.0, alpha_min=2.0), "alpha_min"),
    (lambda: mc.exact_alpha(L, D, lam=0.0, alpha_max=-1.0), "alpha_max"),
    (lambda: mc.exact_alpha(L, D, lam=np.nan, alpha_max=1.0), "lam"),
    (lambda: mc.exact_alpha(L, NAN_D, lam=0.0, alpha_max=1.0), "demos"),
    (
        lambda: mc.eg_alpha(L, D, [-1.0, 1.0], eta=1.0, lam=0.0, alpha_min=0.0, alpha_max=1.0),
        "alpha",
    ),
    (lambda: mc.eg_alpha(L, D, A, eta=-1.0, lam=0.0, alpha_min=0.0, alpha_max=1.0), "eta"),
    (lambda: mc.update_weights([1.0, 0.0], L, D, A, eta=1.0, w0=[1.0, 1.0]), "w"),
    (lambda: mc.update_weights([1.0, 1.0], L, D, A, eta=1.0, w0=[1.0]), "w0"),
    (lambda: mc.update_weights([1.0, 1.0], L, D, [np.nan, 1.0], eta=1.0, w0=[1, 1]), "alpha"),
    (lambda: mc.learning_rate(0.5, -1), "t"),
    (lambda: mc.learning_rate(0.5, 1.5), "t"),  # type: ignore[arg-type]
    (lambda: mc.dominance(L, D, tol=-0.1), "tol"),
    (lambda: mc.dominance(L, NAN_D), "demos"),
    (lambda: mc.dominance_per_feature([1.0], D), "demos"),
    (lambda: mc.strict_dominance(L, D[:, :1]), "demos"),
    (lambda: mc.interquartile_mean([]), "x"),
    (lambda: mc.interquartile_mean([1.0, np.nan]), "x"),
    (lambda: mc.feature_scales(D[0]), "demos"),
    (lambda: mc.feature_scales(NAN_D), "demos"),
    (lambda: mc.feature_scales(D, atol=-1.0), "atol"),
    (lambda: mc.choose_learner(np.ones((2, 2)), D, [-1.0, 1.0], lam=0.0, seeds=[0, 1]), "alpha"),
    (lambda: mc.choose_learner(np.ones(2), D, A, lam=0.0, seeds=[0]), "candidates"),
    (lambda: mc.demonstrator_to_remove(D, [0.5, 1, 2], [1.0, 1.0]), "owners"),
    (lambda: mc.best_learner_key(1.5, 0.0, 0), "gamma"),
]


@pytest.mark.parametrize(("call", "name"), CASES)
def test_value_error_names_the_argument(call: Callable[[], Any], name: str) -> None:
    with pytest.raises(ValueError, match=rf"^{name}\b"):
        call()
