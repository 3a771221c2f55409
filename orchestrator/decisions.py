"""Every decision of a run, as pure functions of stored values: no database, no Ray.

The coordinator reads the inputs from the database, calls these, and writes what they return
(`orchestrator.recording`). A test can call them with crafted feature vectors:

- `plan_pool(...)`: after the novices are evaluated, the scales s_k, R's join events, w_0,
  alpha_0 and iteration 0's parent (ALGORITHM.md sections 1, 5 and 6);
- `plan_update(inputs)`: after iteration t's candidates are evaluated, the chosen learner, the
  MinSub update, the support sets, the pool's changes, best-so-far, the stop rule and the next
  iteration (sections 4 to 7).

Arrays are normalised features: a model's episodes `(M, K)`, D `(N, K)`, vectors `(K,)`.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from db.states import PoolEventKind
from db.values import Member
from minsub_core import (
    IterationUpdate,
    MinSubParams,
    choose_learner,
    demonstrator_to_remove,
    dominance,
    dominance_per_feature,
    feature_scales,
    interquartile_mean,
    is_better,
    minsub_update,
    strict_dominance,
    subdominance,
)
from orchestrator.config import ExperimentConfig

FloatArray = NDArray[np.float64]


def by_feature(names: Sequence[str], vector: FloatArray) -> dict[str, float]:
    """A `(K,)` vector as {feature: value} (how the database keeps per-feature values)."""
    return {name: float(x) for name, x in zip(names, vector, strict=True)}


def demonstration_matrix(
    per_model: Mapping[int, FloatArray], members: Sequence[Member], *, mode: str
) -> tuple[FloatArray, NDArray[np.int64], NDArray[np.int64]]:
    """D (or R) in member order (ALGORITHM.md section 3).

    `models`: one row per model, the mean of its episodes; `trajectories`: one row per episode.
    Returns the matrix `(N, K)`, each row's owner as its member rank `(N,)` (what the member is,
    never a row id: it breaks ties) and each row's seed index `(N,)` (-1 in models mode).
    """
    blocks, owners, seed_index = [], [], []
    for member in sorted(members, key=lambda m: m.member_rank):
        episodes = per_model[member.model_id]
        if mode == "models":
            blocks.append(episodes.mean(axis=0, keepdims=True))
            owners.append(np.array([member.member_rank]))
            seed_index.append(np.array([-1]))
        else:
            blocks.append(episodes)
            owners.append(np.full(len(episodes), member.member_rank))
            seed_index.append(np.arange(len(episodes)))
    return (
        np.concatenate(blocks),
        np.concatenate(owners).astype(np.int64),
        np.concatenate(seed_index).astype(np.int64),
    )


@dataclass(frozen=True)
class Dominance:
    """gamma, gamma_exact, gamma_strict and gamma_k of one vector against R (section 7)."""

    gamma: float
    exact: float
    strict: float
    per_feature: FloatArray

    @classmethod
    def of(cls, learner: FloatArray, reference: FloatArray, *, tol: float) -> Dominance:
        """`learner` `(K,)` against the rows of `reference` `(N, K)`."""
        return cls(
            gamma=float(dominance(learner, reference, tol=tol)),
            exact=float(dominance(learner, reference, tol=0.0)),
            strict=float(strict_dominance(learner, reference)),
            per_feature=dominance_per_feature(learner, reference, tol=tol),
        )


@dataclass(frozen=True)
class PoolChange:
    """A model joins or leaves the working set D, and why (a `pool_events` row)."""

    member: Member
    event: PoolEventKind
    reason: str


@dataclass(frozen=True)
class NextIteration:
    """What iteration t + 1 starts from."""

    index: int
    weights: dict[str, float]
    alphas: dict[str, float]
    parent_model_id: int | None


@dataclass(frozen=True)
class PoolPlan:
    scales: tuple[float, ...]
    joins: tuple[PoolChange, ...]
    first_iteration: NextIteration


def plan_pool(
    config: ExperimentConfig,
    *,
    features: Sequence[str],
    members: Sequence[Member],
    raw: Mapping[int, FloatArray],
) -> PoolPlan:
    """The scales from R, R's join events and iteration 0 (sections 1, 5 and 6).

    Args:
        members: R, one member per novice and per demonstrator (rank = pool slot: novices,
            then demonstrators, in config order); only novices and `sb3` demonstrators can be
            iteration 0's parent under `initial_learner = "best_pool"`.
        raw: per member model, its unscaled episode features `(M, K)`.
    """
    raw_demos, _, _ = demonstration_matrix(raw, members, mode=config.demonstrations)
    scales = tuple(float(s) for s in feature_scales(raw_demos))
    names, kinds = config.pool.member_names(), config.pool.member_kinds()
    joins = tuple(
        PoolChange(m, PoolEventKind.JOIN, _join_reason(names[m.member_rank], kinds[m.member_rank]))
        for m in members
    )
    w0 = config.minsub.initial_weights(features)
    parent = None
    if config.warm_start and config.initial_learner == "best_pool":
        w = np.array([w0[f] for f in features])
        normalised = {m: x / np.asarray(scales) for m, x in raw.items()}
        policies = config.pool.policy_ranks()  # a demonstrator without a policy cannot be one
        best = min(
            (m for m in members if m.member_rank in policies),
            key=lambda m: (float(w @ normalised[m.model_id].mean(axis=0)), m.member_rank),
        )
        parent = best.model_id
    alpha0 = config.minsub.initial_alpha()
    first = NextIteration(0, w0, {f: alpha0 for f in features}, parent)
    return PoolPlan(scales, joins, first)


def _join_reason(name: str, kind: str) -> str:
    """Why a member of R joined D: `initial pool: novice 'x'` or `... demonstrator 'x' (kind)`."""
    if kind == "novice":
        return f"initial pool: novice {name!r}"
    return f"initial pool: demonstrator {name!r} ({kind})"


@dataclass(frozen=True)
class Candidate:
    """A done candidate of iteration t."""

    slot: int
    seed: int
    model_id: int
    episodes: FloatArray
    """its normalised features per selection episode, `(M, K)`"""
    return_mean: float


@dataclass(frozen=True)
class BestSoFar:
    """The incumbent best learner (section 5): compared by (gamma, J, iteration)."""

    iteration: int
    model_id: int
    gamma: float
    J: float


@dataclass(frozen=True)
class UpdateInputs:
    """What iteration t's update reads, all of it stored before the update."""

    t: int
    features: tuple[str, ...]
    weights: FloatArray
    """w_t `(K,)`"""
    alphas: FloatArray
    """alpha_t `(K,)`"""
    candidates: tuple[Candidate, ...]
    """the done candidates, in slot order"""
    members: tuple[Member, ...]
    """D before the update, in member order"""
    reference: tuple[Member, ...]
    """R, the initial pool"""
    member_features: Mapping[int, FloatArray]
    """per model of D and R, its normalised episode features `(M, K)`"""
    incumbent: BestSoFar | None
    """best-so-far after iteration t - 1 (None at t = 0)"""
    recent_gammas: tuple[float | None, ...]
    """gamma of iterations t - patience + 1 .. t - 1 (those that exist)"""


@dataclass(frozen=True)
class UpdatePlan:
    """What the update of iteration t writes (one transaction, `recording.record_update`)."""

    t: int
    features: tuple[str, ...]
    chosen: Candidate
    learner: FloatArray
    """f*: the chosen candidate's mean features, or the mixture of all (`combine = mean`)"""
    update: IterationUpdate
    """driven by `learner` (the mixture under `combine = mean`)"""
    chosen_J: float
    """J of the chosen model's own features at alpha_t"""
    chosen_dominance: Dominance
    """the chosen model's own gammas against R: what is reported, scored and stopped on"""
    returns: FloatArray
    """every done candidate's mean return `(S,)`"""
    return_iqm: float
    support_sets: tuple[SupportSet, ...]
    pool_changes: tuple[PoolChange, ...]
    best: BestSoFar
    stop: bool
    next_iteration: NextIteration | None

    def by_feature(self, vector: FloatArray) -> dict[str, float]:
        return by_feature(self.features, vector)


@dataclass(frozen=True)
class SupportSet:
    """The support vectors of one feature at alpha_t, as parallel lists (a `support_sets` row)."""

    feature: str
    demonstrations: list[int]
    model_ids: list[int]
    seed_indices: list[int | None]
    hinges: list[float]


def plan_update(inputs: UpdateInputs, config: ExperimentConfig, params: MinSubParams) -> UpdatePlan:
    """Section 5, steps 3 to 6, augmentation (section 6), best-so-far and the stop rule."""
    t, names = inputs.t, inputs.features
    mode = config.demonstrations
    demos, owners, seed_index = demonstration_matrix(
        inputs.member_features, inputs.members, mode=mode
    )
    reference, _, _ = demonstration_matrix(inputs.member_features, inputs.reference, mode=mode)
    candidates = np.stack([c.episodes.mean(axis=0) for c in inputs.candidates])
    chosen_index = choose_learner(
        candidates, demos, inputs.alphas, lam=params.lam, seeds=[c.seed for c in inputs.candidates]
    )
    chosen = inputs.candidates[chosen_index]
    if config.combine == "mean":
        learner = np.concatenate([c.episodes for c in inputs.candidates]).mean(axis=0)
    else:
        learner = candidates[chosen_index]
    initial = config.minsub.initial_weights(names)
    w0 = np.array([initial[f] for f in names])
    update = minsub_update(
        t=t,
        learner=learner,
        demos=demos,
        alpha=inputs.alphas,
        w=inputs.weights,
        w0=w0,
        reference=reference,
        params=params,
    )
    if config.combine == "mean":
        # The mixture drives the update; the chosen model stands for it with its own features.
        own = candidates[chosen_index]
        chosen_J = subdominance(own, demos, inputs.alphas, lam=params.lam)
        chosen_dominance = Dominance.of(own, reference, tol=params.dominance_tol)
    else:
        chosen_J = update.J
        chosen_dominance = Dominance(
            update.gamma, update.gamma_exact, update.gamma_strict, update.gamma_k
        )
    returns = np.array([c.return_mean for c in inputs.candidates])
    changes: tuple[PoolChange, ...] = ()
    if config.augmentation:
        changes = augmentation(inputs, config, learner_id=chosen.model_id, w_next=update.w_next)
    best, stop, next_iteration = _what_follows(
        inputs, config, chosen.model_id, chosen_dominance.gamma, chosen_J, update
    )
    return UpdatePlan(
        t=t,
        features=names,
        chosen=chosen,
        learner=learner,
        update=update,
        chosen_J=chosen_J,
        chosen_dominance=chosen_dominance,
        returns=returns,
        return_iqm=interquartile_mean(returns),
        support_sets=support_sets(names, update, inputs.members, owners, seed_index),
        pool_changes=changes,
        best=best,
        stop=stop,
        next_iteration=next_iteration,
    )


def _what_follows(
    inputs: UpdateInputs,
    config: ExperimentConfig,
    chosen_id: int,
    gamma: float,
    chosen_J: float,
    update: IterationUpdate,
) -> tuple[BestSoFar, bool, NextIteration | None]:
    """Best-so-far (section 5), the stop rule, and iteration t + 1 unless the run stops."""
    t, names = inputs.t, inputs.features
    best = inputs.incumbent
    incumbent = None if best is None else (best.gamma, best.J, best.iteration)
    if best is None or is_better((gamma, chosen_J, t), incumbent):
        best = BestSoFar(t, chosen_id, gamma, chosen_J)
    stop = should_stop(config, t, gamma, inputs.recent_gammas)
    if stop:
        return best, True, None
    following = NextIteration(
        t + 1,
        by_feature(names, update.w_next),
        by_feature(names, update.alpha_next),
        chosen_id if config.warm_start else None,
    )
    return best, False, following


def support_sets(
    names: Sequence[str],
    update: IterationUpdate,
    members: Sequence[Member],
    owners: NDArray[np.int64],
    seed_index: NDArray[np.int64],
) -> tuple[SupportSet, ...]:
    """The support vectors at alpha_t per feature, each row named by its model and episode."""
    model_of_rank = np.zeros(max(m.member_rank for m in members) + 1, dtype=np.int64)
    for member in members:
        model_of_rank[member.member_rank] = member.model_id
    model_ids_of_rows = model_of_rank[owners]
    sets = []
    for k, feature in enumerate(names):
        rows = np.flatnonzero(update.support[:, k])
        sets.append(
            SupportSet(
                feature=feature,
                demonstrations=rows.tolist(),
                model_ids=model_ids_of_rows[rows].tolist(),
                seed_indices=[s if s >= 0 else None for s in seed_index[rows].tolist()],
                hinges=update.hinges[rows, k].tolist(),
            )
        )
    return tuple(sets)


def augmentation(
    inputs: UpdateInputs, config: ExperimentConfig, *, learner_id: int, w_next: FloatArray
) -> tuple[PoolChange, ...]:
    """Gradual data augmentation (section 6): the learner joins D, then the demonstrator with the
    largest `w_{t+1} . f` leaves (ties: lowest rank) until D has `pool_size` members."""
    t = inputs.t
    joined = Member(learner_id, len(config.pool.member_names()) + t)
    changes = [PoolChange(joined, PoolEventKind.JOIN, f"chosen learner of iteration {t}")]
    features = dict(inputs.member_features)
    features[learner_id] = next(c.episodes for c in inputs.candidates if c.model_id == learner_id)
    current = [*inputs.members, joined]
    while len(current) > config.pool_size():
        demos, owners, _ = demonstration_matrix(features, current, mode=config.demonstrations)
        leaving = demonstrator_to_remove(demos, owners, w_next)
        member = next(m for m in current if m.member_rank == leaving)
        cost = float(w_next @ features[member.model_id].mean(axis=0))
        reason = f"largest weighted cost w_{t + 1} . f = {cost:.4g}"
        changes.append(PoolChange(member, PoolEventKind.LEAVE, reason))
        current.remove(member)
    return tuple(changes)


def should_stop(
    config: ExperimentConfig, t: int, gamma: float, recent_gammas: Sequence[float | None]
) -> bool:
    """After iteration t: T iterations done, or gamma = 1 for `patience` iterations in a row."""
    if t + 1 >= config.iterations:
        return True
    if gamma < 1.0 or t + 1 < config.patience:
        return False
    return all(g == 1.0 for g in recent_gammas)
