"""One deterministic evaluation episode: the loop that `evaluate` and `render` share."""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import gymnasium as gym

from workers.envs import adapter_for, horizon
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
    components = adapter_for(env_id).components
    sums: dict[str, list[float]] = {k: [] for k in components}
    rewards: list[float] = []
    obs, _ = env.reset(seed=seed)
    if on_step is not None:
        on_step(env)
    outcome = "time_limit"
    while max_steps is None or len(rewards) < max_steps:
        obs, reward, terminated, truncated, info = env.step(loaded.act(obs))
        rewards.append(float(reward))
        for k, v in info["reward_components"].items():
            sums[k].append(v)
        if on_step is not None:
            on_step(env)
        if terminated or truncated:
            outcome = str(info.get("outcome", "failure" if terminated else "time_limit"))
            break
    return EpisodeRecord(
        env_id=env_id,
        seed=seed,
        length=len(rewards),
        env_return=math.fsum(rewards),
        costs={k: 0.0 - math.fsum(v) for k, v in sums.items()},  # 0.0, never -0.0
        outcome=outcome,
        horizon=horizon(env),
    )
