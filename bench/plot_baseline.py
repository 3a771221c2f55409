"""The env's own return against total environment steps: a MinSub run beside plain PPO.

x is the run's cumulative environment steps (every novice and every candidate of iterations up
to t, reused trainings included: they are part of what the run needed), y the return of
iteration t's chosen learner and of the best novice; the plain-PPO curve comes from
`bench/plain_ppo.py`'s JSON (one training on the default reward, evaluated on the same seeds).
It also prints, as markdown, plain PPO's gamma at each of its evaluations against the run's own
reference pool R, with the run's features and scales (models mode: mean feature vectors,
ALGORITHM.md section 7), beside each iteration's learner.

    python bench/plot_baseline.py --db results.db --run 13 --ppo docs/data/plain_ppo.json \\
        -o docs/img/baseline.png
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from sqlalchemy import func, select

from db import repository as repo
from db.engine import make_readonly_engine, session_scope
from db.models import Iteration, Job, Model, Run
from db.repository import EpisodeTable, cost_matrix
from db.states import IterationState, ModelOrigin
from minsub_core import dominance, dominance_per_feature
from orchestrator.config import ExperimentConfig
from orchestrator.features import FeatureSpace
from workers.envs import adapter_for

HORIZON = 1600  # BipedalWalker-v3's time limit


def as_table(point: dict[str, Any]) -> EpisodeTable:
    """The episodes of one plain-PPO evaluation, as the run's episodes are read."""
    n = len(point["lengths"])
    components, costs = cost_matrix(point["episode_costs"])
    return EpisodeTable(
        model_ids=np.zeros(n, dtype=np.int64),
        seed_index=np.arange(n, dtype=np.int64),
        lengths=np.array(point["lengths"], dtype=np.int64),
        horizons=np.full(n, HORIZON, dtype=np.int64),
        failed=np.array([o == "failure" for o in point["outcomes"]], dtype=bool),
        returns=np.full(n, point["return_mean"]),
        components=components,
        costs=costs,
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--db", default="minsub.db")
    parser.add_argument("--run", type=int, default=1)
    parser.add_argument("--ppo", type=Path, required=True)
    parser.add_argument("-o", "--output", type=Path, default=Path("baseline.png"))
    args = parser.parse_args()
    with session_scope(make_readonly_engine(args.db)) as s:
        steps_of = dict(
            s.execute(
                select(Job.iteration, func.sum(Model.timesteps))
                .join(Model, Model.id == Job.model_id)
                .where(Job.run_id == args.run)
                .group_by(Job.iteration)
            ).all()
        )
        pool_steps = int(steps_of.get(-1, 0))
        best_novice = s.scalar(
            select(func.max(Model.return_mean)).where(
                Model.run_id == args.run, Model.origin == ModelOrigin.POOL
            )
        )
        rows = s.execute(
            select(Iteration.index, Iteration.chosen_return, Iteration.gamma)
            .where(Iteration.run_id == args.run, Iteration.state == IterationState.UPDATED)
            .order_by(Iteration.index)
        ).all()
        run = s.get(Run, args.run)
        assert run is not None and run.scales is not None
        config = ExperimentConfig.model_validate(run.config)
        adapter = adapter_for(run.env_id)
        space = FeatureSpace(
            adapter.components,
            tuple(run.features),
            adapter.rate_components,
            config.pad,
            tuple(run.scales),
        )
        novices = [m.model_id for m in repo.reference_members(s, args.run)]
        tables = repo.episodes_of(s, novices, run.env_id).by_model()
        reference = np.array([space.normalised(tables[m]).mean(axis=0) for m in novices])
    if best_novice is None or not rows:
        raise SystemExit(f"run {args.run} has no evaluated pool or no finished iteration")
    xs: list[int] = []
    ys: list[float] = []
    total = pool_steps
    print("| MinSub run: iteration | total steps | learner return | gamma |")
    print("|--:|--:|--:|--:|")
    for index, chosen_return, gamma in rows:
        total += int(steps_of.get(index, 0))
        xs.append(total)
        ys.append(float("nan") if chosen_return is None else chosen_return)
        print(f"| {index} | {total:,} | {chosen_return:.1f} | {gamma:.2f} |")
    ppo = json.loads(args.ppo.read_text())["points"]
    tol = config.minsub.dominance_tol
    print(f"\n| plain PPO: steps | return | falls | gamma | gamma_k ({' / '.join(run.features)}) |")
    print("|--:|--:|--:|--:|---|")
    for point in ppo:
        learner = space.normalised(as_table(point)).mean(axis=0)
        per = dominance_per_feature(learner, reference, tol=tol)
        print(
            f"| {point['timesteps']:,} | {point['return_mean']:.1f} "
            f"| {point['outcomes'].count('failure')}/{len(point['outcomes'])} "
            f"| {dominance(learner, reference, tol=tol):.2f} "
            f"| {' / '.join(f'{g:.2f}' for g in per)} |"
        )
    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    ax.plot(
        [p["timesteps"] for p in ppo],
        [p["return_mean"] for p in ppo],
        "s-",
        label="plain PPO, default reward",
    )
    ax.plot(xs, ys, "o-", label=f"MinSub run {args.run}: chosen learner")
    ax.axhline(best_novice, color="gray", ls=":", label=f"best novice ({best_novice:.1f})")
    ax.axvline(pool_steps, color="gray", ls="--", lw=0.8)
    ax.set_xlabel("environment steps (the run's total so far)")
    ax.set_ylabel("env return, mean of 5 common seeds")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    args.output.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.output, dpi=110)
    print(f"wrote {args.output}: run {args.run} total {total} steps, plain PPO {len(ppo)} points")


if __name__ == "__main__":
    main()
