"""The result campaigns of docs/RESULTS.md, every run through launch/resume.

    python results/campaign.py --dir /work/second            # start, or continue after a stop
    python results/campaign.py --dir /work/second --plan     # each step and its run's state
    python results/campaign.py --dir /work/campaign --campaign first   # the first campaign's plan

Every step is one `minsub-orch` run in one database (`DIR/results.db`, artifacts in
`DIR/storage`), named after the step. Running this again skips the steps whose run is done and
`resume`s the ones that exist (an interrupted campaign loses only the trainings in flight), so a
campaign of many hours goes on across sessions: the product's own promise, used for its result.
The script only reads the database; the runs write it. `--carry FOLDER` puts back, before a
run resumes, the artifacts `results/carry.py save` carried for it from a machine whose storage
did not outlive its session (each checked against its hash); what is not carried, the resume
trains again.

Every step is BipedalWalker-v3 with the BipedalWalkerHardcore-v3 zero-shot evaluation, 20
held-out report episodes per iteration and 100 for each result. The steps of either campaign:

- `minsub/seed=N`: the quick preset, run seed N.
- `ppo/seed=N`: plain PPO as a degenerate run: one candidate per iteration under the env's own
  reward (w0 = 1, eta0 = 0), continuing the previous iteration's model (each iteration is a
  checkpoint of one training: constant learning rate and clip range, so chunks only reset the
  rollout envs), from scratch, no augmentation. Its budget is the `minsub/seed=N` run's total
  environment steps, pool included, in about 200,000-step checkpoints; its novice pool is the
  MinSub run's (same seeds: the trainings are reused), so its gammas are against the same R, and
  its result is picked over its checkpoints by the same rule as MinSub's learners.
- `frozen/seed=N`: MinSub with eta0 = 0 (w stays w0; the selection of candidates by J, warm
  starts and best-so-far stay).
- `final-weights/seed=N`: the `ppo` chain under the `minsub/seed=N` run's final weights (its
  last iteration's w_t+1), from scratch, on the same budget.
- `expert/<name>`: three experts, PPO chains of 5 x 204,800 steps under different weights;
  `experts/seed=N`: the quick preset with the three experts as `sb3` demonstrators (exported
  with `minsub-orch export --format sb3`) and no novices.

`--campaign first` (results/results.db, the fixed rule: every decision on 5 selection episodes):
the steps above for seeds 0..4 (minsub, ppo) and 0..2 (frozen, final-weights, experts), and
`minsub-s4/seed=N` (N = 0..2), the quick preset with four candidates per iteration.

`--campaign second` (the default; issue 26: the quick preset as it is now, sequential
selection): minsub and ppo for seeds 0..4, every `ppo` checkpoint on 100 report episodes (so
that its last and its best checkpoint by selection return are reported beside the rule's pick);
`iteration-0/seed=N` (N = 0..4), the quick preset stopped after iteration 0, whose trainings are
the MinSub run's own (reused), so it costs only its evaluation: the iteration-0 learner alone;
frozen and final-weights for seeds 0..2, then experts; `bc/seed=N` (N = 0..4) and
`bc-experts/seed=N` (N = 0..2), the imitation baseline: `minsub-orch clone` of the `minsub` (or
`experts`) run's R, evaluated as an `sb3` demonstrator of a run that is the source run with the
clone added, stopped after one 2,048-step candidate (its trainings and R's reports are the
source run's, reused: it adds the clone's report episodes); `td3/seed=0`, the td3 preset, and
`td3-plain/seed=0`, plain TD3 on that run's TD3 steps in checkpoints of its 100,000-step candidate
(each continuing the last with a fresh replay buffer, as MinSub's TD3 iterations do), every
checkpoint on 100 report episodes as `ppo`'s; last,
frozen and final-weights for seeds 3 and 4.

Steps run in list order; a step starts when the runs it needs are done and enough of the
`--slots` worker slots are free (one per training in flight), and no step jumps an earlier one
that waits for slots.
"""

from __future__ import annotations

import argparse
import math
import subprocess
import sys
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import sqlalchemy as sa
import tomli_w

HARDCORE = "BipedalWalkerHardcore-v3"
ROLLOUT = 8 * 256  # the quick preset's n_envs x n_steps: PPO trains in whole rollouts
CHECKPOINT = 200_000
EXPERT_STEPS = 5 * 204_800
TD3_CHECKPOINT = 100_000  # the td3 preset's candidate_timesteps
ENV_REWARD = {"progress": 1.0, "torque": 1.0, "fall": 1.0}
"""w = 1 on every feature: the env's own reward (plain PPO, plain TD3, the default expert)."""
EXPERTS = {
    "default": ENV_REWARD,
    "fast": {"progress": 2.0, "torque": 1.0, "fall": 1.0},
    "frugal": {"progress": 1.0, "torque": 2.0, "fall": 1.0},
}
COMMON: dict[str, Any] = {"preset": "quick", "extra_eval_envs": [HARDCORE]}

Table = dict[str, Any]


@dataclass(frozen=True)
class Step:
    name: str
    workers: int
    config: Callable[[Campaign], Table]
    """The run's config table (over the quick preset), read when the `after` runs are done."""
    after: tuple[str, ...] = ()


@dataclass
class Campaign:
    dir: Path
    carry: Path | None = None
    """where `results/carry.py save` left the artifacts of unfinished runs, if anywhere"""
    engine: sa.Engine = field(init=False)

    def __post_init__(self) -> None:
        self.dir.mkdir(parents=True, exist_ok=True)
        self.engine = sa.create_engine(f"sqlite:///{self.db}")

    @property
    def db(self) -> Path:
        return self.dir / "results.db"

    def run(self, name: str) -> tuple[int, str] | None:
        """(id, state) of the latest run named `name`, or None."""
        if not self.db.exists():
            return None
        with self.engine.connect() as c:
            if not sa.inspect(c).has_table("runs"):
                return None
            row = c.execute(
                sa.text("SELECT id, state FROM runs WHERE name = :n ORDER BY id DESC LIMIT 1"),
                {"n": name},
            ).first()
        return None if row is None else (int(row[0]), str(row[1]))

    def state(self, name: str) -> str | None:
        found = self.run(name)
        return None if found is None else found[1]

    def rows(self, sql: str, **params: Any) -> list[Any]:
        with self.engine.connect() as c:
            return list(c.execute(sa.text(sql), params))

    def scalar(self, sql: str, **params: Any) -> Any:
        with self.engine.connect() as c:
            return c.execute(sa.text(sql), params).scalar_one()

    def steps_by_kind(self, name: str) -> dict[str, int]:
        """A done run's environment steps per job kind of its trainings (`pool_init`,
        `candidate`, ...), reused or not."""
        run = self.run(name)
        assert run is not None
        steps = {
            kind: int(n)
            for kind, n in self.rows(
                "SELECT j.kind, SUM(m.timesteps) FROM jobs j JOIN models m ON m.id = j.model_id "
                "WHERE j.run_id = :r AND j.state = 'done' "
                "AND j.kind IN ('pool_init', 'candidate', 'final_retrain') GROUP BY j.kind",
                r=run[0],
            )
        }
        assert steps.get("pool_init") and steps.get("candidate"), (name, steps)
        return steps

    def total_steps(self, name: str) -> int:
        """A done run's environment steps: its trainings (pool and candidates), reused or not."""
        steps = self.steps_by_kind(name)
        return steps["pool_init"] + steps["candidate"]

    def final_weights(self, name: str) -> dict[str, float]:
        import json

        run = self.run(name)
        assert run is not None
        text = self.scalar(
            "SELECT weights_next FROM iterations WHERE run_id = :r AND weights_next IS NOT NULL "
            'ORDER BY "index" DESC LIMIT 1',
            r=run[0],
        )
        return {k: float(v) for k, v in json.loads(text).items()}

    def result_model(self, name: str) -> int:
        run = self.run(name)
        assert run is not None
        return int(self.scalar("SELECT best_model_id FROM runs WHERE id = :r", r=run[0]))

    def minsub(self, *args: str) -> subprocess.CompletedProcess[str]:
        return subprocess.run(
            ["minsub-orch", *args, "--db", str(self.db)], check=True, text=True, capture_output=True
        )


def chain(
    *,
    seed: int,
    w0: Mapping[str, float],
    total: int,
    rollout: int = ROLLOUT,
    checkpoint: int = CHECKPOINT,
    **more: Any,
) -> Table:
    """A degenerate run: one training under fixed weights for `total` steps (rounded up to whole
    rollouts of `rollout` steps), checkpointed every 0.75 to 1.5 x `checkpoint` steps, as near
    `checkpoint` as an exact split allows (else about `checkpoint`, the total rounded up to it).
    `more` overrides the table's entries (the preset, the algorithm, the report episodes)."""
    rollouts = math.ceil(total / rollout)
    exact = [
        k
        for k in range(1, rollouts + 1)
        if rollouts % k == 0 and 0.75 * checkpoint <= rollouts // k * rollout <= 1.5 * checkpoint
    ]
    if exact:
        checkpoints = min(exact, key=lambda k: abs(rollouts // k * rollout - checkpoint))
    else:
        checkpoints = max(1, round(total / checkpoint))
    per = math.ceil(rollouts / checkpoints) * rollout
    return {
        **COMMON,
        "seed": seed,
        "iterations": checkpoints,
        "candidates": 1,
        "min_candidates": 1,
        "candidate_timesteps": per,
        "initial_learner": "scratch",
        "augmentation": False,
        "patience": checkpoints,
        "minsub": {"eta0": 0.0, "w0": dict(w0)},
        **more,
    }


def _minsub(seed: int, **more: Any) -> Callable[[Campaign], Table]:
    return lambda _c: {**COMMON, "seed": seed, **more}


def _ppo(seed: int, **more: Any) -> Callable[[Campaign], Table]:
    return lambda c: chain(
        seed=seed, w0=ENV_REWARD, total=c.total_steps(f"minsub/seed={seed}"), **more
    )


def _final_weights(seed: int) -> Callable[[Campaign], Table]:
    def config(c: Campaign) -> Table:
        source = f"minsub/seed={seed}"
        return chain(seed=seed, w0=c.final_weights(source), total=c.total_steps(source))

    return config


def _expert(name: str) -> Callable[[Campaign], Table]:
    # Seed 0: the novice pool of `minsub/seed=0`, reused.
    return lambda _c: chain(seed=0, w0=EXPERTS[name], total=EXPERT_STEPS)


def _with_experts(seed: int) -> Callable[[Campaign], Table]:
    def config(c: Campaign) -> Table:
        demonstrators = []
        for name in EXPERTS:
            folder = c.dir / "experts" / name
            if not (folder / "model.zip").exists():
                model = c.result_model(f"expert/{name}")
                c.minsub("export", str(model), "--format", "sb3", "--output", str(folder))
            demonstrators.append(
                {
                    "name": f"expert-{name}",
                    "kind": "sb3",
                    "path": str(folder / "model.zip"),
                    "vecnormalize": str(folder / "vecnormalize.pkl"),
                }
            )
        return {**COMMON, "seed": seed, "pool": {"novices": [], "demonstrators": demonstrators}}

    return config


CLONE = "clone"
"""The behaviour clone's name among the demonstrators of its vehicle run."""


def _cloned(seed: int, source: str) -> Callable[[Campaign], Table]:
    """A run whose R is `source/seed=N`'s and the behaviour clone of it (`minsub-orch clone`, an
    `sb3` demonstrator), stopped after one iteration of one 2,048-step candidate: its trainings
    and R's reports are the source run's (reused), and what it adds is the clone's 100 report
    episodes, which `results/second_campaign.py` compares with the source run's R and result."""

    def config(c: Campaign) -> Table:
        folder = c.dir / "clones" / f"{source}-seed={seed}"
        if not (folder / "model.zip").exists():
            found = c.run(f"{source}/seed={seed}")
            assert found is not None
            c.minsub("clone", str(found[0]), "-o", str(folder))
        clone = {
            "name": CLONE,
            "kind": "sb3",
            "path": str(folder / "model.zip"),
            "vecnormalize": str(folder / "vecnormalize.pkl"),
        }
        pool = _with_experts(seed)(c)["pool"] if source == "experts" else {}
        demonstrators = [*pool.get("demonstrators", []), clone]
        return {
            **COMMON,
            "seed": seed,
            "iterations": 1,
            "candidates": 1,
            "min_candidates": 1,
            "candidate_timesteps": ROLLOUT,
            "pool": {**pool, "demonstrators": demonstrators},
        }

    return config


def _td3_chain(seed: int) -> Callable[[Campaign], Table]:
    # Plain TD3 on the MinSub td3 run's TD3 steps (its candidates; its R is PPO novices), in
    # checkpoints of the preset's candidate size, each continuing the last with a fresh replay
    # buffer as MinSub's iterations do (a cut loses one checkpoint, not the whole training).
    def config(c: Campaign) -> Table:
        total = c.steps_by_kind(f"td3/seed={seed}")["candidate"]
        return chain(
            seed=seed,
            w0=ENV_REWARD,
            total=total,
            rollout=1,
            checkpoint=TD3_CHECKPOINT,
            preset="td3",
            report_episodes=100,
        )

    return config


def _fixed_rule(config: Callable[[Campaign], Table]) -> Callable[[Campaign], Table]:
    # The first campaign ran when the quick preset decided on its 5 episodes (the fixed rule).
    return lambda c: {**config(c), "selection": {"max_episodes": 5}}


def first_steps() -> list[Step]:
    """The first campaign (results/results.db) in priority order: the fixed rule (module
    docstring)."""
    out: list[Step] = []
    experts = [Step(f"expert/{n}", 1, _expert(n), ("minsub/seed=0",)) for n in EXPERTS]
    for seed in range(5):
        out.append(Step(f"minsub/seed={seed}", 2, _minsub(seed)))
        out.append(Step(f"ppo/seed={seed}", 1, _ppo(seed), (f"minsub/seed={seed}",)))
        if seed < len(experts):
            out.append(experts[seed])
    # The one-worker controls first: with two slots they run in pairs, and no slot waits idle
    # behind a two-worker step until they are all done.
    for seed in range(3):
        out.append(
            Step(f"final-weights/seed={seed}", 1, _final_weights(seed), (f"minsub/seed={seed}",))
        )
    for seed in range(3):
        out.append(Step(f"frozen/seed={seed}", 2, _minsub(seed, minsub={"eta0": 0.0})))
    for seed in range(3):
        after = tuple(f"expert/{n}" for n in EXPERTS)
        out.append(Step(f"experts/seed={seed}", 2, _with_experts(seed), after))
    for seed in range(3):
        out.append(Step(f"minsub-s4/seed={seed}", 2, _minsub(seed, candidates=4)))
    return [Step(s.name, s.workers, _fixed_rule(s.config), s.after) for s in out]


def second_steps() -> list[Step]:
    """The second campaign (issue 26: sequential selection, equal budgets, the decomposition,
    TD3) in priority order (module docstring)."""
    out: list[Step] = []
    # Seeds in pairs, so that the one-worker steps of two seeds run side by side on two slots.
    for pair in ((0, 1), (2, 3), (4,)):
        out += [Step(f"minsub/seed={seed}", 2, _minsub(seed)) for seed in pair]
        # Every checkpoint on the result's 100 report episodes: the last and the best by
        # selection return are reported beside the one the sequential rule picks.
        out += [
            Step(f"ppo/seed={s}", 1, _ppo(s, report_episodes=100), (f"minsub/seed={s}",))
            for s in pair
        ]
        # Its trainings are the MinSub run's iteration 0 (the same keys): only evaluation costs.
        out += [
            Step(f"iteration-0/seed={s}", 1, _minsub(s, iterations=1), (f"minsub/seed={s}",))
            for s in pair
        ]
    for seed in range(3):
        source = (f"minsub/seed={seed}",)
        out.append(Step(f"final-weights/seed={seed}", 1, _final_weights(seed), source))
    for seed in range(3):
        out.append(Step(f"frozen/seed={seed}", 2, _minsub(seed, minsub={"eta0": 0.0})))
    for name in EXPERTS:
        out.append(Step(f"expert/{name}", 1, _expert(name), ("minsub/seed=0",)))
    for seed in range(3):
        after = tuple(f"expert/{n}" for n in EXPERTS)
        out.append(Step(f"experts/seed={seed}", 2, _with_experts(seed), after))
    # The imitation baseline: a clone of each seed's novices, and of the experts.
    for seed in range(5):
        out.append(Step(f"bc/seed={seed}", 1, _cloned(seed, "minsub"), (f"minsub/seed={seed}",)))
    for seed in range(3):
        out.append(
            Step(f"bc-experts/seed={seed}", 1, _cloned(seed, "experts"), (f"experts/seed={seed}",))
        )
    out.append(Step("td3/seed=0", 2, lambda _c: {**COMMON, "preset": "td3", "seed": 0}))
    # Two workers for a chain of one training at a time: its held-out reports run beside it,
    # not all at the end (and a stop leaves only the last checkpoint's artifact to carry).
    out.append(Step("td3-plain/seed=0", 2, _td3_chain(0), ("td3/seed=0",)))
    for seed in (3, 4):  # the decomposition's last two seeds, where the time allows
        source = (f"minsub/seed={seed}",)
        out.append(Step(f"final-weights/seed={seed}", 1, _final_weights(seed), source))
        out.append(Step(f"frozen/seed={seed}", 2, _minsub(seed, minsub={"eta0": 0.0})))
    return out


PLANS: dict[str, Callable[[], list[Step]]] = {"second": second_steps, "first": first_steps}


def _command(c: Campaign, step: Step) -> list[str]:
    storage = str(c.dir / "storage")
    common = ["--workers", str(step.workers), "--db", str(c.db), "--storage", storage]
    found = c.run(step.name)
    if found is not None:
        if c.carry is not None:
            # The project's packages: imported only where a campaign carries. Run as a script,
            # this file's folder is on the path, not the repository root.
            try:
                from results.carry import restore
            except ModuleNotFoundError:
                from carry import restore  # type: ignore[no-redef]

            for path in restore(found[0], c.carry, c.dir / "storage"):
                print(f"{step.name}: restored {path.name}")
        return ["minsub-orch", "resume", str(found[0]), *common]
    config = {"name": step.name, **step.config(c)}
    path = c.dir / "configs" / f"{step.name.replace('/', '_')}.toml"
    path.parent.mkdir(exist_ok=True)
    path.write_text(tomli_w.dumps(config))
    budget = config.get("iterations", "preset"), config.get("candidate_timesteps", "preset")
    print(f"{step.name}: {budget[0]} iterations x {budget[1]} steps per candidate")
    subprocess.run(["minsub-orch", "config", "validate", str(path)], check=True)
    return ["minsub-orch", "launch", "--config", str(path), *common]


def drive(c: Campaign, plan: list[Step], slots: int) -> int:
    running: dict[str, tuple[Step, subprocess.Popen[bytes]]] = {}
    failed: set[str] = set()
    while True:
        for name, (_, proc) in list(running.items()):
            if proc.poll() is not None:
                del running[name]
                state = c.state(name)
                print(f"{time.strftime('%H:%M:%S')} {name}: exit {proc.returncode}, {state}")
                if state != "done":
                    failed.add(name)
        free = slots - sum(s.workers for s, _ in running.values())
        waiting = False
        for step in plan:
            if c.state(step.name) == "done" or step.name in running or step.name in failed:
                continue
            if any(c.state(a) != "done" for a in step.after):
                if any(a in failed for a in step.after):
                    failed.add(step.name)
                continue
            if step.workers > free or waiting:
                waiting = True  # no later step jumps this one
                continue
            log = (c.dir / "logs" / f"{step.name.replace('/', '_')}.log").open("ab")
            command = _command(c, step)
            print(f"{time.strftime('%H:%M:%S')} {step.name}: {' '.join(command[:3])}")
            running[step.name] = (step, subprocess.Popen(command, stdout=log, stderr=log))
            free -= step.workers
        if not running:
            left = [s.name for s in plan if c.state(s.name) != "done"]
            print(f"finished; not done: {left or 'none'}")
            return 1 if left else 0
        time.sleep(10)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--dir", type=Path, required=True, help="the campaign's folder")
    parser.add_argument("--slots", type=int, default=2, help="trainings in flight, in all")
    parser.add_argument("--plan", action="store_true", help="print the steps and stop")
    parser.add_argument(
        "--carry", type=Path, help="artifacts carried for unfinished runs (results/carry.py)"
    )
    parser.add_argument(
        "--campaign",
        choices=sorted(PLANS),
        default="second",
        help="which campaign's steps: `second` (issue 26), or `first` (results/results.db)",
    )
    args = parser.parse_args()
    c = Campaign(args.dir, args.carry)
    plan = PLANS[args.campaign]()
    if args.plan:
        for step in plan:
            print(f"{step.name:24} {step.workers}  {c.state(step.name) or '-':10} {step.after}")
        return
    (c.dir / "logs").mkdir(exist_ok=True)
    sys.exit(drive(c, plan, args.slots))


if __name__ == "__main__":
    main()
