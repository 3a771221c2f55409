"""The numbers and figures of docs/RESULTS.md, from the campaign's database (results/campaign.py).

    python results/figures.py --db results/results.db --img docs/img --data docs/data/results.json

Reads only: the runs named by the campaign's steps (`minsub/seed=N`, `ppo/seed=N`, ...), each
number from the held-out report episodes (ALGORITHM.md section 7.1), through the product's own
feature code (`FeatureStore`, `summarise_result`), so a figure here is what `status` would say.
Steps that are not done yet are left out and listed under `missing`.

Across seeds: the interquartile mean with a 95 % percentile-bootstrap interval over the seeds
(what rliable's stratified bootstrap reduces to with one task; rliable 1.2.0 itself does not run
against this machine's arch and pandas, docs/DESIGN-NOTES.md).
"""

from __future__ import annotations

import argparse
import json
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from sqlalchemy import Engine, func, select
from sqlalchemy.orm import Session

from db.models import Iteration, Job, Model, Run
from db.states import JobKind, JobState, ModelOrigin, RunState
from orchestrator.across_seeds import iqm_ci
from orchestrator.config import ExperimentConfig
from orchestrator.features import FeatureStore
from orchestrator.recording import held_out_result

HARDCORE = "BipedalWalkerHardcore-v3"
ARMS = ("minsub", "ppo", "frozen", "final-weights", "experts", "minsub-s4")
EXPERTS = ("default", "fast", "frugal")


@dataclass(frozen=True)
class StoredRun:
    run: Run
    config: ExperimentConfig

    @property
    def store(self) -> FeatureStore:
        return FeatureStore.of_run(self.run, self.config)


def done_runs(session: Session) -> dict[str, StoredRun]:
    """The latest done run of each name."""
    found: dict[str, StoredRun] = {}
    for run in session.scalars(select(Run).where(Run.state == RunState.DONE).order_by(Run.id)):
        if run.name:
            found[run.name] = StoredRun(run, ExperimentConfig.model_validate(run.config))
    return found


def env_steps(session: Session, run_id: int) -> tuple[int, dict[int, int]]:
    """The pool's environment steps and, per iteration, the steps up to its end (pool included):
    every training of the run, whether it trained here or was reused. An imported demonstrator
    (`sb3`) was trained elsewhere, on steps the run does not know (its zip's `num_timesteps`
    counts only the last `learn` call): it adds none."""
    rows = session.execute(
        select(Job.kind, Job.iteration, func.sum(Model.timesteps))
        .join(Model, Model.id == Job.model_id)
        .where(Job.run_id == run_id, Job.state == JobState.DONE)
        .where(Job.kind.in_([JobKind.POOL, JobKind.CANDIDATE]))
        .where(Model.origin.in_([ModelOrigin.POOL, ModelOrigin.CANDIDATE]))
        .group_by(Job.kind, Job.iteration)
    ).all()
    pool = sum(int(n) for kind, _, n in rows if kind == JobKind.POOL)
    per_iteration = {int(t): int(n) for kind, t, n in rows if kind == JobKind.CANDIDATE}
    cumulative, total = {}, pool
    for t in sorted(per_iteration):
        total += per_iteration[t]
        cumulative[t] = total
    return pool, cumulative


def learner_steps(session: Session, stored: StoredRun) -> dict[int, int]:
    """Per iteration, the environment steps behind its learner: the pool's and the candidates'
    for MinSub, whose learner grows out of the pool; the candidates' alone for a chain (plain
    PPO, an expert: one candidate from scratch, w frozen), whose pool only scores it."""
    pool, steps = env_steps(session, stored.run.id)
    if is_chain(stored.config):
        return {t: n - pool for t, n in steps.items()}
    return steps


def is_chain(config: ExperimentConfig) -> bool:
    """A degenerate run of results/campaign.py: one PPO training checkpointed per iteration."""
    return (
        config.candidates == 1
        and config.minsub.eta0 == 0
        and config.initial_learner == "scratch"
        and not config.augmentation
    )


def curve(session: Session, stored: StoredRun) -> list[dict[str, Any]]:
    """Per iteration: environment steps so far, and its chosen learner's held-out report."""
    steps = learner_steps(session, stored)
    iterations = session.scalars(
        select(Iteration).where(Iteration.run_id == stored.run.id).order_by(Iteration.index)
    )
    return [
        {
            "iteration": it.index,
            "env_steps": steps.get(it.index),
            "report_return": it.report_return_mean,
            "report_gamma": it.report_gamma,
            "selection_gamma": it.gamma,
            "selection_return": it.chosen_return,
        }
        for it in iterations
        if it.report_return_mean is not None
    ]


def final_weights(session: Session, run_id: int) -> dict[str, float] | None:
    """The run's last update's `w_t+1` (control (b) trains under it), None before any update."""
    return session.scalars(
        select(Iteration.weights_next)
        .where(Iteration.run_id == run_id, Iteration.weights_next.is_not(None))
        .order_by(Iteration.index.desc())
        .limit(1)
    ).first()


def result_against(
    session: Session, model_id: int, pool: StoredRun, *, env_id: str | None = None
) -> dict[str, Any] | None:
    """`model_id`'s report episodes against `pool`'s R, in `pool`'s units, on `env_id` (default
    the run's env): the `result` object of `status --json` for any model and pool."""
    base = pool.store
    store = base if env_id is None else FeatureStore(base.space, env_id, base.mode)
    return held_out_result(
        session,
        model_id,
        run_id=pool.run.id,
        config=pool.config,
        features=store,
        iteration=-1,
        selection_gamma=None,
    )


def _seed(name: str) -> int:
    match = re.search(r"seed=(\d+)$", name)
    assert match, name
    return int(match.group(1))


def campaign_numbers(engine: Engine) -> dict[str, Any]:
    """Every number of docs/RESULTS.md's questions 1 to 5."""
    with Session(engine) as session:
        runs = done_runs(session)
        out: dict[str, Any] = {"runs": {}, "missing": []}
        for name, stored in sorted(runs.items()):
            run = stored.run
            pool, _ = env_steps(session, run.id)
            entry: dict[str, Any] = {
                "id": run.id,
                "env_steps": max(learner_steps(session, stored).values(), default=pool),
                "pool_env_steps": pool,
                "w0": stored.config.minsub.initial_weights(run.features),
                "final_weights": final_weights(session, run.id),
                "cpu_hours": _cpu_hours(session, [run.id]),
                "result": run.result,
                "curve": curve(session, stored),
            }
            if run.best_model_id is not None and HARDCORE in stored.config.extra_eval_envs:
                entry["hardcore"] = result_against(
                    session, run.best_model_id, stored, env_id=HARDCORE
                )
            out["runs"][name] = entry
        out["arms"] = _arms(out["runs"])
        for other in ARMS[1:]:
            out[f"minsub_vs_{other}"] = _matched(out["runs"], other)
        out["experts_vs_novices"] = _cross(session, runs)
        out["variance"] = _variance(session, runs, out["runs"])
        out["cpu_hours"] = _cpu_hours(session, [s.run.id for s in runs.values()])
    return out


def _arms(runs: dict[str, Any]) -> dict[str, Any]:
    """Per arm, across its seeds: the result's report return and gamma, fall rate, steps to the
    first report gamma of 1."""
    arms: dict[str, Any] = {}
    for arm in ARMS:
        members = {_seed(n): r for n, r in runs.items() if n.startswith(f"{arm}/seed=")}
        if not members:
            continue
        results = {s: r["result"] for s, r in members.items() if r["result"]}
        first_one = {
            s: next((p["env_steps"] for p in r["curve"] if p["report_gamma"] == 1.0), None)
            for s, r in members.items()
        }
        arms[arm] = {
            "seeds": sorted(members),
            "curve": _arm_curve(members),
            "report_return": iqm_ci([r["report_return_mean"] for r in results.values()]),
            "report_gamma": {s: r["report_gamma"] for s, r in sorted(results.items())},
            "report_fall_rate": {s: r["report_fall_rate"] for s, r in sorted(results.items())},
            "env_steps": {s: r["env_steps"] for s, r in sorted(members.items())},
            "env_steps_to_report_gamma_1": first_one,
        }
    return arms


def _arm_curve(members: dict[int, Any]) -> list[dict[str, Any]]:
    """The arm's learning curve across seeds: at each environment-step count that two or more of
    its seeds' iterations share, the IQM of their held-out returns with its 95 % bootstrap
    interval (`n`: the seeds there). A seed whose checkpoints fall elsewhere (a plain-PPO chain
    on the budget of a MinSub run that stopped early) has its own curve only."""
    at: dict[int, list[float]] = {}
    for run in members.values():
        for point in run["curve"]:
            if point["env_steps"] is not None:
                at.setdefault(point["env_steps"], []).append(point["report_return"])
    return [
        {"env_steps": steps} | iqm_ci(returns)
        for steps, returns in sorted(at.items())
        if len(returns) >= 2
    ]


def _matched(runs: dict[str, Any], other: str) -> dict[str, Any]:
    """MinSub against arm `other` on the run seeds both have done: each arm's IQM of the result's
    report return over those seeds (the arms' own IQMs in `arms` may cover different seeds)."""
    returns = {
        arm: {
            _seed(n): r["result"]["report_return_mean"]
            for n, r in runs.items()
            if n.startswith(f"{arm}/seed=") and r["result"]
        }
        for arm in ("minsub", other)
    }
    seeds = sorted(set(returns["minsub"]) & set(returns[other]))
    if not seeds:
        return {"seeds": []}
    return {"seeds": seeds} | {
        arm: iqm_ci([values[s] for s in seeds]) for arm, values in returns.items()
    }


def _cross(session: Session, runs: dict[str, StoredRun]) -> list[dict[str, Any]]:
    """Question 3: each result model against the other pool (same run seed: same report seeds)."""
    rows = []
    for seed in range(5):
        novices, experts = runs.get(f"minsub/seed={seed}"), runs.get(f"experts/seed={seed}")
        if novices is None or experts is None:
            continue
        for learner, pool in ((novices, experts), (experts, novices)):
            model = learner.run.best_model_id
            if model is None:
                continue
            against = result_against(session, model, pool)
            rows.append(
                {
                    "seed": seed,
                    "learner_of": learner.run.name,
                    "against_pool_of": pool.run.name,
                    "report_gamma": None if against is None else against["report_gamma"],
                }
            )
    return rows


def _variance(
    session: Session, runs: dict[str, StoredRun], numbers: dict[str, Any]
) -> dict[str, Any]:
    """Question 5: does choosing among S candidates per iteration tame PPO's variance?

    `across_seeds`: per arm, the spread over run seeds of the result's held-out return (report
    episodes). `candidates`: per MinSub iteration, over run seeds, the selection returns of every
    single candidate against those of the chosen learner (selection episodes: the ones that chose
    it, so the chosen one's level is biased upwards, its spread less so); `candidates_s4` the
    same for the runs with S = 4 candidates per iteration."""
    across = {}
    for arm in ARMS:
        values = [
            r["result"]["report_return_mean"]
            for n, r in sorted(numbers.items())
            if n.startswith(f"{arm}/seed=") and r["result"]
        ]
        if values:
            x = np.asarray(values)
            across[arm] = {
                "n": len(x),
                "std": float(x.std(ddof=1)) if len(x) > 1 else None,
                "min": float(x.min()),
                "max": float(x.max()),
            }
    candidates, points = _candidate_spread(session, runs, "minsub")
    s4, s4_points = _candidate_spread(session, runs, "minsub-s4")
    return {
        "across_seeds": across,
        "candidates": candidates,
        "points": points,
        "candidates_s4": s4,
        "points_s4": s4_points,
    }


def _candidate_spread(
    session: Session, runs: dict[str, StoredRun], arm: str
) -> tuple[dict[int, Any], dict[int, dict[str, list[float]]]]:
    """Per iteration, over the arm's run seeds: the selection returns of every single candidate
    and of the chosen learners, as statistics and as the points themselves."""
    per_iteration: dict[int, dict[str, list[float]]] = {}
    for name, stored in sorted(runs.items()):
        if not name.startswith(f"{arm}/seed="):
            continue
        rows = session.execute(
            select(Job.iteration, Model.id, Model.return_mean)
            .join(Model, Model.id == Job.model_id)
            .where(Job.run_id == stored.run.id, Job.kind == JobKind.CANDIDATE)
            .where(Job.state == JobState.DONE)
        ).all()
        chosen = dict(
            session.execute(
                select(Iteration.index, Iteration.chosen_model_id).where(
                    Iteration.run_id == stored.run.id
                )
            ).all()
        )
        for t, model_id, ret in rows:
            if ret is None:  # not described: a run without feature scales yet
                continue
            entry = per_iteration.setdefault(int(t), {"candidates": [], "chosen": []})
            entry["candidates"].append(float(ret))
            if chosen.get(t) == model_id:
                entry["chosen"].append(float(ret))
    candidates = {
        t: {
            what: {
                "n": len(v),
                "mean": float(np.mean(v)),
                "std": float(np.std(v, ddof=1)) if len(v) > 1 else None,
                "min": float(np.min(v)),
            }
            for what, v in entry.items()
            if v
        }
        for t, entry in sorted(per_iteration.items())
    }
    return candidates, per_iteration


def _cpu_hours(session: Session, run_ids: list[int]) -> float:
    """Worker hours of every job these runs ran themselves (reused jobs cost nothing)."""
    jobs = session.scalars(
        select(Job).where(
            Job.run_id.in_(run_ids), Job.reused_job_id.is_(None), Job.state == JobState.DONE
        )
    )
    seconds = sum(
        (j.worker_finished_at - j.worker_started_at).total_seconds()
        for j in jobs
        if j.worker_started_at and j.worker_finished_at
    )
    return seconds / 3600


ARM_STYLE = {
    "minsub": ("MinSub", "tab:blue"),
    "ppo": ("plain PPO", "tab:orange"),
    "frozen": ("MinSub, w frozen at w0", "tab:green"),
    "final-weights": ("PPO on MinSub's final w", "tab:red"),
    "experts": ("MinSub, expert pool", "tab:purple"),
    "minsub-s4": ("MinSub, S = 4", "tab:brown"),
}


def plot_all(numbers: dict[str, Any], img: Path) -> list[Path]:
    """The figures of docs/RESULTS.md from `campaign_numbers`' output; returns the files."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    img.mkdir(parents=True, exist_ok=True)
    made = [
        _curves_figure(plt, numbers, img),
        _per_seed_figure(plt, numbers, img),
        _variance_figure(plt, numbers, img),
    ]
    return [path for path in made if path is not None]


def _curves_figure(plt: Any, numbers: dict[str, Any], img: Path) -> Path:
    runs = numbers["runs"]
    # Learning curves: per arm the IQM over seeds of each iteration's held-out return, its 95 %
    # bootstrap band, and each seed's own curve faintly.
    fig, ax = plt.subplots(figsize=(8, 4.5))
    for arm, (label, colour) in ARM_STYLE.items():
        for run in (r for n, r in sorted(runs.items()) if n.startswith(arm + "/")):
            points = [p for p in run["curve"] if p["env_steps"] is not None]
            ax.plot(
                [p["env_steps"] / 1e6 for p in points],
                [p["report_return"] for p in points],
                color=colour,
                alpha=0.25,
                linewidth=0.8,
            )
        band = numbers["arms"].get(arm, {}).get("curve", [])
        if band:
            xs = [p["env_steps"] / 1e6 for p in band]
            seeds = max(p["n"] for p in band)
            ax.plot(
                xs,
                [p["iqm"] for p in band],
                color=colour,
                marker=".",
                label=f"{label} ({seeds} seeds)",
            )
            ax.fill_between(
                xs,
                [p["ci95"][0] for p in band],
                [p["ci95"][1] for p in band],
                color=colour,
                alpha=0.15,
            )
    _label(
        ax,
        "environment steps (millions; with the novices' 0.61 M, without the experts' 3.07 M)",
        "held-out return of the iteration's learner",
        "BipedalWalker-v3: IQM over run seeds, 95 % band, each seed faint (20 episodes a point)",
    )
    return _save(fig, img / "results_curves.png")


def _per_seed_figure(plt: Any, numbers: dict[str, Any], img: Path) -> Path:
    runs = numbers["runs"]
    # Per seed: the result's held-out gamma and return, and its Hardcore return, per arm.
    panels = (
        ("report_gamma", "held-out gamma of the result", None),
        ("report_return_mean", "held-out return of the result (95 % CI)", None),
        ("report_return_mean", "Hardcore-v3 return, zero-shot (95 % CI)", "hardcore"),
    )
    fig, axes = plt.subplots(1, 3, figsize=(14, 4.4), layout="constrained")
    arms = [a for a in ARM_STYLE if any(n.startswith(a + "/") for n in runs)]
    for ax, (key, title, where) in zip(axes, panels, strict=True):
        for j, arm in enumerate(arms):
            label, colour = ARM_STYLE[arm]
            members = sorted((_seed(n), r) for n, r in runs.items() if n.startswith(arm + "/"))
            shown = [(r.get(where) if where else r["result"]) or {} for _, r in members]
            values = [x.get(key) or 0.0 for x in shown]
            cis = [x.get("report_return_ci95") for x in shown]
            yerr = None  # a return's 95 % interval, where every seed of the arm has one
            if key == "report_return_mean" and None not in cis:
                low, high = np.array(cis, dtype=float).T
                yerr = np.array([values - low, high - values])
            xs = [s + (j - (len(arms) - 1) / 2) * 0.8 / len(arms) for s, _ in members]
            ax.bar(
                xs, values, width=0.8 / len(arms), color=colour, label=label, yerr=yerr, capsize=2
            )
        ax.set_xticks(sorted({_seed(n) for n in runs if n.split("/")[0] in arms}))
        ax.set_xlabel("run seed")
        ax.set_title(title)
        ax.grid(alpha=0.3, axis="y")
    # Below the panels: six arms' entries would hide the bars.
    fig.legend(*axes[0].get_legend_handles_labels(), loc="outside lower center", ncol=len(arms))
    return _save(fig, img / "results_per_seed.png")


def _variance_figure(plt: Any, numbers: dict[str, Any], img: Path) -> Path | None:
    # Question 5: every MinSub candidate's selection return per iteration, and the chosen ones.
    variance = numbers["variance"]
    if not variance["points"]:
        return None
    fig, ax = plt.subplots(figsize=(7, 4))
    for points, s_label, shift, colours in (
        (variance["points"], "S = 2", -0.15, ("tab:gray", "tab:blue")),
        (variance["points_s4"], "S = 4", 0.15, ("tab:olive", "tab:brown")),
    ):
        for t, entry in sorted(points.items()):
            for what, colour, offset in zip(
                ("candidates", "chosen"), colours, (-0.05, 0.05), strict=True
            ):
                ys = entry[what]
                ax.scatter(
                    [int(t) + shift + offset] * len(ys),
                    ys,
                    color=colour,
                    s=14,
                    alpha=0.7,
                    label=f"{what}, {s_label}" if t == min(points) else None,
                )
    _label(
        ax,
        "iteration",
        "selection return (M episodes)",
        "MinSub runs: single candidates against the chosen learner, all seeds",
    )
    return _save(fig, img / "results_variance.png")


def _label(ax: Any, xlabel: str, ylabel: str, title: str) -> None:
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend()


def _save(fig: Any, path: Path) -> Path:
    if not fig.get_constrained_layout():
        fig.tight_layout()
    fig.savefig(path, dpi=110)
    import matplotlib.pyplot as plt

    plt.close(fig)
    return path


def read_only(db: Path) -> Engine:
    """An engine on a campaign's database that cannot write it (a committed file stays as it is),
    at the schema this code reads."""
    from db.engine import make_readonly_engine
    from db.schema import check_schema

    engine = make_readonly_engine(str(db))
    check_schema(engine, allow_empty=False, require_head=True)
    return engine


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--db", type=Path, default=Path("results/results.db"))
    parser.add_argument("--data", type=Path, default=Path("docs/data/results.json"))
    parser.add_argument("--img", type=Path, default=Path("docs/img"))
    args = parser.parse_args()
    numbers = campaign_numbers(read_only(args.db))
    args.data.write_text(json.dumps(numbers, indent=1, default=str) + "\n")
    figures = plot_all(numbers, args.img)
    print(f"{args.data}: {len(numbers['runs'])} runs; figures: {', '.join(map(str, figures))}")


if __name__ == "__main__":
    main()
