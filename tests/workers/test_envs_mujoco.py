"""MuJoCo adapters: registered always; checked against the real envs when mujoco is installed."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from workers.envs import adapter_for, horizon, known_env_ids, make
from workers.envs.mujoco import MUJOCO_INFO_KEYS

ENV_IDS = sorted(MUJOCO_INFO_KEYS)


def test_registered_without_mujoco() -> None:
    for env_id in ("Hopper-v5", "Walker2d-v5", "HalfCheetah-v5", "Ant-v5", "Humanoid-v5"):
        assert env_id in known_env_ids()
        adapter = adapter_for(env_id)
        assert "ctrl" in adapter.rate_components
        assert adapter.failure_component is None
    assert adapter_for("Swimmer-v5").components == ("forward", "ctrl")
    assert "Hopper-v4" not in known_env_ids()  # its info has no reward terms


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_components_sum_and_check_env(env_id: str) -> None:
    pytest.importorskip("mujoco")
    from gymnasium.utils.env_checker import check_env

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        env = make(env_id)
        check_env(make(env_id), skip_render_check=True)  # rendering needs a display
    unhealthy_ends = MUJOCO_INFO_KEYS[env_id][1]
    env.reset(seed=0)
    env.action_space.seed(0)
    outcomes = set()
    for _ in range(300):
        _, reward, terminated, truncated, info = env.step(env.action_space.sample())
        comps = info["reward_components"]
        assert tuple(comps) == adapter_for(env_id).components
        assert abs(sum(comps.values()) - float(reward)) <= 1e-6
        assert comps["ctrl"] <= 0.0
        if terminated or truncated:
            outcomes.add(info["outcome"])
            if terminated:
                assert unhealthy_ends and info["outcome"] == "failure"
            env.reset()
    assert horizon(env) == 1000


def test_mismatched_info_is_refused() -> None:
    pytest.importorskip("mujoco")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        env = make("Ant-v4", use_contact_forces=True)  # its info["reward_ctrl"] is then wrong
    env.reset(seed=0)
    with pytest.raises(RuntimeError, match="do not add up"):
        for _ in range(50):
            env.step(np.ones(env.action_space.shape, dtype=np.float32))
