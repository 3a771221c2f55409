"""Best-so-far under sequential selection as a contest (ALGORITHM.md 7.2), on crafted inputs to
the pure decisions: the chosen learner of iteration t against the incumbent, on paired seeds,
with rounds for both until their comparison is confident or the last look."""

from __future__ import annotations

import numpy as np
import pytest

from db.values import Member
from minsub_core import MinSubParams, subdominance
from orchestrator.decisions import (
    BestSoFar,
    Candidate,
    UpdateInputs,
    gather_evidence,
    plan_update,
)
from orchestrator.evidence import Reference, confident_dominance
from tests.support import tiny_config

M, ROUND, CAP = 5, 5, 20
R = {1: (1.0, 0.2), 2: (0.5, 1.0)}
"""R's two members (model ids) by their mean normalised features: lower is better"""
CHALLENGER = (0.30, 0.50)
"""beats member 2 on both features, loses to member 1 on the second: gamma 0.5"""
CONFIG = tiny_config(
    eval_episodes=M,
    selection={"round_episodes": ROUND, "max_episodes": CAP, "confidence": 0.9},
)
PARAMS = MinSubParams(lam=0.01)


def episodes(mean: tuple[float, float], n: int, noise: float, seed: int) -> np.ndarray:
    """`(n, 2)` episodes around `mean`, the row of seed index m the same whatever n is."""
    rng = np.random.default_rng(seed)
    return np.asarray(mean) + rng.normal(0.0, noise, size=(CAP, 2))[:n]


def inputs(challenger: np.ndarray, incumbent: np.ndarray) -> UpdateInputs:
    """Iteration 1 with one candidate (its learner contest is decided at M), R = D = `R`."""
    members = tuple(Member(model_id, rank) for rank, model_id in enumerate(R))
    return UpdateInputs(
        t=1,
        features=("a", "b"),
        weights=np.ones(2),
        alphas=np.ones(2),
        candidates=(Candidate(0, 11, 50, challenger, float(-challenger.sum())),),
        members=members,
        reference=members,
        member_features={m: episodes(R[m], M, 0.01, m) for m in R},
        incumbent=BestSoFar(0, 40, 0.5, 1.0),
        incumbent_episodes=incumbent,
        recent_gammas=(),
    )


def confident_gamma(rows: np.ndarray) -> float:
    reference = [Reference(episodes(R[m], M, 0.01, m)) for m in R]
    return confident_dominance(rows, reference, tol=PARAMS.dominance_tol, confidence=0.9)


def test_a_confidently_better_incumbent_is_kept_without_a_round() -> None:
    ours = episodes(CHALLENGER, M, 0.02, seed=7)
    theirs = episodes((0.10, 0.35), M, 0.02, seed=8)
    # The scenario: the same gamma at the confidence, the incumbent far lower in J.
    assert confident_gamma(ours) == confident_gamma(theirs) == 0.5
    demos = np.stack([np.asarray(R[m]) for m in R])
    assert subdominance(theirs.mean(0), demos, np.ones(2), lam=0.01) < subdominance(
        ours.mean(0), demos, np.ones(2), lam=0.01
    )
    update_inputs = inputs(ours, theirs)
    evidence = gather_evidence(update_inputs, CONFIG, PARAMS)
    assert (evidence.needed, evidence.judged) == ({}, M)
    plan = plan_update(update_inputs, CONFIG, PARAMS, evidence)
    assert plan.best.model_id == 40 and plan.best.iteration == 0


def test_two_alike_get_rounds_together_up_to_the_last_look() -> None:
    ours = episodes(CHALLENGER, CAP, 0.05, seed=7)
    theirs = episodes(CHALLENGER, CAP, 0.05, seed=8)
    for n in (M, M + ROUND, CAP - ROUND):
        evidence = gather_evidence(inputs(ours[:n], theirs[:n]), CONFIG, PARAMS)
        assert evidence.needed == {50: (n, n + ROUND), 40: (n, n + ROUND)}
        assert evidence.judged == n
    # The incumbent may already hold more (its own iteration's rounds): only the lacking one
    # is asked for, and at the last look the comparison is decided on the means.
    evidence = gather_evidence(inputs(ours[:M], theirs), CONFIG, PARAMS)
    assert evidence.needed == {50: (M, M + ROUND)}
    evidence = gather_evidence(inputs(ours, theirs), CONFIG, PARAMS)
    assert (evidence.needed, evidence.judged) == ({}, CAP)


def test_a_confident_gamma_apart_decides_at_once() -> None:
    ours = episodes(CHALLENGER, M, 0.02, seed=7)
    theirs = episodes((0.30, 0.10), M, 0.02, seed=8)  # beats both members: gamma 1
    assert confident_gamma(theirs) == 1.0 and confident_gamma(ours) == 0.5
    update_inputs = inputs(ours, theirs)
    evidence = gather_evidence(update_inputs, CONFIG, PARAMS)
    assert (evidence.needed, evidence.judged) == ({}, M)
    assert plan_update(update_inputs, CONFIG, PARAMS, evidence).best.model_id == 40


@pytest.mark.parametrize("looks", [1, 3])
def test_the_decision_reads_the_prefix_it_was_made_on(looks: int) -> None:
    """Episodes past the look that decided do not change it: a resumed run that stored more
    (a round in flight when it was killed) decides as the uninterrupted one."""
    ours = episodes(CHALLENGER, CAP, 0.05, seed=7)
    theirs = episodes(CHALLENGER, CAP, 0.05, seed=8)
    n = M + (looks - 1) * ROUND
    at_n = gather_evidence(inputs(ours[:n], theirs[:n]), CONFIG, PARAMS)
    more = gather_evidence(inputs(ours[: n + 2], theirs[: n + 4]), CONFIG, PARAMS)
    assert at_n.judged == more.judged == n
    assert {m: need for m, (_, need) in at_n.needed.items()} == {
        m: need for m, (_, need) in more.needed.items()
    }
