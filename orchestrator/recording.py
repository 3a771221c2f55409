"""Between the database and `orchestrator.decisions`: `read_update_inputs` reads what an update
decides from; the `record_*` functions write what was decided, each adding to the caller's
session, so that a whole stage transition commits or rolls back as one transaction."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from sqlalchemy.orm import Session

from db import lifecycle
from db import repository as repo
from db.models import Iteration, Job, Run
from db.states import IterationState, JobKind, JobState, ResultKind, RunState
from db.values import Member
from minsub_core import learning_rate
from orchestrator.config import ExperimentConfig
from orchestrator.decisions import (
    BestSoFar,
    Candidate,
    FinalChoice,
    NextIteration,
    PoolChange,
    PoolPlan,
    UpdateInputs,
    UpdatePlan,
    by_feature,
)
from orchestrator.features import FeatureStore
from orchestrator.held_out import compare, summarise_result
from orchestrator.jobs import new_evaluation_jobs, new_jobs, new_report_jobs, train_weights
from orchestrator.seeding import derive_seed, eval_seeds


def schedule_iteration(
    session: Session, config: ExperimentConfig, run_id: int, nxt: NextIteration
) -> None:
    """Iteration t's row (w_t, alpha_t, eta_t) and its S candidate jobs."""
    session.add(
        Iteration(
            run_id=run_id,
            index=nxt.index,
            weights=nxt.weights,
            alphas=nxt.alphas,
            eta=learning_rate(config.minsub.eta0, nxt.index),
            parent_model_id=nxt.parent_model_id,
            state=IterationState.TRAINING,
        )
    )
    parent = None if nxt.parent_model_id is None else repo.get_model(session, nxt.parent_model_id)
    new_jobs(
        session,
        config,
        run_id=run_id,
        kind=JobKind.CANDIDATE,
        iteration=nxt.index,
        weights=[train_weights(config, nxt.weights)] * config.candidates,
        timesteps=[config.candidate_timesteps] * config.candidates,
        parent=parent,
    )


def record_selection_round(
    session: Session,
    config: ExperimentConfig,
    run_id: int,
    iteration: int,
    *,
    needed: Mapping[int, tuple[int, int]],
    first_slot: int,
) -> None:
    """One round of iteration t's selection (ALGORITHM.md 7.2): each model of `needed` (model id
    -> (episodes it has, episodes it needs)) evaluated on the selection seeds it lacks, one job
    each, numbered from `first_slot`."""
    stored = repo.models_by_id(session, list(needed))
    for slot, (model_id, (have, want)) in enumerate(sorted(needed.items()), start=first_slot):
        seeds = eval_seeds(config.seed, want)[have:]
        if not seeds:
            raise repo.StoredStateError(f"model {model_id} has the {want} episodes asked for")
        new_evaluation_jobs(
            session, config, run_id=run_id, kind=JobKind.SELECTION, iteration=iteration,
            models={slot: stored[model_id]}, seeds=seeds,
        )  # fmt: skip


def record_pool_changes(
    session: Session, run_id: int, iteration: int, changes: tuple[PoolChange, ...]
) -> None:
    for change in changes:
        repo.add_pool_event(
            session,
            run_id=run_id,
            iteration=iteration,
            member=change.member,
            event=change.event,
            reason=change.reason,
        )


def record_pool(
    session: Session, run: Run, config: ExperimentConfig, plan: PoolPlan, features: FeatureStore
) -> None:
    """The scales, R's join events, its members' descriptions, iteration 0 and R's report jobs."""
    run.scales = list(plan.scales)
    features.set_scales(plan.scales)
    models = repo.models_by_id(session, [c.member.model_id for c in plan.joins])
    for change in plan.joins:
        features.describe(session, models[change.member.model_id])
    record_pool_changes(session, run.id, -1, plan.joins)
    schedule_iteration(session, config, run.id, plan.first_iteration)
    # R on every report seed, once: the per-iteration reports compare on its first ones. The
    # demonstrators without a policy cannot be evaluated: their report episodes are their own,
    # stored with the run (orchestrator.demonstrators).
    policies = config.pool.policy_ranks()
    evaluable = [models[c.member.model_id] for c in plan.joins if c.member.member_rank in policies]
    new_report_jobs(
        session,
        config,
        run_id=run.id,
        iteration=-1,
        models=evaluable,
        episodes=slice(0, config.final_report_episodes),
    )
    lifecycle.set_run_state(run, RunState.RUNNING)


def record_update(
    session: Session, run: Run, it: Iteration, config: ExperimentConfig, plan: UpdatePlan
) -> None:
    """Iteration t's update, metrics, support sets and pool changes; then iteration t + 1, or
    the run is done."""
    lifecycle.mark_updated(it)
    _write_metrics(it, config, plan)
    repo.add_support_sets(
        session,
        [
            {
                "iteration_id": it.id,
                "feature": s.feature,
                "count": len(s.demonstrations),
                "demonstrations": s.demonstrations,
                "model_ids": s.model_ids,
                "seed_indices": s.seed_indices,
                "hinges": s.hinges,
            }
            for s in plan.support_sets
        ],
    )
    record_pool_changes(session, run.id, plan.t, plan.pool_changes)
    it.best_iteration, it.best_model_id = plan.best.iteration, plan.best.model_id
    run.best_model_id = plan.best.model_id
    # The next iteration's jobs first (their ids then read in iteration order), then the
    # report of this one's chosen learner and, after the last iteration, the run's result: the
    # best-so-far model on the rest of the final report seeds (its iteration's report job
    # evaluates the first `report_episodes`), or first the final retraining's learners.
    if plan.next_iteration is not None:
        schedule_iteration(session, config, run.id, plan.next_iteration)
    chosen = repo.get_model(session, plan.chosen.model_id)
    report = slice(0, config.report_episodes)
    after = new_report_jobs(
        session, config, run_id=run.id, iteration=plan.t, models=[chosen], episodes=report
    )
    if plan.next_iteration is None and config.final_retrain.seeds:
        seeds, steps = config.final_retrain.seeds, config.final_retrain.timesteps
        new_jobs(
            session, config, run_id=run.id, kind=JobKind.FINAL, iteration=plan.t + 1,
            weights=[train_weights(config, plan.by_feature(plan.update.w_next))] * seeds,
            timesteps=[steps or config.candidate_timesteps] * seeds, parent=None,
        )  # fmt: skip
    elif plan.next_iteration is None:
        best = repo.get_model(session, plan.best.model_id)
        rest = slice(config.report_episodes, config.final_report_episodes)
        new_report_jobs(
            session,
            config,
            run_id=run.id,
            iteration=plan.t,
            models=[best],
            episodes=rest,
            first_slot=after,
        )


def record_final(session: Session, run: Run, config: ExperimentConfig, choice: FinalChoice) -> None:
    """The final retraining's decision: the run's result model and its kind, and the result's
    report jobs (iteration T + 1): the rest of the final report seeds for the best-so-far model
    (its iteration's report has the first `report_episodes`), all of them for a new learner."""
    run.best_model_id, run.result_kind = choice.winner, choice.kind
    run.final_choice = choice.as_json()
    first = config.report_episodes if choice.kind == ResultKind.BEST_SO_FAR else 0
    new_report_jobs(
        session, config, run_id=run.id, iteration=choice.learner_iteration,
        models=[repo.get_model(session, choice.winner)],
        episodes=slice(first, config.final_report_episodes),
    )  # fmt: skip


def _write_metrics(it: Iteration, config: ExperimentConfig, plan: UpdatePlan) -> None:
    """The iteration row's learner, update and metric columns."""
    update, names = plan.update, plan.features
    it.chosen_candidate = plan.chosen.slot
    it.chosen_model_id = plan.chosen.model_id
    it.learner_features = plan.by_feature(plan.learner)
    it.subdominance = update.J
    it.alphas_next = plan.by_feature(update.alpha_next)
    it.weights_next = plan.by_feature(update.w_next)
    it.support_counts = {f: int(c) for f, c in zip(names, update.sv_counts, strict=True)}
    it.support_counts_next = {
        f: int(c) for f, c in zip(names, update.support_next.sum(axis=0), strict=True)
    }
    own = plan.chosen_dominance
    it.gamma, it.gamma_exact, it.gamma_strict = own.gamma, own.exact, own.strict
    it.confident_gamma = plan.confident_gamma
    it.selection_episodes = {str(slot): n for slot, n in plan.selection_episodes.items()}
    it.chosen_episodes = plan.chosen_episodes
    it.gamma_per_feature = plan.by_feature(own.per_feature)
    it.chosen_subdominance = plan.chosen_J
    it.mixture_gamma = update.gamma if config.combine == "mean" else None
    it.return_mean = float(plan.returns.mean())
    it.return_std = float(plan.returns.std())
    it.return_iqm = plan.return_iqm
    it.chosen_return = plan.chosen.return_mean
    it.n_candidates_done = len(plan.returns)


def record_reports(
    session: Session,
    run: Run,
    config: ExperimentConfig,
    features: FeatureStore,
    reference: Sequence[Member] | None = None,
) -> list[Iteration]:
    """The report figures of every updated iteration whose report episodes (and R's) are stored
    and that has none yet (ALGORITHM.md section 7.1); returns those iterations. Idempotent:
    called at every transition. `reference`: R, when the caller has it (an update's inputs),
    else read."""
    if config.report_episodes == 0:
        return []
    pending = [
        it
        for it in run.iterations
        if it.state == IterationState.UPDATED and it.report_gamma is None
    ]
    if not pending:
        return []
    r_jobs = repo.jobs_of(session, run.id, kind=JobKind.POOL_REPORT, iteration=-1)
    if any(j.state != JobState.DONE for j in r_jobs):
        return []  # R's report jobs are not all done yet (running, or failed until retried)
    if reference is None:
        reference = repo.reference_members(session, run.id)
    ids = [m.model_id for m in reference] + [
        it.chosen_model_id for it in pending if it.chosen_model_id
    ]
    reports = features.report(session, ids)
    if any(m.model_id not in reports for m in reference):
        return []
    # Each member of R is compared on its first n report episodes, or on all it has: a
    # demonstrator without a policy has only its own (ALGORITHM.md section 7.1).
    ref_features = {m.model_id: reports[m.model_id][0] for m in reference}
    reported = []
    for it in pending:
        if it.chosen_model_id not in reports:
            continue
        own, table = reports[it.chosen_model_id]
        n = config.report_episodes
        if len(own) < n:
            continue
        report = compare(
            own[:n],
            reference,
            ref_features,
            mode=config.demonstrations,
            tol=config.minsub.dominance_tol,
        )
        it.report_episodes = n
        it.report_gamma, it.report_gamma_exact = report.gamma, report.exact
        it.report_gamma_strict = report.strict
        it.report_gamma_per_feature = by_feature(features.space.features, report.per_feature)
        it.report_return_mean = float(table.returns[:n].mean())
        reported.append(it)
    return reported


def record_result(
    session: Session, run: Run, config: ExperimentConfig, features: FeatureStore
) -> list[Iteration]:
    """The run is done: its result model (best so far) on the final report episodes; returns
    the iterations whose reports were recorded with it."""
    reported = record_reports(session, run, config, features)
    failed = [j for j in repo.jobs_in_state(session, run.id, JobState.FAILED) if j.kind.held_out]
    if failed:
        # Resumable: `resume` retries failed jobs, then this stage runs again.
        message = (
            f"{len(failed)} report job(s) failed, so the run has no held-out result yet; see "
            f"`minsub-orch status {run.id}` and resume after fixing the cause"
        )
        lifecycle.set_run_state(run, RunState.FAILED, message=message)
        return reported
    lifecycle.set_run_state(run, RunState.DONE)
    if run.result_kind is None:
        run.result_kind = ResultKind.BEST_SO_FAR
    where = _result_origin(run)
    if where is None or run.best_model_id is None:
        return reported
    result = held_out_result(
        session,
        run.best_model_id,
        run_id=run.id,
        config=config,
        features=features,
        iteration=where[0],
        selection_gamma=where[1],
    )
    if result is None:
        run.message = "no result: the result model or R has no report episode"
    else:
        result["kind"] = str(run.result_kind)
    run.result = result
    return reported


def _result_origin(run: Run) -> tuple[int, float | None] | None:
    """The result model's iteration and selection gamma: its iteration's, or, for a learner of
    the final retraining, T + 1 and the gamma the final decision scored it at."""
    if run.result_kind == ResultKind.FINAL_RETRAIN and run.final_choice is not None:
        return run.final_choice["learner_iteration"], run.final_choice["learner_gamma"]
    best = next((it for it in run.iterations if it.chosen_model_id == run.best_model_id), None)
    return None if best is None else (best.index, best.gamma)


def held_out_result(
    session: Session,
    model_id: int,
    *,
    run_id: int,
    config: ExperimentConfig,
    features: FeatureStore,
    iteration: int,
    selection_gamma: float | None,
) -> dict[str, Any] | None:
    """Model `model_id` on its report episodes against run `run_id`'s R (`summarise_result`),
    in `features`' units and env; None when the model or a member of R has no report episode.
    The run's result, and any model against any run's pool (results/figures.py)."""
    reference = repo.reference_members(session, run_id)
    reports = features.report(session, [model_id, *(m.model_id for m in reference)])
    if model_id not in reports or any(m.model_id not in reports for m in reference):
        return None
    own, table = reports[model_id]
    # On the report episodes every evaluated member of R has (a demonstrator without a policy
    # is compared on its own episodes, however many: it does not shorten the result).
    policies = config.pool.policy_ranks()
    evaluated = [len(reports[m.model_id][0]) for m in reference if m.member_rank in policies]
    n = min([len(own), *evaluated])
    return summarise_result(
        model_id=model_id,
        iteration=iteration,
        selection_gamma=selection_gamma,
        features=features.space.features,
        learner=own[:n],
        returns=table.returns[:n],
        failed=table.failed[:n],
        reference=reference,
        reference_features={m.model_id: reports[m.model_id][0] for m in reference},
        mode=config.demonstrations,
        tol=config.minsub.dominance_tol,
        seed=derive_seed(config.seed, "bootstrap"),
    )


def read_update_inputs(
    session: Session,
    run_id: int,
    t: int,
    done: list[Job],
    features: FeatureStore,
    config: ExperimentConfig,
) -> UpdateInputs:
    """Everything iteration t's update reads, from stored rows (`done`: its done candidates):
    D as it stood before the update (after iteration t - 1), so that a finished iteration can
    be decided again (tests/orchestrator/test_sequential.py). For t = T + 1, after the last
    iteration T, what the final retraining's decision reads: `done` are its learners, w and
    alpha are iteration T's next ones."""
    # In one query t, t - 1 and those the stop rule reads; an older best-so-far one by `stored`.
    rows = repo.iterations_between(session, run_id, min(t - config.patience + 1, t - 1), t)

    def stored(index: int) -> Iteration:  # one that must exist (else get_iteration raises)
        return rows.get(index) or repo.get_iteration(session, run_id, index)

    if (it := rows.get(t)) is None:
        last = stored(t - 1)
        weights, alphas = last.weights_next, last.alphas_next
        if weights is None or alphas is None:
            raise repo.StoredStateError(f"run {run_id}: iteration {t - 1} is not updated")
    else:
        weights, alphas = it.weights, it.alphas
    names = features.space.features
    members, reference = map(tuple, repo.pool_and_reference(session, run_id, after_iteration=t - 1))
    model_ids = [j.model_id for j in done if j.model_id is not None]
    per_model = features.normalised(
        session, [*model_ids, *{m.model_id for m in (*members, *reference)}]
    )
    # A trained member (a novice, an sb3 demonstrator, a learner that joined D) is read on its
    # first M selection episodes, however many rounds gave it more; a demonstrator without a
    # policy has its own episodes, all of them (docs/DESIGN-NOTES.md).
    policies, first = config.pool.policy_ranks(), config.eval_episodes
    trained = {m.model_id for m in members + reference if m.member_rank in policies}
    trained |= {m.model_id for m in members if m.member_rank >= len(config.pool.member_names())}
    member_features = {m: x[:first] if m in trained else x for m, x in per_model.items()}
    member_features |= {m: per_model[m] for m in model_ids}
    models = repo.models_by_id(session, model_ids)
    candidates = tuple(
        Candidate(j.slot, j.seed, m, per_model[m], models[m].return_mean or 0.0)
        for j, m in zip(done, model_ids, strict=True)
    )
    sequential = config.selection_rule().sequential
    incumbent, incumbent_episodes = None, None
    previous = rows.get(t - 1)
    if previous is not None and previous.best_iteration is not None:
        best = stored(previous.best_iteration)
        # Rows written before schema 0005 compared `subdominance`, then the same value.
        best_J = best.subdominance if best.chosen_subdominance is None else best.chosen_subdominance
        gamma = decision_gamma(best, sequential=sequential)
        if gamma is None or best_J is None or previous.best_model_id is None:
            raise repo.StoredStateError(f"run {run_id}: best iteration {best.index}")
        incumbent = BestSoFar(best.index, previous.best_model_id, gamma, best_J)
        incumbent_episodes = features.normalised(session, [incumbent.model_id])[incumbent.model_id]
    recent = tuple(
        None if (row := rows.get(i)) is None else decision_gamma(row, sequential=sequential)
        for i in range(t - config.patience + 1, t)
    )  # fmt: skip
    return UpdateInputs(
        t=t,
        features=names,
        weights=np.array([weights[f] for f in names]),
        alphas=np.array([alphas[f] for f in names]),
        candidates=candidates,
        members=members,
        reference=reference,
        member_features=member_features,
        incumbent=incumbent,
        incumbent_episodes=incumbent_episodes,
        recent_gammas=recent,
    )


def decision_gamma(it: Iteration, *, sequential: bool) -> float | None:
    """The gamma best-so-far and the stop rule read of an updated iteration: at the selection
    confidence under sequential selection, on the means otherwise (ALGORITHM.md 7.2)."""
    return it.confident_gamma if sequential else it.gamma
