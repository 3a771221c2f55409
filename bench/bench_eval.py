"""Evaluation's cost per step, and where it goes: the side-by-side evaluator against the
sequential one (one episode after another, ``predict`` per step) and against the raw env.

For each env id, the same episodes (a model, `--episodes` seeds) are run, in each repeat, in a
rotating order (so that drift in the machine's speed hits all alike):

- ``sequential``: ``workers.training.evaluate(..., side_by_side=False)``, the evaluator before
  the side-by-side one;
- ``side by side``: ``workers.training.evaluate(...)``, the episodes side by side in groups of
  ``GROUP_EPISODES``, one batched policy call per step of a group;
- ``raw env``: ``gymnasium.make(env_id)`` (gymnasium's own wrappers), made, reset and stepped
  with the very actions of those episodes (recorded once);
- ``project env``: the same replay on ``workers.envs.make(env_id)`` (the reward components).

Times are this thread's CPU time (``time.thread_time``: other processes do not count), per env
step, the median over repeats. The breakdown splits each evaluator's time into env creation,
reset and step (from the project-env replay), the policy (its calls, timed inside an instrumented
run of the same loop, normalisation included) and the rest (the loop's own bookkeeping). The
first repeat also checks that the two evaluators give the same episodes.

    python bench/bench_eval.py --db minsub.db --run 1          # the run's result model
    python bench/bench_eval.py --model path/to/model.zip --episodes 20 --repeats 5

``--groups 1,4,20``: the side-by-side loop in groups of that many episodes at a time, and
the recorded actions replayed on project envs one after another and all in turn (no policy):
what running envs side by side costs in the cache, against the policy calls it saves.

``--calls 1,5,20``: one policy call's CPU time on that many observations, in a tight loop (warm
caches; the best of 3 x 2,000 calls): the policy's own cost, without the loop's cache effects.

``--pairs N``: N rounds of (raw env, side by side) on the same episodes, run back to back (the
order rotates), and the ratio within each round: the machine's speed drifts by 20 to 30 % over
minutes, far less within a round's seconds, so the rounds' median ratio is the figure that drift
moves least (printed with its quartiles, the share of rounds at or under 1.3 and the ratio of
the two medians). ``evaluate`` runs its episodes side by side in groups of
``workers.training.GROUP_EPISODES``; with ``--groups 5,20`` a round also runs the side-by-side
loop in groups of each size, each against the same round's raw env.

``--check-stored``: re-evaluate every stored episode of the run's models with the side-by-side
evaluator and compare it with the database, field for field (the stored jobs stay valid).
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import sys
import time
import timeit
from collections.abc import Callable, Sequence
from functools import partial
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

import workers  # noqa: F401  (the numeric pin, before torch loads)
from workers.batched import BatchedPolicy
from workers.envs import make
from workers.model_bytes import LoadedModel, load_model
from workers.rollout import EpisodeRecord, rollouts
from workers.training import evaluate, single_thread

ENV_IDS = ("BipedalWalker-v3", "BipedalWalkerHardcore-v3")
FIRST_SEED = 10_000


def result_model_path(db: Path, run: int) -> Path:
    from sqlalchemy import select

    from db.engine import make_readonly_engine
    from db.models import Model, Run

    engine = make_readonly_engine(f"sqlite:///{db}")
    with engine.connect() as conn:
        result = conn.execute(select(Run.result).where(Run.id == run)).scalar_one()
        if not result:
            sys.exit(f"run {run} has no result model yet")
        model_id = json.loads(result)["model"] if isinstance(result, str) else result["model"]
        query = select(Model.artifact_path).where(Model.id == model_id)
        return Path(conn.execute(query).scalar_one())


def record_actions(loaded: LoadedModel, env_id: str, seeds: Sequence[int]) -> list[list[Any]]:
    """Each episode's actions, in order (the sequential evaluator's loop, recording)."""
    actions: list[list[Any]] = []
    with single_thread():
        for seed in seeds:
            taken: list[Any] = []

            def act(obs: np.ndarray, taken: list[Any] = taken) -> np.ndarray:
                a = loaded.act(obs[0])
                taken.append(a)
                return a[None]

            env = make(env_id)
            rollouts(act, [env], env_id, [seed])
            env.close()
            actions.append(taken)
    return actions


def replay(
    factory: Callable[[], gym.Env[Any, Any]], seeds: Sequence[int], actions: list[list[Any]]
) -> dict[str, float]:
    """CPU seconds to make, reset and step envs through the recorded actions."""
    spent = {"create": 0.0, "reset": 0.0, "step": 0.0}
    for seed, taken in zip(seeds, actions, strict=True):
        t0 = time.thread_time()
        env = factory()
        t1 = time.thread_time()
        env.reset(seed=seed)
        t2 = time.thread_time()
        for a in taken:
            env.step(a)
        t3 = time.thread_time()
        env.close()
        spent["create"] += t1 - t0
        spent["reset"] += t2 - t1
        spent["step"] += t3 - t2
    return spent


def raw_env_seconds(env_id: str, seeds: Sequence[int], actions: list[list[Any]]) -> float:
    """CPU seconds of `replay` on ``gymnasium.make(env_id)``: the raw env, all its parts."""
    return sum(replay(lambda: gym.make(env_id), seeds, actions).values())


def policy_seconds(
    act: Callable[[np.ndarray], np.ndarray], env_id: str, seeds: Sequence[int], side_by_side: bool
) -> float:
    """CPU seconds inside the policy calls of one evaluation (the evaluator's loop, timed)."""
    spent = [0.0]

    def timed(obs: np.ndarray) -> np.ndarray:
        t = time.thread_time()
        a = act(obs)
        spent[0] += time.thread_time() - t
        return a

    with single_thread():
        envs = [make(env_id) for _ in seeds]
        if side_by_side:
            rollouts(timed, envs, env_id, seeds)
        else:
            for env, seed in zip(envs, seeds, strict=True):
                rollouts(timed, [env], env_id, [seed])
        for env in envs:
            env.close()
    return spent[0]


def timed(fn: Callable[[], Any]) -> tuple[float, Any]:
    t = time.thread_time()
    out = fn()
    return time.thread_time() - t, out


def bench_env(loaded: LoadedModel, env_id: str, seeds: list[int], repeats: int) -> dict[str, Any]:
    actions = record_actions(loaded, env_id, seeds)
    steps = sum(len(a) for a in actions)
    batched = BatchedPolicy(loaded)

    def one_row(obs: np.ndarray) -> np.ndarray:
        return loaded.act(obs[0])[None]

    def sequential() -> list[EpisodeRecord]:
        return evaluate(loaded, env_id, seeds, side_by_side=False)

    def side_by_side() -> list[EpisodeRecord]:
        return evaluate(batched, env_id, seeds)

    samples: dict[str, list[float]] = {}
    variants: list[tuple[str, Callable[[], float]]] = [
        ("sequential", lambda: timed(sequential)[0]),
        ("side by side", lambda: timed(side_by_side)[0]),
        ("raw env", lambda: raw_env_seconds(env_id, seeds, actions)),
        ("project env", lambda: sum(replay(lambda: make(env_id), seeds, actions).values())),
    ]
    parts: dict[str, list[float]] = {}
    for r in range(repeats):
        for name, run in variants[r % len(variants) :] + variants[: r % len(variants)]:
            samples.setdefault(name, []).append(run())
        for key, value in replay(lambda: make(env_id), seeds, actions).items():
            parts.setdefault(key, []).append(value)
        parts.setdefault("policy sequential", []).append(
            policy_seconds(one_row, env_id, seeds, side_by_side=False)
        )
        parts.setdefault("policy side by side", []).append(
            policy_seconds(batched, env_id, seeds, side_by_side=True)
        )
        if r == 0 and side_by_side() != sequential():
            sys.exit(f"{env_id}: the side-by-side episodes differ from the sequential ones")
    med = {k: statistics.median(v) for k, v in samples.items()}
    part = {k: statistics.median(v) for k, v in parts.items()}
    return {
        "env_id": env_id,
        "steps": steps,
        "episodes": len(seeds),
        "median": med,
        "parts": part,
        "exact": batched.exact,
        "lengths": [len(a) for a in actions],
    }


def print_report(res: dict[str, Any], repeats: int) -> None:
    steps, med, part = res["steps"], res["median"], res["parts"]
    raw = med["raw env"] / steps
    print(
        f"\n{res['env_id']}: {res['episodes']} episodes, {steps} steps "
        f"(lengths {min(res['lengths'])}..{max(res['lengths'])}), median of {repeats} repeats, "
        f"batched policy exact: {res['exact']}"
    )
    print(f"{'variant':<14} {'ms/step':>8} {'x raw env':>9}")
    for name in ("raw env", "project env", "sequential", "side by side"):
        per = med[name] / steps
        print(f"{name:<14} {per * 1e3:>8.4f} {per / raw:>9.2f}")
    env_parts = {k: part[k] for k in ("create", "reset", "step")}
    print("where each evaluator's time goes (ms per step):")
    for name, policy in (
        ("sequential", part["policy sequential"]),
        ("side by side", part["policy side by side"]),
    ):
        rest = med[name] - sum(env_parts.values()) - policy
        cells = [f"{k} {v / steps * 1e3:.4f}" for k, v in env_parts.items()]
        cells += [f"policy {policy / steps * 1e3:.4f}", f"loop {rest / steps * 1e3:.4f}"]
        print(f"  {name:<13} " + ", ".join(cells))
    print(
        f"  components: project env step - raw env step = "
        f"{(med['project env'] - med['raw env']) / steps * 1e3:.4f} ms/step"
    )


def interleaved_replay(env_id: str, seeds: Sequence[int], actions: list[list[Any]]) -> float:
    """CPU seconds to step the envs in turn, one step of each live one at a time (no policy)."""
    envs = [make(env_id) for _ in seeds]
    t = time.thread_time()
    for env, seed in zip(envs, seeds, strict=True):
        env.reset(seed=seed)
    step, live = 0, list(range(len(envs)))
    while live:
        live = [
            i
            for i in live
            if step < len(actions[i]) and not any(envs[i].step(actions[i][step])[2:4])
        ]
        step += 1
    spent = time.thread_time() - t
    for env in envs:
        env.close()
    return spent


def in_groups(policy: BatchedPolicy, env_id: str, seeds: Sequence[int], size: int) -> float:
    """CPU seconds of `evaluate` with its episodes side by side in groups of at most `size`."""
    return timed(lambda: evaluate(policy, env_id, seeds, group_episodes=size))[0]


def bench_groups(
    loaded: LoadedModel, env_id: str, seeds: list[int], groups: list[int], repeats: int
) -> None:
    actions = record_actions(loaded, env_id, seeds)
    steps = sum(len(a) for a in actions)
    policy = BatchedPolicy(loaded)

    variants: list[tuple[str, Callable[[], float]]] = [
        ("raw env", lambda: raw_env_seconds(env_id, seeds, actions)),
        ("replay, one after another", lambda: replay(lambda: make(env_id), seeds, actions)["step"]),
        ("replay, in turn", lambda: interleaved_replay(env_id, seeds, actions)),
    ] + [
        (f"side by side, groups of {g}", lambda g=g: in_groups(policy, env_id, seeds, g))
        for g in groups
    ]
    samples: dict[str, list[float]] = {}
    for r in range(repeats):
        for name, run in variants[r % len(variants) :] + variants[: r % len(variants)]:
            samples.setdefault(name, []).append(run())
    raw = statistics.median(samples["raw env"]) / steps
    print(f"\n{env_id}: {len(seeds)} episodes, {steps} steps, median of {repeats} repeats")
    for name, values in samples.items():
        per = statistics.median(values) / steps
        print(f"  {name:<30} {per * 1e3:.4f} ms/step  {per / raw:.2f}x raw env")


def bench_pairs(
    loaded: LoadedModel, env_id: str, seeds: list[int], pairs: int, groups: Sequence[int] = ()
) -> None:
    """`pairs` rounds of the raw env, `evaluate` (in groups of `GROUP_EPISODES`) and the
    side-by-side loop in groups of each size of `groups`, back to back in a rotating order, and
    each evaluator's ratio to the raw env of its own round."""
    actions = record_actions(loaded, env_id, seeds)
    steps = sum(len(a) for a in actions)
    policy = BatchedPolicy(loaded)
    variants: list[tuple[str, Callable[[], float]]] = [
        ("raw env", lambda: raw_env_seconds(env_id, seeds, actions)),
        ("evaluate", lambda: timed(lambda: evaluate(policy, env_id, seeds))[0]),
    ] + [(f"groups of {g}", lambda g=g: in_groups(policy, env_id, seeds, g)) for g in groups]
    samples: dict[str, list[float]] = {name: [] for name, _ in variants}
    for n in range(pairs):
        for name, run in variants[n % len(variants) :] + variants[: n % len(variants)]:
            samples[name].append(run())

    def per_step(seconds: list[float]) -> str:
        ms = [t / steps * 1e3 for t in seconds]
        return f"median {statistics.median(ms):.4f} ms/step [{min(ms):.4f}, {max(ms):.4f}]"

    raws = samples["raw env"]
    print(f"\n{env_id}: {len(seeds)} episodes, {steps} steps, {pairs} rounds")
    print(f"  raw env        {per_step(raws)}")
    for name, _ in variants[1:]:
        ratios = [t / base for t, base in zip(samples[name], raws, strict=True)]
        q1, median, q3 = statistics.quantiles(ratios, n=4) if pairs > 1 else (ratios * 3)
        under = sum(r <= 1.3 for r in ratios)
        print(
            f"  {name:<14} {per_step(samples[name])}\n"
            f"    ratio to its round's raw env: median {median:.3f}, quartiles [{q1:.3f}, "
            f"{q3:.3f}], min {min(ratios):.3f}, max {max(ratios):.3f}; {under} of {pairs} at "
            f"or under 1.3; ratio of the medians "
            f"{statistics.median(samples[name]) / statistics.median(raws):.3f}"
        )


def bench_calls(loaded: LoadedModel, sizes: list[int]) -> None:
    policy = BatchedPolicy(loaded)
    space = loaded.model.observation_space
    obs = np.random.default_rng(0).standard_normal((max(sizes), *tuple(space.shape or ())))
    if loaded.norm is not None:
        obs = loaded.norm.obs_mean + obs * np.sqrt(loaded.norm.obs_var)
    obs = obs.astype(np.float32)
    print(f"\none policy call (plain chain: {getattr(policy, 'plain', None)}), warm, best of 3:")
    with single_thread():
        for n in sizes:
            best = min(timeit.repeat(partial(policy, obs[:n]), number=2000, repeat=3))
            print(f"  {n:>3} observations  {best / 2000 * 1e6:.1f} us")


def check_stored(db: Path, run: int) -> int:
    from sqlalchemy import select

    from db.engine import make_readonly_engine
    from db.models import Episode, Model

    engine = make_readonly_engine(f"sqlite:///{db}")
    with engine.connect() as conn:
        query = select(Model.id, Model.artifact_path).where(Model.run_id == run)
        models = conn.execute(query).all()
        checked = differ = 0
        for model_id, path in models:
            rows = conn.execute(
                select(Episode).where(Episode.model_id == model_id).order_by(Episode.id)
            ).all()
            if not rows:
                continue
            policy = BatchedPolicy(load_model(Path(path).read_bytes()))
            by_env: dict[str, list[Any]] = {}
            for row in rows:
                by_env.setdefault(row.env_id, []).append(row)
            for env_id, stored in by_env.items():
                # Each (env, seed) once: a seed may be stored for two purposes.
                unique = {r.seed: r for r in stored}
                got = evaluate(policy, env_id, list(unique))
                for ep, row in zip(got, unique.values(), strict=True):
                    checked += 1
                    costs = row.costs if isinstance(row.costs, dict) else json.loads(row.costs)
                    want = EpisodeRecord(
                        env_id,
                        row.seed,
                        row.length,
                        row.env_return,
                        costs,
                        row.outcome,
                        row.horizon,
                    )
                    if ep != want:
                        differ += 1
                        print(f"model {model_id} {env_id} seed {row.seed}: stored {want}, got {ep}")
            print(f"model {model_id}: {len(rows)} stored episodes checked", flush=True)
    print(f"{checked} episodes re-evaluated side by side, {differ} differ from the database")
    return 1 if differ else 0


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--db", type=Path)
    parser.add_argument("--run", type=int, default=1)
    parser.add_argument("--model", type=Path, help="a model artifact (instead of --db/--run)")
    parser.add_argument("--env-ids", nargs="+", default=list(ENV_IDS))
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--groups", help="comma-separated group sizes (see the docstring)")
    parser.add_argument("--calls", help="comma-separated batch sizes (see the docstring)")
    parser.add_argument(
        "--pairs", type=int, help="rounds of (raw env, side by side [in each of --groups])"
    )
    parser.add_argument("--check-stored", action="store_true")
    args = parser.parse_args()
    if args.check_stored:
        if args.db is None:
            parser.error("--check-stored needs --db")
        return check_stored(args.db, args.run)
    path = args.model or (result_model_path(args.db, args.run) if args.db else None)
    if path is None:
        parser.error("give --model or --db")
    loaded = load_model(path.read_bytes())
    seeds = list(range(FIRST_SEED, FIRST_SEED + args.episodes))
    print(
        f"model {path.name} ({loaded.algo}, {loaded.meta.get('timesteps')} timesteps), "
        f"{platform.processor() or platform.machine()}, python {platform.python_version()}"
    )
    if args.calls:
        bench_calls(loaded, [int(n) for n in args.calls.split(",")])
        return 0
    for env_id in args.env_ids:
        sizes = [int(g) for g in args.groups.split(",")] if args.groups else []
        if args.pairs:
            bench_pairs(loaded, env_id, seeds, args.pairs, sizes)
        elif sizes:
            bench_groups(loaded, env_id, seeds, sizes, args.repeats)
        else:
            print_report(bench_env(loaded, env_id, seeds, args.repeats), args.repeats)
    return 0


if __name__ == "__main__":
    sys.exit(main())
