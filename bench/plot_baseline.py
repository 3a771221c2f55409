"""The env's own return against total environment steps: a MinSub run beside plain PPO.

x is the run's cumulative environment steps (every novice and every candidate of iterations up
to t, reused trainings included: they are part of what the run needed), y the return of
iteration t's chosen learner and of the best novice; the plain-PPO curve comes from
`bench/plain_ppo.py`'s JSON (one training on the default reward, evaluated on the same seeds).

    python bench/plot_baseline.py --db results.db --run 13 --ppo docs/data/plain_ppo.json \\
        -o docs/img/baseline.png
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
from sqlalchemy import func, select

from db.engine import make_readonly_engine, session_scope
from db.models import Iteration, Job, Model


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
                Model.run_id == args.run, Model.origin == "pool_init"
            )
        )
        rows = s.execute(
            select(Iteration.index, Iteration.chosen_return)
            .where(Iteration.run_id == args.run, Iteration.state == "updated")
            .order_by(Iteration.index)
        ).all()
    if best_novice is None or not rows:
        raise SystemExit(f"run {args.run} has no evaluated pool or no finished iteration")
    xs: list[int] = []
    ys: list[float] = []
    total = pool_steps
    for index, chosen_return in rows:
        total += int(steps_of.get(index, 0))
        xs.append(total)
        ys.append(float("nan") if chosen_return is None else chosen_return)
    ppo = json.loads(args.ppo.read_text())["points"]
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
