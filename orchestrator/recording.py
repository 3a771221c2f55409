"""Between the database and `orchestrator.decisions`: `read_update_inputs` reads what an update
decides from; the `record_*` functions write what was decided, each adding to the caller's
session, so that a whole stage transition commits or rolls back as one transaction."""

from __future__ import annotations

from typing import Any

import numpy as np
from sqlalchemy.orm import Session

from db import lifecycle
from db import repository as repo
from db.models import Iteration, Job, Run
from db.states import IterationState, JobKind, JobState, RunState
from minsub_core import learning_rate
from orchestrator.config import ExperimentConfig
from orchestrator.decisions import (
    BestSoFar,
    Candidate,
    NextIteration,
    PoolChange,
    PoolPlan,
    UpdateInputs,
    UpdatePlan,
    by_feature,
)
from orchestrator.features import FeatureStore
from orchestrator.held_out import compare, summarise_result
from orchestrator.jobs import new_jobs, new_report_jobs, train_weights
from orchestrator.seeding import derive_seed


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
    # evaluates the first `report_episodes`).
    if plan.next_iteration is not None:
        schedule_iteration(session, config, run.id, plan.next_iteration)
    chosen = repo.get_model(session, plan.chosen.model_id)
    report = slice(0, config.report_episodes)
    after = new_report_jobs(
        session, config, run_id=run.id, iteration=plan.t, models=[chosen], episodes=report
    )
    if plan.next_iteration is None:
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
    it.gamma_per_feature = plan.by_feature(own.per_feature)
    it.chosen_subdominance = plan.chosen_J
    it.mixture_gamma = update.gamma if config.combine == "mean" else None
    it.return_mean = float(plan.returns.mean())
    it.return_std = float(plan.returns.std())
    it.return_iqm = plan.return_iqm
    it.chosen_return = plan.chosen.return_mean
    it.n_candidates_done = len(plan.returns)


def record_reports(
    session: Session, run: Run, config: ExperimentConfig, features: FeatureStore
) -> list[Iteration]:
    """The report figures of every updated iteration whose report episodes (and R's) are stored
    and that has none yet (ALGORITHM.md section 7.1); returns those iterations. Idempotent:
    called at every transition."""
    if config.report_episodes == 0:
        return []
    pending = [
        it
        for it in run.iterations
        if it.state == IterationState.UPDATED and it.report_gamma is None
    ]
    if not pending:
        return []
    r_jobs = repo.jobs_of(session, run.id, kind=JobKind.REPORT, iteration=-1)
    if any(j.state != JobState.DONE for j in r_jobs):
        return []  # R's report jobs are not all done yet (running, or failed until retried)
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
    failed = [
        j for j in repo.jobs_in_state(session, run.id, JobState.FAILED) if j.kind == JobKind.REPORT
    ]
    if failed:
        # Resumable: `resume` retries failed jobs, then this stage runs again.
        message = (
            f"{len(failed)} report job(s) failed, so the run has no held-out result yet; see "
            f"`minsub-orch status {run.id}` and resume after fixing the cause"
        )
        lifecycle.set_run_state(run, RunState.FAILED, message=message)
        return reported
    lifecycle.set_run_state(run, RunState.DONE)
    best = next((it for it in run.iterations if it.chosen_model_id == run.best_model_id), None)
    if best is None or run.best_model_id is None:
        return reported
    result = held_out_result(
        session,
        run.best_model_id,
        run_id=run.id,
        config=config,
        features=features,
        iteration=best.index,
        selection_gamma=best.gamma,
    )
    if result is None:
        run.message = "no result: the result model or R has no report episode"
    run.result = result
    return reported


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
    """Everything iteration t's update reads, from stored rows (`done`: its done candidates)."""
    it = repo.get_iteration(session, run_id, t)
    names = features.space.features
    members, reference = map(tuple, repo.pool_and_reference(session, run_id))
    model_ids = [j.model_id for j in done if j.model_id is not None]
    per_model = features.normalised(
        session, [*model_ids, *{m.model_id for m in (*members, *reference)}]
    )
    models = repo.models_by_id(session, model_ids)
    candidates = tuple(
        Candidate(j.slot, j.seed, m, per_model[m], models[m].return_mean or 0.0)
        for j, m in zip(done, model_ids, strict=True)
    )
    incumbent = None
    previous = repo.iteration_row(session, run_id, t - 1) if t > 0 else None
    if previous is not None and previous.best_iteration is not None:
        best = repo.get_iteration(session, run_id, previous.best_iteration)
        # Rows written before schema 0005 compared `subdominance`, then the same value.
        best_J = best.subdominance if best.chosen_subdominance is None else best.chosen_subdominance
        if best.gamma is None or best_J is None or previous.best_model_id is None:
            raise repo.StoredStateError(f"run {run_id}: best iteration {best.index}")
        incumbent = BestSoFar(best.index, previous.best_model_id, best.gamma, best_J)
    recent = tuple(
        None if (row := repo.iteration_row(session, run_id, i)) is None else row.gamma
        for i in range(t - config.patience + 1, t)
    )
    return UpdateInputs(
        t=t,
        features=names,
        weights=np.array([it.weights[f] for f in names]),
        alphas=np.array([it.alphas[f] for f in names]),
        candidates=candidates,
        members=members,
        reference=reference,
        member_features=per_model,
        incumbent=incumbent,
        recent_gammas=recent,
    )
