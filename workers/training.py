"""What one Ray task does: train a policy under given reward weights, then evaluate it.

- `train(spec)`: PPO (default), TD3 or SAC from stable-baselines3 on the reward of ALGORITHM.md
  section 2 (`workers.envs.WeightedReward`), seeded, on CPU, torch pinned to one thread.
- `evaluate(model, env_id, seeds)`: deterministic actions, one `EpisodeRecord` per seed with the
  cost of every reward component, on the env's own reward.
- `run_job(spec)`: train, then evaluate on the training env and any extra evaluation envs.

Everything in and out is plain, picklable data; models travel as bytes (`workers.model_bytes`).

Seeding (ALGORITHM.md section 8) happens in one block of `build_model`: `set_random_seed(seed)`
(python, numpy, torch), the VecEnv seeded once (SB3 gives env i the seed `seed + i` at its first
reset) and the model constructed with `seed=seed`. An evaluation episode is `reset(seed=s)`.

Warm start (`spec.parent`) and resume (`spec.checkpoint_dir`): the model is built fresh from the
spec (its hyperparameters, its seed, its env), then the parent's parameters (policy, optimiser
states, PyTorch variables such as SAC's entropy coefficient) and its VecNormalize statistics are
copied in. Nothing of the parent's seed, RNG state, env or replay buffer is carried over:
`PPO.load` would re-seed the child with the seed saved in the parent, and children of one parent
with different seeds would come out identical. A warm start counts its timesteps from 0
(`learn(reset_num_timesteps=True)`: learning-rate schedules restart, the child trains
`spec.timesteps` more steps); a resume continues the interrupted count
(`reset_num_timesteps=False`) up to `spec.timesteps` in all. Off-policy algorithms start a warm
start with an empty replay buffer (and `learning_starts` steps of random actions).
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import BaseCallback, CallbackList
from stable_baselines3.common.logger import Logger
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.utils import set_random_seed
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv, VecNormalize

from workers import hyperparams as hp_mod
from workers.batched import BatchedPolicy
from workers.callbacks import EveryTimesteps, ProgressCallback, ProgressFn
from workers.envs import WeightedReward, adapter_for, make
from workers.hyperparams import ALGORITHMS
from workers.model_bytes import (
    LoadedModel,
    dump_model,
    load_model,
    model_hash,
    read_meta,
    read_norm,
)
from workers.model_bytes import read_parameters as _read_parameters
from workers.outcome import JobResult, TaskOutcome
from workers.rollout import EpisodeRecord, Rollout, rollout, rollouts
from workers.specs import JobSpec, TrainSpec, training_versions

__all__ = [
    "GROUP_EPISODES",
    "Built",
    "EpisodeRecord",
    "JobResult",
    "JobSpec",
    "TaskOutcome",
    "TrainOutput",
    "TrainSpec",
    "build_model",
    "episode_groups",
    "evaluate",
    "run_job",
    "single_thread",
    "train",
]

PROGRESS_EVERY = 2048
"""Timesteps between two progress reports."""
CHECKPOINTS_KEPT = 2


@dataclass(frozen=True)
class TrainOutput:
    model: bytes = field(repr=False)
    model_hash: str
    timesteps: int
    seconds: float
    resumed_from: int = 0  # timesteps of the checkpoint this training resumed from (0: none)


@contextmanager
def single_thread() -> Iterator[None]:
    """Pin torch to one thread (one Ray task = one CPU); restore the previous count after."""
    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(previous)


def _env_factory(env_id: str, weights: Mapping[str, float]) -> Callable[[], Any]:
    def factory() -> Any:
        # Monitor sits below the weighting: the logged episode return is the env's own.
        return WeightedReward(Monitor(make(env_id)), weights, default_weight=1.0)

    return factory


def make_train_env(
    env_id: str, weights: Mapping[str, float], hyperparams: Mapping[str, Any]
) -> tuple[VecEnv, VecNormalize | None]:
    """The training VecEnv (one process: a DummyVecEnv), VecNormalize-wrapped when configured."""
    venv: VecEnv = DummyVecEnv([_env_factory(env_id, weights)] * hyperparams["n_envs"])
    norm_kwargs = hp_mod.normalize_kwargs(hyperparams)
    if norm_kwargs is None:
        return venv, None
    vecnorm = VecNormalize(venv, **norm_kwargs)
    return vecnorm, vecnorm


@dataclass
class Built:
    """A model ready to learn: what `train` runs (exposed for tests and benchmarks)."""

    model: BaseAlgorithm
    venv: VecEnv
    vecnorm: VecNormalize | None
    hyperparams: dict[str, Any]
    start_timesteps: int  # > 0 when resuming from a checkpoint
    checkpoint: Path | None


def build_model(spec: TrainSpec) -> Built:
    """Build the env and the model of `spec`, seeded; copy in the parent or the checkpoint."""
    hp = spec.resolved_hyperparams()
    # --- seeding (ALGORITHM.md section 8): the one place a training is seeded ---------------
    set_random_seed(spec.seed)  # python, numpy, torch: the policy's initial weights
    venv, vecnorm = make_train_env(spec.env_id, spec.weights, hp)
    venv.seed(spec.seed)  # env i gets seed + i at its first reset
    action_dim = int(venv.action_space.shape[0]) if venv.action_space.shape else 1
    model = ALGORITHMS[spec.algo](
        env=venv,
        seed=spec.seed,  # re-seeds python/numpy/torch, the env and the action space alike
        device="cpu",
        verbose=0,
        tensorboard_log=spec.tensorboard_dir,
        **hp_mod.sb3_kwargs(hp, action_dim),
    )
    if spec.tensorboard_dir is None:
        # SB3's own logger would make an empty folder in the temp dir at every `learn`
        # (`configure(None)`); one that writes nowhere records the same and makes none.
        model.set_logger(Logger(folder=None, output_formats=[]))
    # -------------------------------------------------------------------------------------------
    checkpoint = _latest_checkpoint(spec)
    start = 0
    try:
        if checkpoint is not None:
            data = checkpoint.read_bytes()
            _copy_in(model, vecnorm, data, what=f"checkpoint {checkpoint}")
            start = int(read_meta(data)["timesteps"])
            model.num_timesteps = start
        elif spec.parent is not None:
            _copy_in(model, vecnorm, spec.parent, what="parent")
    except BaseException:
        venv.close()
        raise
    return Built(model, venv, vecnorm, hp, start, checkpoint)


def _copy_in(model: BaseAlgorithm, vecnorm: VecNormalize | None, data: bytes, *, what: str) -> None:
    """Parameters, optimiser states, PyTorch variables and normalisation statistics of `data`."""
    params, variables = _read_parameters(data)
    try:
        model.set_parameters(params, exact_match=True, device="cpu")
        for name, value in variables.items():
            if value is not None:
                target = model
                *path, last = name.split(".")
                for part in path:
                    target = getattr(target, part)
                getattr(target, last).data.copy_(value.data)
    except (RuntimeError, ValueError, AttributeError) as exc:
        raise ValueError(f"{what}: its parameters do not fit this spec's model: {exc}") from exc
    norm = read_norm(data)
    if (norm is None) != (vecnorm is None):
        raise ValueError(f"{what}: normalisation differs (the {what} has {norm is not None})")
    if norm is not None and vecnorm is not None:
        norm.apply_to(vecnorm)


def artifact_meta(
    spec: TrainSpec, hyperparams: Mapping[str, Any], timesteps: int
) -> dict[str, Any]:
    """What a model artifact says it is (`workers.model_bytes.dump_model`'s `meta`)."""
    return {
        "algo": spec.algo,
        "env_id": spec.env_id,
        "timesteps": int(timesteps),
        "seed": spec.seed,
        "weights": dict(spec.weights),
        "hyperparams": dict(hyperparams),
        "parent_hash": None if spec.parent is None else model_hash(spec.parent),
        "training_identity": spec.identity(),
        "versions": training_versions(),
    }


def _checkpoint_prefix(spec: TrainSpec) -> str:
    return f"ckpt-{spec.identity()[:16]}-"


def _latest_checkpoint(spec: TrainSpec) -> Path | None:
    if not spec.checkpoint_dir:
        return None
    folder = Path(spec.checkpoint_dir)
    found = sorted(folder.glob(_checkpoint_prefix(spec) + "*.minsub")) if folder.is_dir() else []
    return found[-1] if found else None


def _save_checkpoint(spec: TrainSpec, built: Built, timesteps: int) -> None:
    assert spec.checkpoint_dir is not None
    folder = Path(spec.checkpoint_dir)
    folder.mkdir(parents=True, exist_ok=True)
    data = dump_model(
        built.model, built.vecnorm, meta=artifact_meta(spec, built.hyperparams, timesteps)
    )
    path = folder / f"{_checkpoint_prefix(spec)}{timesteps:012d}.minsub"
    tmp = path.with_suffix(".tmp")
    tmp.write_bytes(data)
    os.replace(tmp, path)  # atomic: a crash never leaves a half-written checkpoint
    for old in sorted(folder.glob(_checkpoint_prefix(spec) + "*.minsub"))[:-CHECKPOINTS_KEPT]:
        old.unlink(missing_ok=True)


def train(spec: TrainSpec, *, progress: ProgressFn | None = None) -> TrainOutput:
    """Train `spec`; `progress(done, total)` is called every `PROGRESS_EVERY` timesteps."""
    if spec.checkpoint_every and not spec.checkpoint_dir:
        raise ValueError("checkpoint_dir: required when checkpoint_every > 0")
    t0 = time.perf_counter()
    with single_thread():
        built = build_model(spec)
        callbacks: list[BaseCallback] = []
        if progress is not None:
            callbacks.append(ProgressCallback(progress, spec.timesteps, every=PROGRESS_EVERY))
        if spec.checkpoint_every:
            callbacks.append(
                EveryTimesteps(spec.checkpoint_every, lambda n: _save_checkpoint(spec, built, n))
            )
        remaining = spec.timesteps - built.start_timesteps
        try:
            if remaining > 0:
                built.model.learn(
                    remaining,
                    callback=CallbackList(callbacks) if callbacks else None,
                    reset_num_timesteps=built.checkpoint is None,
                    tb_log_name=f"{spec.algo}-seed{spec.seed}",
                )
            elif progress is not None:
                progress(spec.timesteps, spec.timesteps)
            done = int(built.model.num_timesteps)
            data = dump_model(
                built.model, built.vecnorm, meta=artifact_meta(spec, built.hyperparams, done)
            )
        finally:
            built.venv.close()
    return TrainOutput(
        model=data,
        model_hash=model_hash(data),
        timesteps=done,
        seconds=time.perf_counter() - t0,
        resumed_from=built.start_timesteps,
    )


GROUP_EPISODES = 5
"""At most this many episodes of an `evaluate` call run side by side at a time: fewer worlds in
turn take less of the cache per step, while each policy call still serves several rows
(docs/DESIGN-NOTES.md, "Evaluation side by side"; the measurements in docs/BENCHMARKS.md,
"Groups of five"). The grouping cannot change an episode: each is a function of its env, its
seed and the policy's row-exact actions."""


def episode_groups(seeds: Sequence[int], most: int = GROUP_EPISODES) -> list[list[int]]:
    """`seeds` in order, cut into the fewest groups of at most `most`, of sizes as equal as can
    be (20 -> 4 x 5; 7 -> 4 + 3; a selection round's 5 -> one group)."""
    if most < 1:
        raise ValueError(f"group_episodes: at least 1 episode a group, not {most}")
    seeds = [int(s) for s in seeds]
    count = -(-len(seeds) // most)
    size, extra = divmod(len(seeds), count) if count else (0, 0)
    groups, start = [], 0
    for i in range(count):
        end = start + size + (i < extra)
        groups.append(seeds[start:end])
        start = end
    return groups


def evaluate(
    model: bytes | LoadedModel | BatchedPolicy,
    env_id: str,
    seeds: Sequence[int],
    *,
    side_by_side: bool = True,
    group_episodes: int = GROUP_EPISODES,
) -> list[EpisodeRecord]:
    """One deterministic episode per seed on `env_id` (the env's own reward, all components).

    Each episode gets an env of its own: BipedalWalker keeps its Box2D world (terrain bodies,
    contacts) across `reset(seed)`, so in a shared env an episode depended on the episodes run
    before it (seed 20 returned 257.6 alone and -29.2 after seeds 18 and 19). With one env per
    episode an episode is a function of (model, env, seed) only, whatever chunk it runs in.

    The episodes run side by side in groups of at most `group_episodes` (`episode_groups`), one
    batched policy call per step of a group (`workers.rollout.rollouts` with a `BatchedPolicy`);
    ``side_by_side=False`` runs them one after another with ``predict`` per step, the evaluator
    before it, which gives the same episodes bit for bit."""
    if isinstance(model, BatchedPolicy):
        loaded = model.loaded
    else:
        loaded = model if isinstance(model, LoadedModel) else load_model(model)
    adapter_for(env_id)  # a clear ValueError for an unknown env id
    policy: BatchedPolicy | None = None
    if side_by_side:
        policy = model if isinstance(model, BatchedPolicy) else BatchedPolicy(loaded)
    done: list[Rollout] = []
    with single_thread():
        most = group_episodes if side_by_side else 1
        for group in episode_groups(seeds, most):
            envs: list[Any] = []
            try:
                for _ in group:
                    envs.append(env := make(env_id))
                    expected = loaded.model.observation_space.shape
                    if env.observation_space.shape != expected:
                        raise ValueError(
                            f"env_id: {env_id!r} observations have shape "
                            f"{env.observation_space.shape}, the model expects {expected}"
                        )
                if policy is not None:
                    done += rollouts(policy, envs, env_id, group)
                else:
                    done.append(rollout(loaded.act, envs[0], env_id, group[0]))
            finally:
                for env in envs:
                    env.close()
    return [r.record for r in done]


def run_job(spec: JobSpec, *, progress: ProgressFn | None = None) -> JobResult:
    """Train (unless the job only evaluates its parent), then evaluate on `env_id` and
    `eval_env_ids`, all on `eval_seeds`."""
    if spec.train is None:
        if spec.parent is None:
            raise ValueError("parent: an evaluation-only job needs its model's bytes")
        t0 = time.perf_counter()
        episodes = _evaluate_all(load_model(spec.parent), spec)
        return JobResult(None, None, 0, episodes, 0.0, time.perf_counter() - t0)
    out = train(spec.train, progress=progress)
    t0 = time.perf_counter()
    episodes = _evaluate_all(load_model(out.model), spec)
    return JobResult(
        model=out.model,
        model_hash=out.model_hash,
        timesteps=out.timesteps,
        episodes=episodes,
        train_seconds=out.seconds,
        eval_seconds=time.perf_counter() - t0,
        resumed_from=out.resumed_from,
    )


def _evaluate_all(loaded: LoadedModel, spec: JobSpec) -> tuple[EpisodeRecord, ...]:
    policy = BatchedPolicy(loaded)
    return tuple(
        ep
        for env_id in (spec.env_id, *spec.eval_env_ids)
        for ep in evaluate(policy, env_id, spec.eval_seeds)
    )
