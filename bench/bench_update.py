"""The coordinator's iteration update on a large pool, database included.

Builds a run whose working set D holds `--models` models x `--episodes` evaluation episodes as
trajectory demonstrations (100 x 1,000 = 100,000 by default, synthetic costs), with one
iteration whose candidates are done, then times `Coordinator._apply_update`: reading the pool's
episodes, computing the features, the MinSub update, augmentation, writing the iteration, its
support vectors, pool events and the next iteration's jobs, in one transaction. The episodes are
stored as a finished job's are (`jobs.episode_rows`, `repository.add_episodes`).

    python bench/bench_update.py [--models 100] [--episodes 1000] [--repeats 3]
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np
from sqlalchemy import select

from db.engine import make_engine, session_scope
from db.models import Iteration, Job, Model
from db.repository import add_episodes, add_pool_event, get_iteration, get_run
from db.schema import upgrade
from db.states import JobKind, JobState, ModelOrigin, PoolEventKind, RunState
from db.values import Member
from orchestrator.coordinator import Coordinator, create_run
from orchestrator.loading import build_config
from orchestrator.outcomes import episode_rows
from workers.rollout import EpisodeRecord

COMPONENTS = ("approach", "time", "effort", "precision", "out")


def build(url: str, models: int, episodes: int, rng: np.random.Generator) -> int:
    engine = make_engine(url)
    upgrade(engine)
    config = build_config(
        preset="smoke",
        overrides={
            "demonstrations": "trajectories",
            "eval_episodes": episodes,
            "iterations": 3,
            "pool": {"size": models},
        },
    )
    run_id = create_run(engine, config)
    with session_scope(engine) as s:
        run = get_run(s, run_id)
        run.scales, run.state = [1.0, 1.0, 1.0], RunState.RUNNING

        def model(origin: ModelOrigin, seed: int) -> int:
            m = Model(
                run_id=run_id,
                origin=origin,
                algo="ppo",
                env_id=config.env_id,
                weights={},
                seed=seed,
                timesteps=1,
                artifact_hash="x",
                artifact_path="x",
            )
            s.add(m)
            s.flush()
            costs = rng.gamma(2.0, 1.0, size=(episodes, len(COMPONENTS)))
            records = [
                EpisodeRecord(
                    env_id=config.env_id,
                    seed=i,
                    length=100,
                    env_return=float(-c.sum()),
                    costs=dict(zip(COMPONENTS, map(float, c), strict=True)),
                    outcome="time_limit",
                    horizon=100,
                )
                for i, c in enumerate(costs)
            ]
            add_episodes(s, episode_rows(m.id, records, range(episodes)))
            return m.id

        for rank in range(models):
            add_pool_event(
                s,
                run_id=run_id,
                iteration=-1,
                member=Member(model(ModelOrigin.POOL, rank), rank),
                event=PoolEventKind.JOIN,
                reason="bench",
            )
        s.add(
            Iteration(
                run_id=run_id,
                index=0,
                weights={f: 1.0 for f in run.features},
                alphas={f: 1.0 for f in run.features},
                eta=0.5,
            )
        )
        for slot in range(2):
            s.add(
                Job(
                    run_id=run_id,
                    kind=JobKind.CANDIDATE,
                    iteration=0,
                    slot=slot,
                    seed=slot,
                    spec={},
                    state=JobState.DONE,
                    model_id=model(ModelOrigin.CANDIDATE, slot),
                )
            )
    return run_id


class Quiet:
    workers = 1


def timed_update(url: str, run_id: int, storage: Path, *, warm: bool) -> tuple[float, float]:
    """Wall and CPU seconds (this process's) of one `_apply_update` of iteration 0 by a new
    coordinator: one that has just started (cold: it reads the whole pool), or, `warm`, one
    that has run earlier iterations of this pool (its features cached: it reads the new
    candidates only)."""
    engine = make_engine(url)
    coordinator = Coordinator(
        engine,
        run_id,
        storage_root=storage,
        dispatcher=Quiet(),  # type: ignore[arg-type]
    )
    if warm:
        with session_scope(engine) as session:
            pool = select(Model.id).where(Model.origin == ModelOrigin.POOL)
            coordinator.features.normalised(session, list(session.scalars(pool)))
    start, cpu = time.perf_counter(), time.process_time()
    with session_scope(engine) as session:
        coordinator._apply_update(session, 0)
    return time.perf_counter() - start, time.process_time() - cpu


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--models", type=int, default=100)
    parser.add_argument("--episodes", type=int, default=1000)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    times: dict[str, list[tuple[float, float]]] = {"cold": [], "warm": []}
    for repeat in range(args.repeats):
        for cache in ("cold", "warm"):
            with tempfile.TemporaryDirectory() as folder:
                url = f"sqlite:///{Path(folder) / 'bench.db'}"
                run_id = build(url, args.models, args.episodes, np.random.default_rng(repeat))
                times[cache].append(timed_update(url, run_id, Path(folder), warm=cache == "warm"))
                with session_scope(make_engine(url)) as session:
                    it = get_iteration(session, run_id, 0)
                    svs = sum((it.support_counts or {}).values())
    n = args.models * args.episodes
    print(
        f"N = {n:,} trajectory demonstrations "
        f"({args.models} models x {args.episodes} episodes), K = 3"
    )
    print(f"support vectors written: {svs:,}")
    for cache, label in (
        ("cold", "a resumed coordinator (reads the pool)"),
        ("warm", "a running coordinator (pool features cached)"),
    ):
        wall, cpu = zip(*times[cache], strict=True)
        print(
            f"update incl. writing the iteration, {label}: median {statistics.median(wall):.3f}"
            f" s wall (runs: {', '.join(f'{t:.3f}' for t in wall)}), "
            f"{statistics.median(cpu):.3f} s CPU (runs: {', '.join(f'{t:.3f}' for t in cpu)})"
        )


if __name__ == "__main__":
    main()
