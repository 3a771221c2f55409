"""The second campaign's numbers (issue 26), from its database (`results/campaign.py`).

    python results/second_campaign.py --db /work/second/results.db  # docs/data, docs/img
    python results/second_campaign.py --db results/second.db --tables  # and RESULTS.md's rows

Reads only, like `figures.py`, whose readers it uses: every figure on the held-out report
episodes (100 per result), through the product's own feature code. Per arm and run seed, the
result's mean return and fall rate on BipedalWalker-v3 and, zero-shot, BipedalWalkerHardcore-v3,
and its report gamma against the seed's R (gammas compare only within one pool). Arms that are
not runs of their own: `ppo-last` and `ppo-best-return`, the plain-PPO chain's last checkpoint
and its best by mean return on the selection episodes every checkpoint has (the first
`eval_episodes`), beside `ppo`, the checkpoint the sequential rule picked; the same for
`td3-plain`.

Against MinSub, per arm, on the seeds both have (`orchestrator.across_seeds`): the paired
per-seed differences with a bootstrap interval, the exact Wilcoxon signed-rank and sign tests,
Holm's adjustment over the family of return comparisons on each env, and the seeds a paired
t-test would need to see a difference of the size seen. Per arm: the IQM over seeds with its
bootstrap interval, and the budget (training steps, selection and report episode steps,
worker-hours, each as the run would cost alone: reused trainings and shared episodes counted;
not the experts' own trainings, nor a clone's replay and fit: docs/DESIGN-NOTES.md).
The behaviour clones (`bc`, `bc-experts`) are the clone demonstrator of their vehicle run on
its report episodes against the source run's R; `experts_against_their_clone` pairs the
expert-pool MinSub with the experts' clone, `td3_against_plain_td3` the td3 run with plain TD3
(one seed: the differences, no test). Steps that are not done are left out and listed under
`missing`.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from sqlalchemy import Engine, and_, func, select
from sqlalchemy.orm import Session, aliased

sys.path.insert(0, str(Path(__file__).resolve().parent))  # `figures`, beside this file

from campaign import CLONE, second_steps
from figures import HARDCORE, StoredRun, done_runs, read_only, result_against

from db import repository as repo
from db.models import Episode, Iteration, Job, Model
from db.states import TRAINING_KINDS, EpisodePurpose, JobKind, JobState
from orchestrator.across_seeds import holm, iqm_ci, paired, seeds_needed

WALKER = "BipedalWalker-v3"
CHECKPOINT_ARMS = {"ppo", "td3-plain"}  # chains: the rule's pick, the last, the best return
COMPARED = (
    "ppo",
    "ppo-last",
    "ppo-best-return",
    "iteration-0",
    "frozen",
    "final-weights",
    "experts",
    "bc",
)
CLONES = {"bc": "minsub", "bc-experts": "experts"}
"""The clone arms and whose R each clones (`results/campaign.py`'s vehicle runs)."""
BOUGHT_WITH = {"final-weights": "minsub"}
"""Arms whose run uses what another run bought (the final weights), and that run's arm."""
ENV_KEYS = ((WALKER, "return"), (HARDCORE, "hardcore_return"))


def second_campaign_numbers(engine: Engine) -> dict[str, Any]:
    """Every number of the second campaign (module docstring)."""
    with Session(engine) as session:
        runs = done_runs(session)
        planned = [s.name for s in second_steps()]
        arms: dict[str, dict[int, dict[str, Any]]] = {}
        for name, stored in sorted(runs.items()):
            arm, _, seed = name.partition("/seed=")
            if not seed.isdigit() or name not in planned:
                continue
            if arm in CLONES:
                outcomes = _clone_outcome(session, stored, runs.get(f"{CLONES[arm]}/seed={seed}"))
            else:
                outcomes = _outcomes(session, stored, arm)
            for which, outcome in outcomes.items():
                if outcome is not None:
                    arms.setdefault(which, {})[int(seed)] = outcome
        return {
            "missing": [n for n in planned if n not in runs],
            "arms": {arm: _arm(session, runs, arm, per_seed) for arm, per_seed in arms.items()},
            "against_minsub": _against_minsub(arms),
            "experts_against_their_clone": _pair(arms, "experts", "bc-experts"),
            # One seed each: read the difference (a test of one pair says nothing).
            "td3_against_plain_td3": {
                other: _pair(arms, "td3", other)
                for other in ("td3-plain", "td3-plain-last", "td3-plain-best-return")
            },
            "pool_strength": _pool_strength(session, runs),
        }


def _clone_outcome(
    session: Session, vehicle: StoredRun, source: StoredRun | None
) -> dict[str, dict[str, Any] | None]:
    """The behaviour clone of `source`'s R (the demonstrator `CLONE` of its vehicle run) on its
    report episodes against `source`'s R: the arm `bc` (or `bc-experts`) of that seed."""
    clone = next(d for d in repo.demonstrators_of(session, vehicle.run.id) if d.name == CLONE)
    if source is None or clone.model_id is None:
        return {}
    outcome = _outcome(session, clone.model_id, source)
    arm = vehicle.run.name.partition("/seed=")[0]
    return {arm: None if outcome is None else outcome | {"run": vehicle.run.name}}


def _outcomes(session: Session, stored: StoredRun, arm: str) -> dict[str, dict[str, Any] | None]:
    """The run's result (and, for a chain, its last and best-return checkpoints) as outcomes."""
    if stored.run.best_model_id is None:
        return {}
    out = {arm: _outcome(session, stored.run.best_model_id, stored)}
    if arm in CHECKPOINT_ARMS:
        last, best = _last_and_best_return(session, stored)
        out[f"{arm}-last"] = _outcome(session, last, stored)
        out[f"{arm}-best-return"] = _outcome(session, best, stored)
    return out


def _outcome(session: Session, model_id: int, stored: StoredRun) -> dict[str, Any] | None:
    """`model_id` on its report episodes against `stored`'s R, on each env."""
    walker = result_against(session, model_id, stored)
    if walker is None:
        return None
    hardcore = (
        result_against(session, model_id, stored, env_id=HARDCORE)
        if HARDCORE in stored.config.extra_eval_envs
        else None
    )
    return {
        "run": stored.run.name,
        "model_id": model_id,
        "report_episodes": walker["report_episodes"],
        "return": walker["report_return_mean"],
        "return_ci95": walker["report_return_ci95"],
        "fall_rate": walker["report_fall_rate"],
        "gamma": walker["report_gamma"],
        "hardcore_return": None if hardcore is None else hardcore["report_return_mean"],
        "hardcore_fall_rate": None if hardcore is None else hardcore["report_fall_rate"],
    }


def _last_and_best_return(session: Session, stored: StoredRun) -> tuple[int, int]:
    """A chain's last checkpoint, and its checkpoint of the highest mean return on the first
    `eval_episodes` selection episodes (the ones every checkpoint has; ties: the earlier)."""
    chosen = session.execute(
        select(Iteration.index, Iteration.chosen_model_id)
        .where(Iteration.run_id == stored.run.id, Iteration.chosen_model_id.is_not(None))
        .order_by(Iteration.index)
    ).all()
    models = [int(m) for _, m in chosen]
    means = dict(
        session.execute(
            select(Episode.model_id, func.avg(Episode.env_return))
            .where(Episode.model_id.in_(models), Episode.env_id == stored.run.env_id)
            .where(Episode.purpose == EpisodePurpose.SELECTION)
            .where(Episode.seed_index < stored.config.eval_episodes)
            .group_by(Episode.model_id)
        ).all()
    )
    best = max(models, key=lambda m: (means[m], -models.index(m)))
    return models[-1], best


def _arm(
    session: Session, runs: dict[str, StoredRun], arm: str, per_seed: dict[int, dict[str, Any]]
) -> dict[str, Any]:
    budgets = {s: _budget(session, runs[o["run"]]) for s, o in sorted(per_seed.items())}
    hardcore = [o["hardcore_return"] for o in per_seed.values() if o["hardcore_return"] is not None]
    out: dict[str, Any] = {
        "seeds": sorted(per_seed),
        "per_seed": dict(sorted(per_seed.items())),
        "return_iqm": iqm_ci([o["return"] for o in per_seed.values()]),
        "hardcore_return_iqm": iqm_ci(hardcore) if hardcore else None,
        "budget_per_seed": budgets,
        "budget_mean": {
            key: sum(b[key] for b in budgets.values()) / len(budgets)
            for key in next(iter(budgets.values()))
        },
    }
    if arm in BOUGHT_WITH:
        # The weights it trains under cost the source run: as a recipe it costs both.
        sources = {s: runs.get(f"{BOUGHT_WITH[arm]}/seed={s}") for s in per_seed}
        out["source_budget_per_seed"] = {
            s: _budget(session, source) for s, source in sorted(sources.items()) if source
        }
    return out


def _budget(session: Session, stored: StoredRun) -> dict[str, float]:
    """What the run would cost alone: its trainings' steps (reused ones too; R's novices apart
    from the learners', which for MinSub grow out of R and for a chain do not), the selection and
    report episode steps of every model it evaluated (on every env), and its jobs' worker hours
    (a reused job: the hours of the job that ran it)."""
    run_id = stored.run.id
    models = select(Job.model_id).where(Job.run_id == run_id, Job.model_id.is_not(None))
    training = dict(
        session.execute(
            select(Job.kind, func.sum(Model.timesteps))
            .join(Job, Job.model_id == Model.id)
            .where(Job.run_id == run_id, Job.state == JobState.DONE, Job.kind.in_(TRAINING_KINDS))
            .group_by(Job.kind)
        ).all()
    )
    episodes = dict(
        session.execute(
            select(Episode.purpose, func.sum(Episode.length))
            .where(Episode.model_id.in_(models))
            .group_by(Episode.purpose)
        ).all()
    )
    ran = aliased(Job)
    seconds = 0.0
    for job, original in session.execute(
        select(Job, ran)
        .outerjoin(ran, and_(ran.id == Job.reused_job_id))
        .where(Job.run_id == run_id, Job.state == JobState.DONE)
    ).all():
        timed = original if original is not None else job
        if timed.worker_started_at and timed.worker_finished_at:
            seconds += (timed.worker_finished_at - timed.worker_started_at).total_seconds()
    return {
        "pool_training_steps": float(training.pop(JobKind.POOL, 0)),
        "learner_training_steps": float(sum(training.values())),
        "selection_episode_steps": float(episodes.get(EpisodePurpose.SELECTION, 0)),
        "report_episode_steps": float(episodes.get(EpisodePurpose.REPORT, 0)),
        "worker_hours": seconds / 3600,
    }


def _against_minsub(arms: dict[str, dict[int, dict[str, Any]]]) -> dict[str, Any]:
    """Each compared arm against MinSub, paired by seed (differences: MinSub minus the arm),
    with Holm's adjustment over each env's family of return comparisons."""
    out: dict[str, Any] = {"comparisons": {}}
    for env, key in ENV_KEYS:
        family: dict[str, Any] = {}
        for arm in COMPARED:
            comparison = paired(_values(arms, "minsub", key), _values(arms, arm, key))
            if comparison["n"]:
                comparison["seeds_needed"] = seeds_needed(comparison["differences"])
                family[arm] = comparison
        adjusted = holm({arm: c["wilcoxon_p"] for arm, c in family.items()})
        for arm, comparison in family.items():
            comparison["wilcoxon_p_holm"] = adjusted[arm]
        out["comparisons"][env] = family
    falls = {}
    for arm in COMPARED:
        a, b = _values(arms, "minsub", "fall_rate"), _values(arms, arm, "fall_rate")
        if set(a) & set(b):
            falls[arm] = paired(a, b)
    out["fall_rate"] = falls
    out["family_size"] = {env: len(family) for env, family in out["comparisons"].items()}
    return out


def _pair(arms: dict[str, dict[int, dict[str, Any]]], a: str, b: str) -> dict[str, Any]:
    """Arm `a` against arm `b` on each env's returns, paired by seed (`across_seeds.paired`)."""
    return {env: paired(_values(arms, a, key), _values(arms, b, key)) for env, key in ENV_KEYS}


def _values(arms: dict[str, dict[int, dict[str, Any]]], arm: str, key: str) -> dict[int, float]:
    """`arm`'s `key` (a return, a fall rate) per seed, where it has one."""
    return {s: o[key] for s, o in arms.get(arm, {}).items() if o[key] is not None}


def _pool_strength(session: Session, runs: dict[str, StoredRun]) -> dict[int, list[Any]]:
    """Per run seed, each member of the MinSub run's R on its report episodes."""
    out: dict[int, list[Any]] = {}
    for name, stored in sorted(runs.items()):
        arm, _, seed = name.partition("/seed=")
        if arm != "minsub" or not seed.isdigit():
            continue
        pool = stored.config.pool
        names = [n.name for n in pool.novices] + [d.name for d in pool.demonstrators]
        members = []
        for member in repo.reference_members(session, stored.run.id):
            result = result_against(session, member.model_id, stored)
            members.append(
                {
                    "name": names[member.member_rank],
                    "model_id": member.model_id,
                    "return": None if result is None else result["report_return_mean"],
                    "fall_rate": None if result is None else result["report_fall_rate"],
                }
            )
        out[int(seed)] = members
    return out


def plot_paired(numbers: dict[str, Any], path: Path) -> Path:
    """One panel per env: each compared arm's per-seed return differences (MinSub minus the
    arm) as points, their mean with its 95 % bootstrap interval, and how many seeds a paired
    t-test would need for a difference of that size."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    envs = numbers["against_minsub"]["comparisons"]
    fig, axes = plt.subplots(1, len(envs), figsize=(6 * len(envs), 4.5), squeeze=False)
    for ax, (env, family) in zip(axes[0], envs.items(), strict=True):
        arms = [a for a in COMPARED if a in family]
        for y, arm in enumerate(arms):
            c = family[arm]
            ax.scatter(c["differences"], [y] * c["n"], color="tab:gray", s=18, zorder=3)
            low, high = c["ci95"]
            ax.errorbar(c["mean"], y, xerr=[[c["mean"] - low], [high - c["mean"]]], fmt="D",
                        color="tab:blue", capsize=4, zorder=4)  # fmt: skip
            needed, p = c["seeds_needed"], c["wilcoxon_p"]
            shown = "-" if p is None else f"{p:.2f}"  # None: every difference is 0
            ax.annotate(f"n={c['n']}, p={shown}, needs {needed or '-'}",
                        (1.0, y), xycoords=("axes fraction", "data"), xytext=(4, 0),
                        textcoords="offset points", va="center", fontsize=8)  # fmt: skip
        ax.axvline(0, color="black", lw=0.8)
        ax.set_yticks(range(len(arms)), arms)
        ax.invert_yaxis()
        ax.set_xlabel("MinSub minus the arm: mean return on 100 report episodes")
        ax.set_title(env)
        ax.grid(alpha=0.3, axis="x")
    fig.tight_layout()
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return path


ENV_NAMES = {WALKER: WALKER, HARDCORE: "Hardcore, zero-shot"}
"""How docs/RESULTS.md's tables name the envs."""


def markdown_rows(numbers: dict[str, Any]) -> dict[str, list[str]]:
    """docs/RESULTS.md's rows of `numbers` (`second_campaign_numbers`, or its JSON read back):
    `paired`, MinSub against each arm on each env (mean difference [bootstrap], per seed,
    Wilcoxon p, sign p, Holm, seeds needed: `-` where it cannot be estimated), `arms`, per
    arm its IQMs, mean fall rate and mean budget per seed, and `per_seed`, per run seed the
    result of each of `PER_SEED_ARMS` (`-` where not done). tests/test_results.py checks that
    the docs hold them."""
    paired_rows = []
    for env, comparisons in numbers["against_minsub"]["comparisons"].items():
        for arm, c in comparisons.items():
            low, high = c["ci95"]
            per_seed = " ".join(f"{x:+.0f}" for x in c["differences"])
            needed = "-" if c["seeds_needed"] is None else c["seeds_needed"]
            paired_rows.append(
                f"| {ENV_NAMES[env]} | {arm} | {c['n']} | {c['mean']:+.1f} [{low:+.1f}, "
                f"{high:+.1f}] | {per_seed} | {c['wilcoxon_p']:.3f} | {c['sign_p']:.3f} | "
                f"{c['wilcoxon_p_holm']:.2f} | {needed} |"
            )
    arm_rows = []
    for arm, figures in sorted(numbers["arms"].items()):
        budgets = list(figures["budget_per_seed"].values())
        mean = {key: sum(b[key] for b in budgets) / len(budgets) for key in budgets[0]}
        seeds = list(figures["per_seed"].values())
        falls = sum(s["fall_rate"] for s in seeds) / len(seeds)
        walker, hardcore = figures["return_iqm"], figures["hardcore_return_iqm"]
        arm_rows.append(
            f"| {arm} | {len(seeds)} | {walker['iqm']:.1f} [{walker['ci95'][0]:.1f}, "
            f"{walker['ci95'][1]:.1f}] | {hardcore['iqm']:.1f} [{hardcore['ci95'][0]:.1f}, "
            f"{hardcore['ci95'][1]:.1f}] | {falls:.3f} | "
            f"{mean['pool_training_steps'] / 1e6:.2f} M + "
            f"{mean['learner_training_steps'] / 1e6:.2f} M | "
            f"{mean['selection_episode_steps'] / 1e6:.2f} M + "
            f"{mean['report_episode_steps'] / 1e6:.2f} M | {mean['worker_hours']:.2f} |"
        )
    per_seed_rows = []
    for seed in sorted(numbers["arms"]["minsub"]["per_seed"], key=int):
        cells = []
        for arm in PER_SEED_ARMS:
            x = numbers["arms"].get(arm, {}).get("per_seed", {}).get(seed)
            cells.append(
                "-"
                if x is None
                else f"{x['return']:.1f}, falls {x['fall_rate']:.2f}, gamma {x['gamma']:.2f}"
            )
        per_seed_rows.append(f"| {seed} | {' | '.join(cells)} |")
    return {"paired": paired_rows, "arms": arm_rows, "per_seed": per_seed_rows}


PER_SEED_ARMS = ("minsub", "ppo", "ppo-last", "iteration-0", "frozen", "final-weights", "bc")
"""The columns of docs/RESULTS.md's per-seed table (return, fall rate, held-out gamma)."""


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--db", type=Path, required=True)
    parser.add_argument("--data", type=Path, default=Path("docs/data/second_campaign.json"))
    parser.add_argument("--figure", type=Path, default=Path("docs/img/second_campaign_paired.png"))
    parser.add_argument(
        "--tables", action="store_true", help="also print docs/RESULTS.md's rows of the numbers"
    )
    args = parser.parse_args()
    numbers = second_campaign_numbers(read_only(args.db))
    if args.tables:
        for name, rows in markdown_rows(numbers).items():
            print(f"{name}:", *rows, sep="\n")
    args.data.write_text(json.dumps(numbers, indent=1, default=str) + "\n")
    figure = plot_paired(numbers, args.figure)
    print(f"{args.data}: {len(numbers['arms'])} arms; missing: {len(numbers['missing'])} steps")
    print(f"figure: {figure}")


if __name__ == "__main__":
    main()
