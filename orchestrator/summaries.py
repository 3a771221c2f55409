"""Read-side summaries of stored runs, as plain data (the CLI renders them, or prints JSON)."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, TypedDict

from sqlalchemy.orm import Session

from db import repository as repo
from db.models import Demonstrator, Iteration, Model, Run
from db.states import EpisodePurpose, IterationState, JobKind, ModelOrigin


class _IterationColumns(TypedDict):
    """One iteration of `status RUN_ID --json` (`iteration_status`): the stored row's figures
    under their public names, None where the iteration has not written them yet. Fields as in
    docs/SQL.md's `iterations` table; `chosen_model` and `best_model` are model ids."""

    index: int
    state: IterationState
    weights: dict[str, float]
    alphas: dict[str, float]
    eta: float
    support_counts: dict[str, int] | None
    gamma: float | None
    gamma_exact: float | None
    gamma_strict: float | None
    gamma_per_feature: dict[str, float] | None
    mixture_gamma: float | None
    confident_gamma: float | None
    selection_episodes: dict[str, int] | None
    chosen_episodes: int | None
    subdominance: float | None
    chosen_subdominance: float | None
    report_episodes: int | None
    report_gamma: float | None
    report_gamma_exact: float | None
    report_gamma_strict: float | None
    report_gamma_per_feature: dict[str, float] | None
    report_return_mean: float | None
    learner_features: dict[str, float] | None
    chosen_model: int | None
    chosen_candidate: int | None
    chosen_return: float | None
    return_mean: float | None
    return_iqm: float | None
    weights_next: dict[str, float] | None
    alphas_next: dict[str, float] | None
    best_model: int | None


class IterationStatus(_IterationColumns, total=False):
    """`_IterationColumns`, and in a run that has extra evaluation envs `extra_envs`. (Optional
    keys by inheritance: `NotRequired` under postponed annotations is not seen at run time.)"""

    extra_envs: dict[str, dict[str, Any]] | None
    """per extra evaluation env, the chosen learner's figures there (`extra_env_figures`)"""


class _RunColumns(TypedDict):
    """The `status RUN_ID --json` object (`run_status`)."""

    id: int
    name: str | None
    state: str
    message: str | None
    env_id: str
    features: list[str]
    scales: dict[str, float] | None
    seed: int
    best_model: int | None
    jobs: dict[str, int]
    reused_jobs: int
    env_steps: int
    versions: dict[str, Any] | None
    created_at: str
    updated_at: str
    iterations: list[IterationStatus]
    result: dict[str, Any] | None
    result_kind: str | None
    final_choice: dict[str, Any] | None
    pool: list[dict[str, Any]]


class RunStatus(_RunColumns, total=False):
    """`_RunColumns`, and in a run that has extra evaluation envs `extra_eval_envs`."""

    extra_eval_envs: list[str]
    """the run's extra evaluation envs"""


def run_status(session: Session, run_id: int) -> RunStatus:
    """The `status RUN_ID --json` object: the run's state and one entry per iteration."""
    run = repo.get_run(session, run_id)
    iterations = [iteration_status(it) for it in run.iterations]
    status: RunStatus = {
        "id": run.id,
        "name": run.name,
        "state": run.state,
        "message": run.message,
        "env_id": run.env_id,
        "features": run.features,
        "scales": dict(zip(run.features, run.scales, strict=True)) if run.scales else None,
        "seed": run.seed,
        "best_model": run.best_model_id,
        "jobs": repo.job_state_counts(session, run_id),
        "reused_jobs": repo.reused_job_count(session, run_id),
        "env_steps": repo.trained_steps(session, run_id),
        "versions": run.versions,
        "created_at": run.created_at.isoformat(),
        "updated_at": run.updated_at.isoformat(),
        "iterations": iterations,
        "result": run.result,
        "result_kind": run.result_kind,
        "final_choice": run.final_choice,
        "pool": reference_pool(session, run),
    }
    extra_envs = list(run.config.get("extra_eval_envs", []))
    if extra_envs:  # a run without them keeps the shape it always had
        _add_extra_envs(session, status, extra_envs)
    return status


def _add_extra_envs(session: Session, status: RunStatus, env_ids: list[str]) -> None:
    """Add to a `run_status` object the figures of the models it reports on each extra
    evaluation env: `extra_eval_envs` (the env ids), and `extra_envs` (`{env_id: figures}`, see
    `extra_env_figures`) in each iteration (its chosen learner, on its selection episodes; None
    before the update), in each member of `pool` (R) and in `result` (on their held-out report
    episodes, which every model of R and the result has)."""
    iterations, members = status["iterations"], status["pool"]
    chosen = [it["chosen_model"] for it in iterations if it["chosen_model"] is not None]
    reported = [m["model"] for m in members if m["model"] is not None]
    if status["result"]:
        reported.append(status["result"]["model"])
    on_selection = extra_env_figures(session, chosen, env_ids, held_out=False)
    on_report = extra_env_figures(session, reported, env_ids, held_out=True)
    status["extra_eval_envs"] = env_ids
    for it in iterations:
        model = it["chosen_model"]
        it["extra_envs"] = None if model is None else on_selection[model]
    for member in members:
        member["extra_envs"] = None if member["model"] is None else on_report[member["model"]]
    if status["result"]:
        status["result"] = {**status["result"], "extra_envs": on_report[status["result"]["model"]]}


def extra_env_figures(
    session: Session, model_ids: list[int], env_ids: list[str], *, held_out: bool
) -> dict[int, dict[str, dict[str, Any]]]:
    """Per model and env: `return_mean` (the env's own return) and `fall_rate` (the share of
    episodes that ended by failure) over its `episodes` stored episodes there, and which
    (`purpose`): its selection episodes, or with `held_out` its report episodes wherever it has
    some (a model of R still waiting for its report keeps its selection episodes). A model
    without an episode on an env (a cost-table demonstrator) has `episodes` 0 and None."""
    purposes = [EpisodePurpose.SELECTION] + ([EpisodePurpose.REPORT] if held_out else [])
    figures = {m: {env_id: dict(_NO_EPISODES) for env_id in env_ids} for m in model_ids}
    for env_id in env_ids:
        for purpose in purposes:  # report episodes, read last, replace the selection ones
            tables = repo.episodes_of(session, model_ids, env_id, purpose=purpose).by_model()
            for model_id, table in tables.items():
                figures[model_id][env_id] = {
                    "purpose": purpose.value,
                    "episodes": len(table),
                    "return_mean": float(table.returns.mean()),
                    "fall_rate": float(table.failed.mean()),
                }
    return figures


_NO_EPISODES: dict[str, Any] = {
    "purpose": None,
    "episodes": 0,
    "return_mean": None,
    "fall_rate": None,
}


def iteration_status(it: Iteration) -> IterationStatus:
    """One iteration of `status RUN_ID --json`: selection figures, and the held-out report."""
    return {
        "index": it.index,
        "state": it.state,
        "weights": it.weights,
        "alphas": it.alphas,
        "eta": it.eta,
        "support_counts": it.support_counts,
        "gamma": it.gamma,
        "gamma_exact": it.gamma_exact,
        "gamma_strict": it.gamma_strict,
        "gamma_per_feature": it.gamma_per_feature,
        "mixture_gamma": it.mixture_gamma,
        # sequential selection (ALGORITHM.md 7.2): what best-so-far and the stop rule read
        "confident_gamma": it.confident_gamma,
        "selection_episodes": it.selection_episodes,
        "chosen_episodes": it.chosen_episodes,
        "subdominance": it.subdominance,
        "chosen_subdominance": it.chosen_subdominance,
        # held-out (ALGORITHM.md section 7.1): never read by any decision
        "report_episodes": it.report_episodes,
        "report_gamma": it.report_gamma,
        "report_gamma_exact": it.report_gamma_exact,
        "report_gamma_strict": it.report_gamma_strict,
        "report_gamma_per_feature": it.report_gamma_per_feature,
        "report_return_mean": it.report_return_mean,
        "learner_features": it.learner_features,
        "chosen_model": it.chosen_model_id,
        "chosen_candidate": it.chosen_candidate,
        "chosen_return": it.chosen_return,
        "return_mean": it.return_mean,
        "return_iqm": it.return_iqm,
        "weights_next": it.weights_next,
        "alphas_next": it.alphas_next,
        "best_model": it.best_model_id,
    }


def runs_overview(session: Session) -> list[dict[str, Any]]:
    """The `status` table (and `status --json` without a run): one row per run, by id."""
    rows = []
    for run in repo.list_runs(session):
        updated = [it for it in run.iterations if it.state == IterationState.UPDATED]
        last = updated[-1] if updated else None
        rows.append(
            {
                "id": run.id,
                "name": run.name,
                "state": run.state,
                "env_id": run.env_id,
                "iterations": f"{len(updated)}/{run.config.get('iterations')}",
                "gamma": last.gamma if last else None,
                "best_model": run.best_model_id,
                "created_at": run.created_at.isoformat(timespec="seconds"),
            }
        )
    return rows


def pool_at(session: Session, run_id: int, iteration: int | None) -> list[dict[str, Any]]:
    """The working set D as it stood after `iteration` (-1: the initial pool; None: now), each
    member with its kind (`novice`, `learner`, or a demonstrator's kind) and its source: the
    file a demonstrator came from and its sha256, else the model's artifact and hash.

    `IterationNotFoundError` for an iteration the run does not have: its pool would silently be
    today's."""
    names = _member_names(repo.get_run(session, run_id))
    if iteration is not None and iteration != -1:
        last = repo.last_iteration(session, run_id)
        if last is None or not 0 <= iteration <= last.index:
            has = f"iterations 0 to {last.index}" if last is not None else "no iteration yet"
            raise repo.IterationNotFoundError(
                f"run {run_id} has no iteration {iteration}: it has {has} (-1: the initial pool)"
            )
    members = repo.pool_members(session, run_id, after_iteration=iteration)
    models = repo.models_by_id(session, [m.model_id for m in members])
    reasons = repo.join_reasons(session, run_id)
    demonstrators = {d.model_id: d for d in repo.demonstrators_of(session, run_id)}
    return [
        {
            "rank": m.member_rank,
            "model": m.model_id,
            "origin": models[m.model_id].origin,
            **_provenance(models[m.model_id], demonstrators.get(m.model_id)),
            "name": names[m.member_rank] if m.member_rank < len(names) else None,
            "joined": reasons.get(m.model_id, ""),
            "weights": models[m.model_id].weights,
            "timesteps": models[m.model_id].timesteps,
            "features": models[m.model_id].features,
            "return": models[m.model_id].return_mean,
        }
        for m in members
    ]


_KIND_OF_ORIGIN = {ModelOrigin.POOL: "novice", ModelOrigin.CANDIDATE: "learner"}


def _provenance(model: Model | None, demonstrator: Demonstrator | None) -> dict[str, Any]:
    """What a pool member is and where it came from (`kind`, `source`, `hash`)."""
    if demonstrator is not None:
        return {
            "kind": demonstrator.kind,
            "source": demonstrator.source,
            "hash": demonstrator.source_hash,
        }
    if model is None:
        return {"kind": "novice", "source": None, "hash": None}
    return {
        "kind": _KIND_OF_ORIGIN.get(model.origin, str(model.origin)),
        "source": model.artifact_path,
        "hash": model.artifact_hash,
    }


def _member_names(run: Run) -> list[str]:
    """The names of R's members by rank, from the run's config (novices, then demonstrators)."""
    pool = run.config["pool"]
    return [n["name"] for n in pool["novices"]] + [d["name"] for d in pool.get("demonstrators", [])]


def reference_pool(session: Session, run: Run) -> list[dict[str, Any]]:
    """R as configured, by member rank, from the run's creation on (`status --json`'s `pool`):
    each member's name, kind, model (None while a novice is not trained yet) and source."""
    names = _member_names(run)
    jobs = repo.jobs_of(session, run.id, kind=JobKind.POOL, iteration=-1)
    ranked: dict[int, int | None] = {j.slot: j.model_id for j in jobs}
    demonstrators = {d.rank: d for d in repo.demonstrators_of(session, run.id)}
    ranked |= {rank: d.model_id for rank, d in demonstrators.items()}
    models = repo.models_by_id(session, [m for m in ranked.values() if m is not None])
    rows = []
    for rank, name in enumerate(names):
        model_id = ranked.get(rank)
        model = None if model_id is None else models.get(model_id)
        row = _provenance(model, demonstrators.get(rank))
        rows.append({"rank": rank, "name": name, "model": model_id, **row})
    return rows


def candidate_features(session: Session, run_id: int) -> list[dict[str, Any]]:
    """Per iteration, every done candidate's features and return (for the plot's bands)."""
    return [
        {
            "iteration": c.iteration,
            "candidate": c.slot,
            "features": c.features,
            "return": c.return_mean,
            "chosen": c.chosen,
        }
        for c in repo.done_candidates(session, run_id)
    ]


def pareto_points(session: Session, run_id: int) -> dict[str, Any]:
    """What `plot --pareto` draws: each updated iteration's chosen learner and each member of R
    as mean normalised costs on F (`features`: {name: value}), with the run's `features`,
    `best_model` and `tol` (`minsub.dominance_tol`, the slack of gamma's weak dominance).

    Every point is a mean over the same seeds (common random numbers: on the cursor env the
    first report seeds alone move a model's effort by a third). `episodes` says which:
    `report` (held out, ALGORITHM.md section 7.1) when every one of these models has report
    episodes, each then over the first `episode_count` of them, the count they all have
    (`report_episodes`: what each iteration's report gamma compares); else `selection`, the
    stored `models.features` over the `eval_episodes` selection seeds (a run with
    `report_episodes = 0`, or one whose latest report is still running). A learner is its
    chosen model, with its own features: under `combine = mean` the mixture drove the update."""
    run = repo.get_run(session, run_id)
    chosen = [
        (it.index, it.chosen_model_id)
        for it in run.iterations
        if it.state == IterationState.UPDATED and it.chosen_model_id is not None
    ]
    members = pool_at(session, run_id, -1)
    models = repo.models_by_id(session, [model for _, model in chosen])
    learners = [
        {"iteration": index, "model": model, "features": models[model].features}
        for index, model in chosen
    ]
    reference = [
        {"rank": m["rank"], "name": m["name"], "model": m["model"], "features": m["features"]}
        for m in members
    ]
    points = learners + reference
    held_out = _report_means(session, run, [p["model"] for p in points]) if learners else None
    count = run.config["eval_episodes"]
    if held_out is not None:
        count, means = held_out
        for point in points:
            point["features"] = means[point["model"]]
    return {
        "run": run.id,
        "env_id": run.env_id,
        "features": list(run.features),
        "episodes": "selection" if held_out is None else "report",
        "episode_count": count,
        "tol": run.config["minsub"]["dominance_tol"],
        "best_model": run.best_model_id,
        "learners": learners,
        "reference": reference,
    }


def _report_means(
    session: Session, run: Run, model_ids: list[int]
) -> tuple[int, dict[int, dict[str, float]]] | None:
    """The number n of report episodes every one of `model_ids` has on the run's env, and each
    model's mean normalised features over its first n (report seed indices 0 to n - 1, the
    same seeds for all); None when one of them has none."""
    if not run.config.get("report_episodes"):  # only the result among the learners has any
        return None
    # Imported here: the feature space needs the env's adapter (gymnasium), which no other
    # reading command loads.
    from orchestrator.config import ExperimentConfig
    from orchestrator.features import FeatureStore

    store = FeatureStore.of_run(run, ExperimentConfig.model_validate(run.config))
    reports = store.report(session, model_ids)
    if set(model_ids) - set(reports):
        return None
    common = min(len(table) for _, table in reports.values())
    return common, {
        m: store.space.as_dict(features[table.seed_index < common].mean(axis=0))
        for m, (features, table) in reports.items()
    }


def updated_iterations(status: RunStatus) -> list[IterationStatus]:
    """The iterations of a `run_status` object whose update is written, in order."""
    return [it for it in status["iterations"] if it["state"] == IterationState.UPDATED]


def run_summary(status: RunStatus) -> dict[str, Any]:
    """One run (a `run_status` object) in a row: its state, how many iterations are updated, the
    best model with its iteration, gamma and return (the best learner need not be the last),
    the last iteration's gamma and return (all on selection episodes), and the result's
    held-out report gamma and return; None where there is no such iteration or result."""
    done = updated_iterations(status)
    best = next((it for it in done if it["chosen_model"] == status["best_model"]), None)
    last = done[-1] if done else None
    result = status["result"]
    return {
        "run": status["id"],
        "state": status["state"],
        "iterations": len(done),
        "best_model": status["best_model"],
        "best_iteration": best["index"] if best else None,
        "best_gamma": best["gamma"] if best else None,
        "best_return": best["chosen_return"] if best else None,
        "last_gamma": last["gamma"] if last else None,
        "last_return": last["chosen_return"] if last else None,
        "report_gamma": result["report_gamma"] if result else None,
        "report_return": result["report_return_mean"] if result else None,
        "reused_jobs": status["reused_jobs"],
    }


def report_text(index: int, report: Mapping[str, Any]) -> str:
    """One line for people: iteration `index`'s held-out report beside its selection gamma."""
    return (
        f"held-out report of iteration {index} ({report['report_episodes']} episodes): "
        f"gamma {report['report_gamma']:.3f} (selection {report['gamma']:.3f}), "
        f"return {report['report_return_mean']:.1f}"
    )


def result_text(result: dict[str, Any]) -> str:
    """One line for people: the run's result on its final held-out report episodes."""
    low, high = result["report_return_ci95"]
    fall_low, fall_high = result["report_fall_rate_ci95"]
    kind = {"final_retrain": "final retraining, ", "best_so_far": "best so far, "}.get(
        result.get("kind", ""), ""
    )
    return (
        f"result: model {result['model']} ({kind}iteration {result['iteration']}) on "
        f"{result['report_episodes']} held-out episodes: gamma {result['report_gamma']:.3f} "
        f"(exact {result['report_gamma_exact']:.3f}, strict {result['report_gamma_strict']:.3f}; "
        f"selection {result['selection_gamma']:.3f}), return {result['report_return_mean']:.1f} "
        f"[95% CI {low:.1f}, {high:.1f}], fall rate {result['report_fall_rate']:.2f} "
        f"[{fall_low:.2f}, {fall_high:.2f}]"
    )
