"""BipedalWalker reward components: ALGORITHM.md section 1, checked against the env's own reward."""

from __future__ import annotations

from collections import Counter
from typing import Any

import numpy as np
import pytest
from gymnasium.envs.box2d import bipedal_walker as bw

from workers.envs import BipedalComponents, make

TOL = 1e-6
VARIANTS = ["BipedalWalker-v3", "BipedalWalkerHardcore-v3"]


def _check_step(
    reward: float, comps: dict[str, float], terminated: bool, info: dict[str, Any]
) -> None:
    assert set(comps) == {"progress", "posture", "torque", "fall"}
    assert all(isinstance(v, float) for v in comps.values())
    assert abs(sum(comps.values()) - float(reward)) <= TOL, (reward, comps)
    assert comps["torque"] <= 0.0
    if comps["fall"] != 0.0:
        assert comps == {"progress": 0.0, "posture": 0.0, "torque": 0.0, "fall": -100.0}
        assert terminated and info["outcome"] == "failure"


@pytest.mark.parametrize("env_id", VARIANTS)
def test_components_sum_to_reward_on_random_steps(env_id: str) -> None:
    """4,000+ random-action steps, including actions outside [-1, 1] and float64 actions."""
    env = make(env_id)
    assert isinstance(env, BipedalComponents)
    rng = np.random.default_rng(2026)
    steps, episode, outcomes = 0, 0, Counter[str]()
    max_residual = 0.0
    while steps < 4_000:
        env.reset(seed=episode)
        # Short episodes (many falls and resets) and a few long ones, within a modest budget.
        limit = 1_000 if episode % 6 == 5 else 150
        scale = 1.5 if episode % 3 == 2 else 1.0  # |a| > 1: the env clips inside the torque term
        dtype = np.float64 if episode % 2 else np.float32
        for t in range(limit):
            action = (scale * rng.uniform(-1.0, 1.0, size=4)).astype(dtype)
            _, reward, terminated, truncated, info = env.step(action)
            comps = info["reward_components"]
            _check_step(float(reward), comps, terminated, info)
            # The state-derived split alone (before the float32 rounding residual is folded into
            # posture) already meets the tolerance.
            max_residual = max(max_residual, abs(env.last_residual))
            steps += 1
            if t == 0 and episode == 0:
                # The first step after reset already has a previous shaping (reset's own step).
                assert comps["progress"] != 0.0
            if terminated or truncated:
                outcomes[info["outcome"]] += 1
                break
        episode += 1
    assert steps >= 4_000
    assert max_residual <= TOL
    assert outcomes["failure"] > 0  # the fall component was exercised


@pytest.mark.parametrize("env_id", VARIANTS)
def test_components_match_the_formulas(env_id: str) -> None:
    env = make(env_id)
    env.reset(seed=7)
    walker = env.unwrapped
    assert isinstance(walker, bw.BipedalWalker)
    hull = walker.hull
    assert hull is not None
    x0, a0 = hull.position[0], hull.angle
    action = np.array([0.5, -2.0, 0.0, -0.25], dtype=np.float32)
    _, reward, *_, info = env.step(action)
    hull = walker.hull
    assert hull is not None
    comps = info["reward_components"]
    assert comps["progress"] == pytest.approx(130 * (hull.position[0] - x0) / bw.SCALE, abs=1e-9)
    assert comps["posture"] == pytest.approx(-5 * (abs(hull.angle) - abs(a0)), abs=TOL)
    expected_torque = -0.00035 * bw.MOTORS_TORQUE * (0.5 + 1.0 + 0.0 + 0.25)
    assert comps["torque"] == pytest.approx(expected_torque, abs=1e-9)
    assert comps["fall"] == 0.0
    # Lists are accepted too (the env iterates the action).
    _, reward, *_, info = env.step([0.1, 0.1, 0.1, 0.1])
    assert abs(sum(info["reward_components"].values()) - float(reward)) <= TOL


def test_success_outcome_at_the_end_of_the_map() -> None:
    env = make("BipedalWalker-v3")
    env.reset(seed=0)
    walker = env.unwrapped
    assert isinstance(walker, bw.BipedalWalker)
    assert walker.hull is not None
    # Carry the whole walker past the finish line (hull and legs together).
    dx = (bw.TERRAIN_LENGTH - bw.TERRAIN_GRASS) * bw.TERRAIN_STEP + 2.0 - walker.hull.position[0]
    for body in [walker.hull, *walker.legs]:
        body.position = (body.position[0] + dx, body.position[1] + 0.1)
    _, reward, terminated, _, info = env.step(np.zeros(4, dtype=np.float32))
    comps = info["reward_components"]
    assert terminated and info["outcome"] == "success"
    assert comps["fall"] == 0.0 and comps["progress"] > 100
    assert abs(sum(comps.values()) - float(reward)) <= TOL


def test_fall_outcome_when_leaving_the_map_to_the_left() -> None:
    env = make("BipedalWalker-v3")
    env.reset(seed=0)
    walker = env.unwrapped
    assert isinstance(walker, bw.BipedalWalker)
    assert walker.hull is not None
    dx = -walker.hull.position[0] - 1.0
    for body in [walker.hull, *walker.legs]:
        body.position = (body.position[0] + dx, body.position[1])
    _, reward, terminated, _, info = env.step(np.zeros(4, dtype=np.float32))
    assert terminated and float(reward) == -100.0
    assert info["reward_components"]["fall"] == -100.0 and info["outcome"] == "failure"


def test_time_limit_outcome_and_reset_restarts_tracking() -> None:
    env = make("BipedalWalker-v3", max_episode_steps=20)
    for seed in (0, 1):
        env.reset(seed=seed)
        for _ in range(20):
            _, reward, terminated, truncated, info = env.step(np.zeros(4, dtype=np.float32))
            assert abs(sum(info["reward_components"].values()) - float(reward)) <= TOL
        assert truncated and not terminated and info["outcome"] == "time_limit"


def test_reward_mismatch_is_detected() -> None:
    env = make("BipedalWalker-v3")
    assert isinstance(env, BipedalComponents)
    env.reset(seed=0)
    action = np.zeros(4, dtype=np.float32)
    _, reward, *_ = env.step(action)
    with pytest.raises(RuntimeError, match="has gymnasium's BipedalWalker reward changed"):
        env.split(action, float(reward) + 0.5, False, {})


def test_refuses_other_envs() -> None:
    with pytest.raises(ValueError, match="needs a BipedalWalker"):
        BipedalComponents(make("minsub/CursorPointing-v0"))
