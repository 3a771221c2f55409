"""The adapter registry, ``make``, the outcome logic, ``WeightedReward`` and vector-env use."""

from __future__ import annotations

import math
import warnings
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import workers.envs as envs
from workers.envs import (
    CURSOR_ENV_ID,
    EnvAdapter,
    InfoKeyComponents,
    RewardComponentsWrapper,
    WeightedReward,
    adapter_for,
    check_features,
    horizon,
    make,
    register_adapter,
)
from workers.envs.registry import _ADAPTERS

BIPEDAL = "BipedalWalker-v3"


# --- the registry -------------------------------------------------------------------------------


def test_builtin_adapters_registered() -> None:
    known = envs.known_env_ids()
    for env_id in (BIPEDAL, "BipedalWalkerHardcore-v3", CURSOR_ENV_ID, "Hopper-v5", "Ant-v5"):
        assert env_id in known
    bw = adapter_for(BIPEDAL)
    assert bw.components == ("progress", "posture", "torque", "fall")
    assert bw.rate_components == frozenset({"torque"})
    assert bw.failure_component == "fall"
    assert bw.default_features == ("progress", "torque", "fall")
    assert adapter_for("Hopper-v5").rate_components == frozenset({"ctrl"})
    assert adapter_for("Ant-v5").rate_components == frozenset({"ctrl", "contact"})
    cursor = adapter_for(CURSOR_ENV_ID)
    assert cursor.rate_components == frozenset({"effort"})
    assert cursor.failure_component == "out"
    assert {"time", "effort", "precision"} <= set(cursor.default_features)


def test_unknown_env_id_lists_known_ones() -> None:
    with pytest.raises(ValueError, match=r"unknown env id 'NoSuchEnv-v0'.*BipedalWalker-v3"):
        adapter_for("NoSuchEnv-v0")
    # make refuses before building anything (CartPole exists in gymnasium but has no adapter).
    with pytest.raises(ValueError, match=r"unknown env id 'CartPole-v1'.*Known env ids"):
        make("CartPole-v1")
    with pytest.raises(ValueError, match="unknown env id"):
        check_features("NoSuchEnv-v0", ["progress"])


def test_check_features() -> None:
    assert check_features(BIPEDAL, ["progress", "torque"]) == ("progress", "torque")
    with pytest.raises(ValueError, match=r"unknown feature 'speed'.*available: progress, posture"):
        check_features(BIPEDAL, ["progress", "speed"])
    with pytest.raises(ValueError, match="duplicate"):
        check_features(BIPEDAL, ["torque", "torque"])
    with pytest.raises(ValueError, match="at least one"):
        check_features(BIPEDAL, [])


def _dummy_wrap(env: gym.Env[Any, Any]) -> gym.Env[Any, Any]:
    return env


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"components": ()}, "at least one component"),
        ({"components": ("a", "a")}, "duplicate"),
        ({"rate_components": frozenset({"z"})}, "rate_components"),
        ({"failure_component": "z"}, "failure_component"),
        ({"default_features": ("z",)}, "unknown feature 'z'"),
        ({"default_features": ()}, "default_features"),
    ],
)
def test_adapter_validation(kwargs: dict[str, Any], match: str) -> None:
    base: dict[str, Any] = {
        "components": ("a", "b"),
        "rate_components": frozenset({"b"}),
        "failure_component": None,
        "default_features": ("a",),
        "wrap": _dummy_wrap,
    }
    with pytest.raises(ValueError, match=match):
        EnvAdapter(**{**base, **kwargs})


def test_register_adapter_refuses_silent_override() -> None:
    adapter = EnvAdapter.from_info_keys({"x": "reward_x"})
    register_adapter("Test-Override-v0", adapter)
    try:
        register_adapter("Test-Override-v0", adapter)  # the same object again: fine
        other = EnvAdapter.from_info_keys({"y": "reward_y"})
        with pytest.raises(ValueError, match="already has an adapter"):
            register_adapter("Test-Override-v0", other)
        register_adapter("Test-Override-v0", other, replace=True)
        assert adapter_for("Test-Override-v0").components == ("y",)
    finally:
        _ADAPTERS.pop("Test-Override-v0", None)


def test_horizon() -> None:
    assert horizon(BIPEDAL) == 1600
    assert horizon("BipedalWalkerHardcore-v3") == 2000
    assert horizon(make(CURSOR_ENV_ID)) == 100
    assert horizon(make(BIPEDAL, max_episode_steps=50)) == 50
    with pytest.raises(ValueError, match="max_episode_steps"):
        horizon(envs.CursorPointingEnv())


# --- a user's own env, in a few lines -----------------------------------------------------------


class _TwoTermEnv(gym.Env[np.ndarray, np.ndarray]):
    """A toy env reporting its reward terms in info; terminates (fails) at x >= 3."""

    observation_space = gym.spaces.Box(-10.0, 10.0, shape=(1,), dtype=np.float32)
    action_space = gym.spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        self.x = 0.0
        return np.zeros(1, np.float32), {}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        a = float(np.clip(action[0], -1, 1))
        self.x += a
        fell = self.x >= 3.0
        info = {"r_move": a, "r_energy": -0.1 * a * a, "r_fell": -5.0 if fell else 0.0}
        return np.array([self.x], np.float32), sum(info.values()), fell, False, info


def test_user_adapter_in_a_few_lines() -> None:
    gym.register(id="minsub-test/TwoTerm-v0", entry_point=_TwoTermEnv, max_episode_steps=5)
    try:
        register_adapter(
            "minsub-test/TwoTerm-v0",
            EnvAdapter.from_info_keys(
                {"move": "r_move", "energy": "r_energy", "fell": "r_fell"},
                rate_components={"energy"},
                failure_component="fell",
            ),
        )
        env = make("minsub-test/TwoTerm-v0")
        env.reset(seed=0)
        outcomes = []
        for a in (1.0, 1.0, 1.0):
            _, r, te, tr, info = env.step(np.array([a], np.float32))
            assert math.isclose(sum(info["reward_components"].values()), float(r))
            outcomes.append(info.get("outcome"))
        assert outcomes == [None, None, "failure"]
        env.reset(seed=0)
        for _ in range(5):
            *_, te, tr, info = env.step(np.array([0.1], np.float32))
        assert (te, tr, info["outcome"]) == (False, True, "time_limit")
    finally:
        _ADAPTERS.pop("minsub-test/TwoTerm-v0", None)
        gym.registry.pop("minsub-test/TwoTerm-v0", None)


class _ScriptedEnv(gym.Env[np.ndarray, np.ndarray]):
    """Replays (reward, terminated, truncated, info) tuples."""

    observation_space = gym.spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)
    action_space = gym.spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)

    def __init__(self, script: list[tuple[float, bool, bool, dict[str, Any]]]) -> None:
        self.script = script

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        self.t = 0
        return np.zeros(1, np.float32), {}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        r, te, tr, info = self.script[self.t]
        self.t += 1
        return np.zeros(1, np.float32), r, te, tr, dict(info)


@pytest.mark.parametrize(
    ("terminated", "truncated", "fail_value", "on_termination", "expected"),
    [
        (True, False, -1.0, False, "failure"),
        (True, True, -1.0, False, "failure"),  # terminated wins over the time limit
        (True, False, 0.0, False, "success"),
        (True, False, 0.0, True, "failure"),
        (False, True, 0.0, False, "time_limit"),
        (False, True, 0.0, True, "time_limit"),
    ],
)
def test_outcome_rules(
    terminated: bool, truncated: bool, fail_value: float, on_termination: bool, expected: str
) -> None:
    first = {"r_a": 1.0, "r_f": 0.0}
    last = {"r_a": 1.0, "r_f": fail_value}
    env = InfoKeyComponents(
        _ScriptedEnv([(1.0, False, False, first), (1.0 + fail_value, terminated, truncated, last)]),
        {"a": "r_a", "f": "r_f"},
        failure_component="f",
        failure_on_termination=on_termination,
    )
    env.reset()
    *_, info1 = env.step(np.zeros(1, np.float32))
    assert "outcome" not in info1
    *_, info2 = env.step(np.zeros(1, np.float32))
    assert info2["outcome"] == expected


def test_info_key_components_errors() -> None:
    missing = InfoKeyComponents(_ScriptedEnv([(1.0, False, False, {"r_a": 1.0})]), {"b": "r_b"})
    missing.reset()
    with pytest.raises(RuntimeError, match="no key 'r_b'"):
        missing.step(np.zeros(1, np.float32))
    wrong = InfoKeyComponents(_ScriptedEnv([(2.0, False, False, {"r_a": 1.0})]), {"a": "r_a"})
    wrong.reset()
    with pytest.raises(RuntimeError, match="do not add up"):
        wrong.step(np.zeros(1, np.float32))
    with pytest.raises(ValueError, match="failure_component"):
        InfoKeyComponents(_ScriptedEnv([]), {"a": "r_a"}, failure_component="z")


def test_base_split_is_abstract() -> None:
    env = RewardComponentsWrapper(_ScriptedEnv([(0.0, False, False, {})]), ("a",))
    env.reset()
    with pytest.raises(NotImplementedError):
        env.step(np.zeros(1, np.float32))


# --- check_env on every adapted env (MuJoCo: tests/workers/test_envs_mujoco.py) -----------------


@pytest.mark.parametrize("env_id", ["BipedalWalker-v3", "BipedalWalkerHardcore-v3", CURSOR_ENV_ID])
def test_check_env(env_id: str) -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # "the env is wrapped": expected, make() wraps it
        check_env(make(env_id))
        check_env(WeightedReward(make(env_id), {}))


# --- WeightedReward ------------------------------------------------------------------------------


def _rollout(env: gym.Env[Any, Any], steps: int, seed: int) -> list[tuple[float, dict[str, Any]]]:
    out = []
    env.reset(seed=seed)
    env.action_space.seed(seed)
    for _ in range(steps):
        _, r, te, tr, info = env.step(env.action_space.sample())
        out.append((float(r), info))
        if te or tr:
            env.reset()
    return out


def test_weighted_all_ones_is_env_reward() -> None:
    for r, info in _rollout(WeightedReward(make(BIPEDAL), {}), 300, seed=1):
        assert abs(r - info["env_reward"]) <= 1e-6
        assert abs(r - sum(info["reward_components"].values())) <= 1e-6
    ones = dict.fromkeys(adapter_for(BIPEDAL).components, 1.0)
    for r, info in _rollout(WeightedReward(make(BIPEDAL), ones), 100, seed=2):
        assert abs(r - info["env_reward"]) <= 1e-6


def test_weighted_zero_removes_and_negative_inverts() -> None:
    env = WeightedReward(make(BIPEDAL), {"torque": 0.0, "posture": 0.5})
    for r, info in _rollout(env, 300, seed=3):
        c = info["reward_components"]
        assert r == pytest.approx(c["progress"] + 0.5 * c["posture"] + c["fall"], abs=1e-12)
    inverted = WeightedReward(make(BIPEDAL), {"torque": -1.0})
    for r, info in _rollout(inverted, 300, seed=4):
        c = info["reward_components"]
        assert c["torque"] <= 0.0
        assert r == pytest.approx(info["env_reward"] - 2.0 * c["torque"], abs=1e-6)


def test_weighted_default_weight() -> None:
    env = WeightedReward(make(CURSOR_ENV_ID), {"time": 2.0}, default_weight=0.0)
    for r, info in _rollout(env, 200, seed=5):
        assert r == pytest.approx(2.0 * info["reward_components"]["time"], abs=1e-12)


def test_weighted_validation() -> None:
    with pytest.raises(ValueError, match=r"unknown component\(s\) \['speed'\]"):
        WeightedReward(make(BIPEDAL), {"speed": 1.0})
    for bad in (float("nan"), float("inf"), -float("inf")):
        with pytest.raises(ValueError, match="'torque' must be finite"):
            WeightedReward(make(BIPEDAL), {"torque": bad})
        with pytest.raises(ValueError, match="default_weight"):
            WeightedReward(make(BIPEDAL), {}, default_weight=bad)


def test_weighted_checks_unknown_names_lazily_without_adapter_wrapper() -> None:
    info = {"reward_components": {"a": 1.0}}
    env = WeightedReward(_ScriptedEnv([(1.0, False, False, info)]), {"b": 1.0})
    env.reset()
    with pytest.raises(ValueError, match="unknown component"):
        env.step(np.zeros(1, np.float32))
    bare = WeightedReward(_ScriptedEnv([(1.0, False, False, {})]), {})
    bare.reset()
    with pytest.raises(RuntimeError, match=r"workers\.envs\.make"):
        bare.step(np.zeros(1, np.float32))


def test_weighted_keeps_outcome_and_types() -> None:
    env = WeightedReward(make(CURSOR_ENV_ID), {"effort": 3.0})
    env.reset(seed=0)
    env.action_space.seed(0)
    while True:
        _, r, te, tr, info = env.step(env.action_space.sample())
        assert isinstance(r, float)
        if te or tr:
            break
    assert info["outcome"] in {"success", "failure", "time_limit"}


# --- vector envs ---------------------------------------------------------------------------------


def test_vector_envs() -> None:
    from stable_baselines3.common.env_util import make_vec_env

    sync = gym.vector.SyncVectorEnv([lambda: make(CURSOR_ENV_ID) for _ in range(2)])
    sync.reset(seed=0)
    _, r, *_, info = sync.step(sync.action_space.sample())
    comps = info["reward_components"]
    np.testing.assert_allclose(sum(comps[k] for k in adapter_for(CURSOR_ENV_ID).components), r)

    vec = gym.make_vec(
        BIPEDAL, num_envs=2, vectorization_mode="sync", wrappers=[adapter_for(BIPEDAL).wrap]
    )
    vec.reset(seed=0)
    _, r, *_, info = vec.step(vec.action_space.sample())
    total = sum(info["reward_components"][k] for k in adapter_for(BIPEDAL).components)
    np.testing.assert_allclose(total, r, atol=1e-6)

    sb3 = make_vec_env(lambda: WeightedReward(make(CURSOR_ENV_ID), {"time": 0.0}), n_envs=2, seed=0)
    sb3.reset()
    _, r, _, infos = sb3.step(np.zeros((2, 2), np.float32))
    for ri, inf in zip(r, infos, strict=True):
        c = inf["reward_components"]
        assert ri == pytest.approx(sum(c.values()) - c["time"], abs=1e-6)
