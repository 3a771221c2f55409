"""One deterministic evaluation episode: the loop that `evaluate` and `render` share."""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import gymnasium as gym

from workers.envs import adapter_for, horizon

if TYPE_CHECKING:  # torch: an `EpisodeRecord` unpickles without it (workers.outcome)
    from workers.models import LoadedModel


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
    return rollout(loaded.act, env, env_id, seed, max_steps=max_steps, on_step=on_step).record


@dataclass(frozen=True)
class Rollout:
    """An episode and whether the env itself ended it (not a `max_steps` cut)."""

    record: EpisodeRecord
    ended: bool


def rollout(
    act: Callable[[Any], Any],
    env: gym.Env[Any, Any],
    env_id: str,
    seed: int,
    *,
    max_steps: int | None = None,
    on_step: Callable[[gym.Env[Any, Any]], None] | None = None,
) -> Rollout:
    """The loop of `run_episode`, with any action source: `act(obs)` gives each step's action
    (a policy, or recorded actions replayed in order, `workers.demonstrators`)."""
    components = adapter_for(env_id).components
    sums: dict[str, list[float]] = {k: [] for k in components}
    rewards: list[float] = []
    obs, _ = env.reset(seed=seed)
    if on_step is not None:
        on_step(env)
    outcome, ended = "time_limit", False
    while max_steps is None or len(rewards) < max_steps:
        obs, reward, terminated, truncated, info = env.step(act(obs))
        rewards.append(float(reward))
        for k, v in info["reward_components"].items():
            sums[k].append(v)
        if on_step is not None:
            on_step(env)
        if terminated or truncated:
            outcome = str(info.get("outcome", "failure" if terminated else "time_limit"))
            ended = True
            break
    record = EpisodeRecord(
        env_id=env_id,
        seed=seed,
        length=len(rewards),
        env_return=math.fsum(rewards),
        costs={k: 0.0 - math.fsum(v) for k, v in sums.items()},  # 0.0, never -0.0
        outcome=outcome,
        horizon=horizon(env),
    )
    return Rollout(record, ended)
