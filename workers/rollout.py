"""Deterministic evaluation episodes, side by side: the loop that `evaluate`, `render` and the
demonstrators' replay share."""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import gymnasium as gym
import numpy as np

from workers.envs import adapter_for, horizon

if TYPE_CHECKING:  # torch: an `EpisodeRecord` unpickles without it (workers.outcome)
    from workers.model_bytes import LoadedModel


@dataclass(frozen=True)
class EpisodeRecord:
    """One evaluation episode (plain data).

    `costs[k]` is `c_k = -sum_t r_k,t` for every reward component of the env (ALGORITHM.md
    section 1), so `sum(costs.values()) == -env_return` up to float rounding.
    """

    env_id: str
    seed: int
    length: int
    env_return: float
    costs: Mapping[str, float]
    outcome: str  # "success" | "failure" | "time_limit"
    horizon: int  # the env's step limit


def run_episode(
    loaded: LoadedModel,
    env: gym.Env[Any, Any],
    env_id: str,
    seed: int,
    *,
    max_steps: int | None = None,
    on_step: Callable[[gym.Env[Any, Any]], None] | None = None,
) -> EpisodeRecord:
    """Run one episode from `env.reset(seed=seed)` with deterministic actions.

    `env` comes from `workers.envs.make(env_id)` (unweighted: the env's own reward). `on_step` is
    called after the reset and after every step (rendering). `max_steps` cuts the episode short;
    it is then recorded as "time_limit".
    """
    from workers.batched import BatchedPolicy  # torch: not for an EpisodeRecord's unpickling

    act = BatchedPolicy(loaded)
    return rollouts(act, [env], env_id, [seed], max_steps=max_steps, on_step=on_step)[0].record


@dataclass(frozen=True)
class Rollout:
    """An episode and whether the env itself ended it (not a `max_steps` cut)."""

    record: EpisodeRecord
    ended: bool


class _Episode:
    """The running sums of one episode in `rollouts`."""

    def __init__(self, env: gym.Env[Any, Any], seed: int, components: tuple[str, ...]) -> None:
        self.env = env
        self.seed = seed
        self.sums: dict[str, list[float]] = {k: [] for k in components}
        self.rewards: list[float] = []
        self.outcome, self.ended = "time_limit", False
        self.obs, _ = env.reset(seed=seed)

    def record(self, env_id: str) -> Rollout:
        record = EpisodeRecord(
            env_id=env_id,
            seed=self.seed,
            length=len(self.rewards),
            env_return=math.fsum(self.rewards),
            costs={k: 0.0 - math.fsum(v) for k, v in self.sums.items()},  # 0.0, never -0.0
            outcome=self.outcome,
            horizon=horizon(self.env),
        )
        return Rollout(record, self.ended)


def rollouts(
    act: Callable[[np.ndarray], np.ndarray],
    envs: Sequence[gym.Env[Any, Any]],
    env_id: str,
    seeds: Sequence[int],
    *,
    max_steps: int | None = None,
    on_step: Callable[[gym.Env[Any, Any]], None] | None = None,
) -> list[Rollout]:
    """Episodes side by side, one per (env, seed): each from its own `env.reset(seed=seed)`.

    Each step, the live episodes' observations go to `act` as one array (shape
    ``(n_live, *observation_shape)``; a :class:`workers.batched.BatchedPolicy`, or any function
    that returns one action per row), and each env steps with its row's action; an episode that
    ends drops out. An episode is a function of its env, seed and actions only: the envs share
    nothing, and `act` must give each row what it would give that row alone (BatchedPolicy
    does, bit for bit). `on_step(env)` is called after each reset and step; `max_steps` cuts every
    episode at that length (recorded as "time_limit", `Rollout.ended` False).
    """
    if len(envs) != len(seeds):
        raise ValueError(f"rollouts: {len(envs)} envs for {len(seeds)} seeds")
    components = adapter_for(env_id).components
    episodes = [_Episode(env, int(seed), components) for env, seed in zip(envs, seeds, strict=True)]
    if on_step is not None:
        for ep in episodes:
            on_step(ep.env)
    live = list(episodes)
    while live and (max_steps is None or len(live[0].rewards) < max_steps):
        actions = act(np.stack([ep.obs for ep in live]))
        still: list[_Episode] = []
        for ep, action in zip(live, actions, strict=True):
            ep.obs, reward, terminated, truncated, info = ep.env.step(action)
            ep.rewards.append(float(reward))
            for k, v in info["reward_components"].items():
                ep.sums[k].append(v)
            if on_step is not None:
                on_step(ep.env)
            if terminated or truncated:
                ep.outcome = str(info.get("outcome", "failure" if terminated else "time_limit"))
                ep.ended = True
            else:
                still.append(ep)
        live = still
    return [ep.record(env_id) for ep in episodes]


def rollout(
    act: Callable[[Any], Any],
    env: gym.Env[Any, Any],
    env_id: str,
    seed: int,
    *,
    max_steps: int | None = None,
    on_step: Callable[[gym.Env[Any, Any]], None] | None = None,
) -> Rollout:
    """One episode of `rollouts`, with a per-observation action source: `act(obs)` gives each
    step's action (recorded actions replayed in order, `workers.demonstrators`)."""

    def one_row(obs: np.ndarray) -> np.ndarray:
        return np.asarray(act(obs[0]))[None]

    return rollouts(one_row, [env], env_id, [seed], max_steps=max_steps, on_step=on_step)[0]
