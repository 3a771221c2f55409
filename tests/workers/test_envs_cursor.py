"""minsub/CursorPointing-v0: determinism, conflicting components, and PPO learning it."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np
import pytest

from workers.envs import CURSOR_ENV_ID, CursorPointingEnv, adapter_for, make, register_adapter
from workers.envs.cursor import CURSOR_ADAPTER, CURSOR_COMPONENTS
from workers.envs.registry import _ADAPTERS

Policy = Callable[[np.ndarray, gym.Env[Any, Any]], np.ndarray]


def _episode(env: gym.Env[Any, Any], policy: Policy, seed: int) -> dict[str, Any]:
    obs, _ = env.reset(seed=seed)
    env.action_space.seed(seed)
    costs = dict.fromkeys(CURSOR_COMPONENTS, 0.0)
    ret, steps, observations = 0.0, 0, [obs]
    while True:
        obs, reward, terminated, truncated, info = env.step(policy(obs, env))
        observations.append(obs)
        ret += float(reward)
        steps += 1
        for k, v in info["reward_components"].items():
            costs[k] -= v
        if terminated or truncated:
            return {
                "return": ret,
                "steps": steps,
                "costs": costs,
                "outcome": info["outcome"],
                "obs": np.array(observations),
            }


def _random(obs: np.ndarray, env: gym.Env[Any, Any]) -> np.ndarray:
    action: np.ndarray = env.action_space.sample()
    return action


def _pointer(speed: float, click_radius: float) -> Policy:
    """Move straight at the target at ``speed``; stop (click) once within ``click_radius``."""

    def policy(obs: np.ndarray, env: gym.Env[Any, Any]) -> np.ndarray:
        delta = obs[2:].astype(np.float64)
        dist = float(np.linalg.norm(delta))
        if dist <= click_radius:
            return np.zeros(2, dtype=np.float32)
        s = min(speed, dist / 0.05)  # do not overshoot (max_speed is 0.05 a step)
        return (delta / dist * s).astype(np.float32)

    return policy


def _mean_costs(policy: Policy, episodes: int = 60) -> dict[str, float]:
    env = make(CURSOR_ENV_ID)
    eps = [_episode(env, policy, 500 + i) for i in range(episodes)]
    assert all(e["outcome"] == "success" for e in eps)
    return {k: float(np.mean([e["costs"][k] for e in eps])) for k in CURSOR_COMPONENTS}


def test_spaces_and_registration() -> None:
    env = make(CURSOR_ENV_ID)
    assert env.observation_space.shape == (4,) and env.observation_space.dtype == np.float32
    assert env.action_space.shape == (2,) and env.action_space.dtype == np.float32
    assert env.spec is not None and env.spec.max_episode_steps == 100
    assert isinstance(env.unwrapped, CursorPointingEnv)
    assert adapter_for(CURSOR_ENV_ID).components == CURSOR_COMPONENTS
    import workers.envs.cursor as cursor

    cursor._register()  # importing twice / registering twice is harmless
    assert CURSOR_ENV_ID in gym.registry


def test_seeded_determinism() -> None:
    a = _episode(make(CURSOR_ENV_ID), _random, seed=42)
    b = _episode(make(CURSOR_ENV_ID), _random, seed=42)
    c = _episode(make(CURSOR_ENV_ID), _random, seed=43)
    np.testing.assert_array_equal(a["obs"], b["obs"])
    assert a["costs"] == b["costs"] and a["outcome"] == b["outcome"]
    assert a["obs"][0].tolist() != c["obs"][0].tolist()


def test_components_sum_and_outcomes() -> None:
    env = make(CURSOR_ENV_ID)
    outcomes = set()
    for seed in range(150):
        obs, _ = env.reset(seed=seed)
        env.action_space.seed(seed)
        while True:
            obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
            assert env.observation_space.contains(obs)
            comps = info["reward_components"]
            assert abs(sum(comps.values()) - float(reward)) <= 1e-9
            assert comps["time"] < 0 and comps["effort"] <= 0 and comps["out"] <= 0
            if not (terminated or truncated):
                assert comps["precision"] == 0.0
            if terminated or truncated:
                outcomes.add(info["outcome"])
                assert (info["outcome"] == "failure") == (comps["out"] != 0.0)
                break
    assert outcomes == {"success", "failure", "time_limit"}  # random play hits all three


def test_components_conflict() -> None:
    """No pointing policy is best on time, effort and precision at once."""
    slow = _mean_costs(_pointer(speed=0.5, click_radius=0.05))
    fast = _mean_costs(_pointer(speed=1.0, click_radius=0.05))
    # Faster costs more effort and saves time.
    assert fast["time"] < slow["time"] and fast["effort"] > slow["effort"]
    # Clicking at the rim saves time; clicking near the centre is more precise.
    rim = _mean_costs(_pointer(speed=0.7, click_radius=0.095))
    centre = _mean_costs(_pointer(speed=0.7, click_radius=0.02))
    assert rim["time"] < centre["time"] and rim["precision"] > centre["precision"]


def test_invalid_parameters() -> None:
    with pytest.raises(ValueError, match="max_speed"):
        CursorPointingEnv(max_speed=0.0)
    with pytest.raises(ValueError, match="effort_cost"):
        CursorPointingEnv(effort_cost=float("nan"))
    with pytest.raises(ValueError, match="max_steps"):
        CursorPointingEnv(max_steps=0)


def test_own_step_limit_charges_the_end_point_error() -> None:
    env = make(CURSOR_ENV_ID, max_steps=10, max_episode_steps=10)
    env.reset(seed=0)
    for _ in range(10):
        *_, truncated, info = env.step(np.zeros(2, dtype=np.float32))
    assert truncated and info["outcome"] == "time_limit"
    assert info["reward_components"]["precision"] == pytest.approx(-0.2 * info["distance"] / 0.1)


@pytest.mark.slow
def test_ppo_learns_better_than_random_in_20k_steps() -> None:
    """PPO (SB3 defaults but n_steps=512 with 4 envs), 20,000 steps, one thread."""
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.env_util import make_vec_env

    torch.set_num_threads(1)
    venv = make_vec_env(lambda: make(CURSOR_ENV_ID), n_envs=4, seed=0)
    model = PPO("MlpPolicy", venv, n_steps=512, seed=0, device="cpu", verbose=0)
    model.learn(total_timesteps=20_000)

    def trained(obs: np.ndarray, env: gym.Env[Any, Any]) -> np.ndarray:
        action, _ = model.predict(obs, deterministic=True)
        return np.asarray(action, dtype=np.float32)

    env = make(CURSOR_ENV_ID)
    seeds = range(10_000, 10_020)
    ppo = [_episode(env, trained, s) for s in seeds]
    rnd = [_episode(env, _random, s) for s in seeds]
    ppo_return = float(np.mean([e["return"] for e in ppo]))
    rnd_return = float(np.mean([e["return"] for e in rnd]))
    ppo_success = np.mean([e["outcome"] == "success" for e in ppo])
    # Measured (docs/ENVIRONMENTS.md): PPO about +0.07 with every episode a success, random about
    # -3.8 with 1 success in 20. Loose thresholds:
    assert ppo_return > rnd_return + 2.0
    assert ppo_success >= 0.5


def test_registered_step_limit_is_the_envs_own() -> None:
    env_id = "minsub-test/CursorShort-v0"
    gym.register(
        id=env_id, entry_point="workers.envs.cursor:CursorPointingEnv", max_episode_steps=7
    )
    try:
        register_adapter(env_id, CURSOR_ADAPTER)
        env = make(env_id)
        env.reset(seed=0)
        for _ in range(7):
            *_, truncated, info = env.step(np.zeros(2, dtype=np.float32))
        assert truncated and info["outcome"] == "time_limit"
        assert info["reward_components"]["precision"] < 0.0  # charged by the env itself
    finally:
        _ADAPTERS.pop(env_id, None)
        gym.registry.pop(env_id, None)


def test_rgb_array_render_draws_target_and_cursor() -> None:
    env = make(CURSOR_ENV_ID, render_mode="rgb_array")
    env.reset(seed=4)
    first = env.render()
    assert (
        isinstance(first, np.ndarray) and first.shape == (160, 160, 3) and first.dtype == np.uint8
    )
    red = (first == (220, 50, 50)).all(axis=-1)
    green = (first == (60, 170, 60)).all(axis=-1)
    assert red.any() and green.any()
    for _ in range(5):
        env.step(np.array([1.0, 0.0], dtype=np.float32))
    moved = env.render()
    assert isinstance(moved, np.ndarray)
    # The cursor moved right, and its path stays drawn behind it.
    assert (
        np.argwhere((moved == (220, 50, 50)).all(axis=-1))[:, 1].mean()
        > np.argwhere(red)[:, 1].mean()
    )
    assert (moved == (70, 110, 220)).all(axis=-1).any()
    with pytest.raises(ValueError, match="render_mode"):
        CursorPointingEnv(render_mode="human")
