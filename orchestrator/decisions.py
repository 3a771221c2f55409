"""Every decision of a run, as pure functions of stored values: no database, no Ray.

The coordinator reads the inputs from the database, calls these, and writes what they return
(`orchestrator.recording`). A test can call them with crafted feature vectors:

- `plan_pool(...)`: after the novices are evaluated, the scales s_k, R's join events, w_0,
  alpha_0 and iteration 0's parent (ALGORITHM.md sections 1, 5 and 6);
- `learner_contest(inputs)`: after iteration t's candidates are evaluated (and after each
  selection round), which candidate leads and whether the contenders need more selection
  episodes (section 7.2);
- `plan_update(inputs, contest)`: once the contest is decided, the chosen learner, the MinSub
  update, the support sets, the pool's changes, best-so-far, the stop rule and the next
  iteration (sections 4 to 7).

Arrays are normalised features: a model's episodes `(M, K)`, D `(N, K)`, vectors `(K,)`.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from db.states import PoolEventKind, ResultKind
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
from orchestrator.evidence import (
    Contest,
    Evidence,
    Reference,
    confident_dominance,
    confidently_worse,
    contest,
)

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
    """its normalised features per selection episode, `(n, K)` by seed index (n >= M: more
    after selection rounds)"""
    return_mean: float


@dataclass(frozen=True)
class BestSoFar:
    """The incumbent best learner (section 5): compared by (gamma, J, iteration), gamma as the
    decisions count it (at the selection confidence when sequential, section 7.2)."""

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
    """per model of D and R, its normalised selection episode features (a trained member's
    first M, `(M, K)`; a demonstrator without a policy: all of its own)"""
    incumbent: BestSoFar | None
    """best-so-far after iteration t - 1 (None at t = 0)"""
    incumbent_episodes: FloatArray | None
    """the incumbent's normalised selection episodes `(n, K)`, all stored (None at t = 0)"""
    recent_gammas: tuple[float | None, ...]
    """gamma (as the decisions count it) of iterations t - patience + 1 .. t - 1 (those that
    exist)"""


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
    """the chosen model's own gammas against R on the means: what is reported, and (fixed rule)
    scored and stopped on"""
    confident_gamma: float | None
    """sequential selection: gamma counted only where every margin holds at the selection
    confidence (section 7.2), what best-so-far and the stop rule read; None under the fixed rule"""
    selection_episodes: dict[int, int]
    """per candidate slot, the selection episodes the learner contest compared it on"""
    chosen_episodes: int
    """the chosen learner's selection episodes its f*, gamma and best-so-far read"""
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


def _rows_of(
    inputs: UpdateInputs, members: Sequence[Member], config: ExperimentConfig
) -> FloatArray:
    """D (`inputs.members`) or R (`inputs.reference`) as the matrix `(N, K)` the decisions read
    (`demonstration_matrix` in the run's mode)."""
    return demonstration_matrix(inputs.member_features, members, mode=config.demonstrations)[0]


def _j_at_alpha(
    inputs: UpdateInputs, params: MinSubParams, demos: FloatArray
) -> Callable[[FloatArray], float]:
    """The contests' statistic: J of a mean feature vector `(K,)` at alpha_t against `demos`."""

    def statistic(f: FloatArray) -> float:
        return subdominance(f, demos, inputs.alphas, lam=params.lam)

    return statistic


def learner_contest(
    inputs: UpdateInputs, config: ExperimentConfig, params: MinSubParams
) -> Contest:
    """The learner choice of section 5, step 3, as a contest on paired selection episodes
    (section 7.2): J against D at alpha_t, ties to the lowest seed (`choose_learner`). Under
    the fixed rule, one look at the M episodes: the lowest J."""
    demos = _rows_of(inputs, inputs.members, config)
    seeds = [c.seed for c in inputs.candidates]
    statistic = _j_at_alpha(inputs, params, demos)

    def choose(means: FloatArray, contenders: Sequence[int]) -> int:
        own = [seeds[i] for i in contenders]
        return choose_learner(means, demos, inputs.alphas, lam=params.lam, seeds=own)

    return contest(
        [c.episodes for c in inputs.candidates],
        statistic=statistic,
        choose=choose,
        rule=config.selection_rule(),
    )


def gather_evidence(
    inputs: UpdateInputs, config: ExperimentConfig, params: MinSubParams
) -> Evidence:
    """Whether iteration t can be decided on what is stored, and on which episodes
    (ALGORITHM.md 7.2): the learner contest (`learner_contest`); then, under sequential
    selection, more rounds for the chosen one while its gamma is 1 on the means but not at the
    confidence (the stop rule's evidence), up to `max_episodes`; then best-so-far as a contest
    of the chosen one and the incumbent on the same paired seeds, from as many episodes as the
    chosen one is judged on, with rounds for both until their comparison is confident
    (`_comparison_settled`) or the last look. Each step reads only stored prefixes `[0, n)`."""
    decided = learner_contest(inputs, config, params)
    if decided.needed is not None:
        wanted = {
            inputs.candidates[i].model_id: (len(inputs.candidates[i].episodes), decided.needed)
            for i in decided.contenders
        }
        return Evidence(decided, decided.episodes, wanted)
    rule = config.selection_rule()
    if not rule.sequential:
        return Evidence(decided, decided.episodes)
    chosen = inputs.candidates[decided.leader]
    judged = decided.episodes
    for n in (n for n in rule.looks() if n >= decided.episodes):
        if len(chosen.episodes) < n:
            return Evidence(decided, judged, {chosen.model_id: (len(chosen.episodes), n)})
        judged = n
        if _gamma_settled(inputs, config, params, chosen.episodes[:n]):
            break
    incumbent, episodes = inputs.incumbent, inputs.incumbent_episodes
    if incumbent is None or episodes is None:
        return Evidence(decided, judged)
    demos = _rows_of(inputs, inputs.members, config)
    for n in (n for n in rule.looks() if n >= judged):
        have = ((chosen.model_id, chosen.episodes), (incumbent.model_id, episodes))
        if missing := {model: (len(e), n) for model, e in have if len(e) < n}:
            return Evidence(decided, judged, missing)
        judged = n
        if _comparison_settled(inputs, config, params, demos, chosen.episodes[:n], episodes[:n]):
            break
    return Evidence(decided, judged)


def _comparison_settled(
    inputs: UpdateInputs,
    config: ExperimentConfig,
    params: MinSubParams,
    demos: FloatArray,
    challenger: FloatArray,
    incumbent: FloatArray,
) -> bool:
    """Best-so-far's comparison on these paired episodes `(n, K)` is confident: the two gammas
    at the confidence differ (each already counts only margins that hold at it), or one J at
    alpha_t against D_t is `confidently_worse` than the other at the rule's error for one
    comparison per look. Otherwise more rounds could turn it."""
    gammas = {_scored(inputs, config, params, demos, e)[0] for e in (challenger, incumbent)}
    if len(gammas) == 2:
        return True
    statistic = _j_at_alpha(inputs, params, demos)
    error = config.selection_rule().test_error(1)
    return any(
        confidently_worse(worse, better, statistic, error=error)
        for worse, better in ((challenger, incumbent), (incumbent, challenger))
    )


def _gamma_settled(
    inputs: UpdateInputs, config: ExperimentConfig, params: MinSubParams, episodes: FloatArray
) -> bool:
    """No more episodes would change the stop rule's reading: gamma on the means is below 1,
    or it is 1 at the selection confidence too."""
    reference = _rows_of(inputs, inputs.reference, config)
    if dominance(episodes.mean(axis=0), reference, tol=params.dominance_tol) < 1.0:
        return True
    return _confident_gamma(inputs, config, params, episodes) == 1.0


def reference_rows(inputs: UpdateInputs, *, mode: str) -> list[Reference]:
    """R's demonstration rows for `confident_dominance`, as R's matrix has them: a member's
    episodes, whose mean is its row (`models`), or each of its episodes as a row known exactly
    (`trajectories`)."""
    rows: list[Reference] = []
    for member in sorted(inputs.reference, key=lambda m: m.member_rank):
        episodes = inputs.member_features[member.model_id]
        if mode == "models":
            rows.append(Reference(episodes))
        else:
            rows.extend(Reference(row[None, :]) for row in episodes)
    return rows


def _mixture(inputs: UpdateInputs, config: ExperimentConfig) -> FloatArray:
    """f* under `combine = mean`: the mean of every candidate's first M episodes (each
    candidate counts alike, however many rounds it was in)."""
    first = [c.episodes[: config.eval_episodes] for c in inputs.candidates]
    return np.concatenate(first).mean(axis=0)


def _own_measures(
    config: ExperimentConfig,
    params: MinSubParams,
    own: FloatArray,
    demos: FloatArray,
    reference: FloatArray,
    update: IterationUpdate,
) -> tuple[float, Dominance]:
    """J at alpha_t and the gammas of the chosen model's own features `own` `(K,)`."""
    if config.combine == "mean":
        # The mixture drives the update; the chosen model stands for it with its own features.
        alphas = update.alpha
        return (
            subdominance(own, demos, alphas, lam=params.lam),
            Dominance.of(own, reference, tol=params.dominance_tol),
        )
    dominance = Dominance(update.gamma, update.gamma_exact, update.gamma_strict, update.gamma_k)
    return update.J, dominance


def _confident_gamma(
    inputs: UpdateInputs, config: ExperimentConfig, params: MinSubParams, episodes: FloatArray
) -> float | None:
    """The chosen model's gamma at the selection confidence (section 7.2), from its selection
    episodes `(n, K)`; None under the fixed rule."""
    rule = config.selection_rule()
    if not rule.sequential:
        return None
    rows = reference_rows(inputs, mode=config.demonstrations)
    return confident_dominance(episodes, rows, tol=params.dominance_tol, confidence=rule.confidence)


def plan_update(
    inputs: UpdateInputs,
    config: ExperimentConfig,
    params: MinSubParams,
    evidence: Evidence | None = None,
) -> UpdatePlan:
    """Section 5, steps 3 to 6, augmentation (section 6), best-so-far and the stop rule, once
    the `evidence` is complete (`gather_evidence`, gathered when not given)."""
    t, names = inputs.t, inputs.features
    mode = config.demonstrations
    if (evidence := evidence or gather_evidence(inputs, config, params)).needed:
        raise ValueError(f"iteration {t}: selection episodes missing: {evidence.needed}")
    decided = evidence.contest
    demos, owners, seed_index = demonstration_matrix(
        inputs.member_features, inputs.members, mode=mode
    )
    reference, _, _ = demonstration_matrix(inputs.member_features, inputs.reference, mode=mode)
    chosen = inputs.candidates[decided.leader]
    own_episodes = chosen.episodes[: evidence.judged]
    own = own_episodes.mean(axis=0)
    learner = _mixture(inputs, config) if config.combine == "mean" else own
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
    chosen_J, chosen_dominance = _own_measures(config, params, own, demos, reference, update)
    confident = _confident_gamma(inputs, config, params, own_episodes)
    returns = np.array([c.return_mean for c in inputs.candidates])
    changes: tuple[PoolChange, ...] = ()
    if config.augmentation:  # section 6
        changes = augmentation(inputs, config, learner_id=chosen.model_id, w_next=update.w_next)
    gamma = chosen_dominance.gamma if confident is None else confident
    incumbent = _incumbent_now(inputs, config, params, demos, evidence.judged)
    best, stop, next_iteration = _what_follows(
        inputs, config, incumbent, (chosen.model_id, gamma, chosen_J), update
    )
    return UpdatePlan(
        t=t,
        features=names,
        chosen=chosen,
        learner=learner,
        update=update,
        chosen_J=chosen_J,
        chosen_dominance=chosen_dominance,
        confident_gamma=confident,
        selection_episodes={
            c.slot: n
            for c, n in zip(inputs.candidates, decided.used(len(inputs.candidates)), strict=True)
        },
        chosen_episodes=evidence.judged,
        returns=returns,
        return_iqm=interquartile_mean(returns),
        support_sets=support_sets(names, update, inputs.members, owners, seed_index),
        pool_changes=changes,
        best=best,
        stop=stop,
        next_iteration=next_iteration,
    )


def _incumbent_now(
    inputs: UpdateInputs,
    config: ExperimentConfig,
    params: MinSubParams,
    demos: FloatArray,
    judged: int,
) -> BestSoFar | None:
    """The incumbent as the challenger is compared with it: as stored under the fixed rule;
    under sequential selection, scored again on the challenger's paired seeds `[0, judged)`,
    gamma at the confidence and J at alpha_t against D_t (ALGORITHM.md 7.2)."""
    best, episodes = inputs.incumbent, inputs.incumbent_episodes
    if best is None or episodes is None or not config.selection_rule().sequential:
        return best
    gamma, J = _scored(inputs, config, params, demos, episodes[:judged])
    return BestSoFar(best.iteration, best.model_id, gamma, J)


def _scored(
    inputs: UpdateInputs,
    config: ExperimentConfig,
    params: MinSubParams,
    demos: FloatArray,
    episodes: FloatArray,
) -> tuple[float, float]:
    """A model's (gamma, J) on its selection episodes `(n, K)` as decisions read them now:
    gamma against R (at the selection confidence under sequential selection, on the mean
    otherwise), J at alpha_t against `demos` (D_t)."""
    mean = episodes.mean(axis=0)
    confident = _confident_gamma(inputs, config, params, episodes)
    if confident is None:
        reference = _rows_of(inputs, inputs.reference, config)
        gamma = float(dominance(mean, reference, tol=params.dominance_tol))
    else:
        gamma = confident
    return gamma, subdominance(mean, demos, inputs.alphas, lam=params.lam)


@dataclass(frozen=True)
class FinalChoice:
    """The final retraining's decision (ALGORITHM.md 7.2): its best learner against the
    best-so-far model, both scored on the same selection seeds at the final alpha against the
    final D (`_scored`), compared as best-so-far compares (`is_better`; a tie keeps the
    best-so-far model, the earlier)."""

    kind: ResultKind
    winner: int
    """the model id of the run's result"""
    learner: Candidate
    """the final retraining's best learner (its learner contest's winner)"""
    learner_score: tuple[float, float]
    """its (gamma, J)"""
    incumbent: BestSoFar
    """the best-so-far model, its gamma and J as scored here"""
    episodes: int
    """the selection episodes both were scored on"""
    learner_iteration: int
    """T + 1: where the final retraining's jobs are numbered, after the last iteration T"""

    def as_json(self) -> dict[str, Any]:
        """What `runs.final_choice` keeps."""
        return {
            "kind": str(self.kind),
            "winner": self.winner,
            "learner": self.learner.model_id,
            "learner_slot": self.learner.slot,
            "learner_gamma": self.learner_score[0],
            "learner_J": self.learner_score[1],
            "best_so_far": self.incumbent.model_id,
            "best_so_far_iteration": self.incumbent.iteration,
            "best_so_far_gamma": self.incumbent.gamma,
            "best_so_far_J": self.incumbent.J,
            "episodes": self.episodes,
            "learner_iteration": self.learner_iteration,
        }


def plan_final(
    inputs: UpdateInputs, config: ExperimentConfig, params: MinSubParams, evidence: Evidence
) -> FinalChoice:
    """The run's result after a final retraining: `inputs` as `read_update_inputs` reads them
    for t = T + 1 (the learners are its candidates, the incumbent the best-so-far model), once
    the `evidence` is complete."""
    best, episodes = inputs.incumbent, inputs.incumbent_episodes
    if evidence.needed or best is None or episodes is None:
        raise ValueError("the final retraining is decided on complete evidence and an incumbent")
    demos = _rows_of(inputs, inputs.members, config)
    learner = inputs.candidates[evidence.contest.leader]
    n = evidence.judged
    ours = _scored(inputs, config, params, demos, learner.episodes[:n])
    theirs = BestSoFar(
        best.iteration, best.model_id, *_scored(inputs, config, params, demos, episodes[:n])
    )
    if is_better((*ours, inputs.t), (theirs.gamma, theirs.J, theirs.iteration)):
        kind, winner = ResultKind.FINAL_RETRAIN, learner.model_id
    else:
        kind, winner = ResultKind.BEST_SO_FAR, best.model_id
    return FinalChoice(kind, winner, learner, ours, theirs, n, inputs.t)


def _what_follows(
    inputs: UpdateInputs,
    config: ExperimentConfig,
    best: BestSoFar | None,
    challenger: tuple[int, float, float],
    update: IterationUpdate,
) -> tuple[BestSoFar, bool, NextIteration | None]:
    """Best-so-far (section 5) between `best` and the `challenger` (model id, gamma, J), the
    stop rule, and iteration t + 1 unless the run stops."""
    t, names = inputs.t, inputs.features
    chosen_id, gamma, chosen_J = challenger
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
    # The learner joins with its first M episodes, as many as every other trained member has.
    first = config.eval_episodes
    features[learner_id] = next(
        c.episodes[:first] for c in inputs.candidates if c.model_id == learner_id
    )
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
