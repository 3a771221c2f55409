"""Default hyperparameters per (algorithm, environment), and their translation to SB3 arguments.

Hyperparameters stay plain data (numbers, strings, lists, dicts) everywhere they travel: in a
`TrainSpec`, through Ray, in a model's metadata. Only `sb3_kwargs` turns them into the objects
stable-baselines3 wants (schedules, activation classes, action noise).

BipedalWalker defaults are rl-baselines3-zoo's entries for `BipedalWalker-v3` and
`BipedalWalkerHardcore-v3` in the hyperparameter files of rl_zoo3 2.9.2, the version the lock
installs (`rl_zoo3/hyperparams/{ppo,td3,sac,tqc}.yml`; the zoo's `n_timesteps` is the spec's budget
here, not a hyperparameter). `tests/workers/test_hyperparams.py` compares them with the installed
files, so that a zoo release that changes one fails there:
- PPO, BipedalWalker-v3: normalize, n_envs 32, n_steps 2048, batch 64, gae 0.95, gamma 0.999,
  10 epochs, ent 0.0, lr 3e-4, clip 0.18.
- TD3, BipedalWalker-v3: gamma 0.98, buffer 200000, learning_starts 10000, normal noise 0.1,
  train_freq 1, gradient_steps 1, lr 1e-3, net_arch [400, 300]; Hardcore: its own entry (gamma
  0.99, buffer 1e6, batch 256, lr lin_7e-4), which the zoo marks "To be tuned".
- SAC, BipedalWalker-v3 ("Tuned"): gSDE with log_std_init -3 and use_expln; Hardcore "Almost
  tuned".
- TQC (sb3-contrib), BipedalWalker-v3: SAC's entry; Hardcore: SAC's with ent_coef "auto".

Extra keys beyond SB3's constructor arguments (as in the zoo): `policy`, `n_envs`, `normalize`
(bool or {"norm_obs": bool, "norm_reward": bool}; VecNormalize's gamma follows the algorithm's
gamma, as the zoo does), `noise_type` ("normal" | "ornstein-uhlenbeck") and `noise_std` (action
noise, off-policy learners only). Schedules are written as in the zoo: `"lin_3e-4"` decays
linearly to 0.
`policy_kwargs["activation_fn"]` is a name: "tanh", "relu", "elu", "leaky_relu", "gelu".
"""

from __future__ import annotations

import copy
import functools
import inspect
import json
import math
from collections.abc import Mapping
from typing import Any

import numpy as np
from stable_baselines3.common.noise import NormalActionNoise, OrnsteinUhlenbeckActionNoise
from stable_baselines3.common.utils import LinearSchedule
from torch import nn

from workers.learners import ALGORITHMS, BY_NAME

EXTRA_KEYS = frozenset({"policy", "n_envs", "normalize"})
NOISE_KEYS = frozenset({"noise_type", "noise_std"})
"""Action noise: extra keys of the off-policy learners only (`Learner.off_policy`)."""
# Constructor arguments that the task sets itself or that are not plain data.
_RESERVED = frozenset(
    {
        "self",
        "env",
        "seed",
        "device",
        "verbose",
        "tensorboard_log",
        "_init_setup_model",
        "action_noise",
        "rollout_buffer_class",
        "replay_buffer_class",
    }
)
_SCHEDULE_KEYS = frozenset({"learning_rate", "clip_range", "clip_range_vf"})
_ACTIVATIONS: dict[str, type[nn.Module]] = {
    "tanh": nn.Tanh,
    "relu": nn.ReLU,
    "elu": nn.ELU,
    "leaky_relu": nn.LeakyReLU,
    "gelu": nn.GELU,
}

_BASE: dict[str, dict[str, Any]] = {
    "ppo": {"policy": "MlpPolicy", "n_envs": 1, "normalize": False},
    "td3": {"policy": "MlpPolicy", "n_envs": 1, "normalize": False},
    "sac": {"policy": "MlpPolicy", "n_envs": 1, "normalize": False},
    "tqc": {"policy": "MlpPolicy", "n_envs": 1, "normalize": False},
}

_BIPEDAL: dict[str, dict[str, Any]] = {
    # rl-baselines3-zoo hyperparams/ppo.yml, BipedalWalker-v3
    "ppo": {
        "normalize": True,
        "n_envs": 32,
        "policy": "MlpPolicy",
        "n_steps": 2048,
        "batch_size": 64,
        "gae_lambda": 0.95,
        "gamma": 0.999,
        "n_epochs": 10,
        "ent_coef": 0.0,
        "learning_rate": 3e-4,
        "clip_range": 0.18,
    },
    # rl-baselines3-zoo hyperparams/td3.yml, BipedalWalker-v3
    "td3": {
        "policy": "MlpPolicy",
        "gamma": 0.98,
        "buffer_size": 200_000,
        "learning_starts": 10_000,
        "noise_type": "normal",
        "noise_std": 0.1,
        "gradient_steps": 1,
        "train_freq": 1,
        "learning_rate": 1e-3,
        "policy_kwargs": {"net_arch": [400, 300]},
    },
    # rl-baselines3-zoo hyperparams/sac.yml, BipedalWalker-v3 ("Tuned")
    "sac": {
        "policy": "MlpPolicy",
        "learning_rate": 7.3e-4,
        "buffer_size": 300_000,
        "batch_size": 256,
        "ent_coef": "auto",
        "gamma": 0.98,
        "tau": 0.02,
        "train_freq": 64,
        "gradient_steps": 64,
        "learning_starts": 10_000,
        "use_sde": True,
        "policy_kwargs": {"log_std_init": -3, "net_arch": [400, 300], "use_expln": True},
    },
}
# sb3-contrib's TQC: rl-baselines3-zoo hyperparams/tqc.yml, BipedalWalker-v3, which is sac.yml's
# entry key for key (tests/workers/test_hyperparams.py compares each with its own file).
_BIPEDAL["tqc"] = copy.deepcopy(_BIPEDAL["sac"])

_BIPEDAL_HARDCORE: dict[str, dict[str, Any]] = {
    # rl-baselines3-zoo hyperparams/ppo.yml, BipedalWalkerHardcore-v3
    "ppo": {
        "normalize": True,
        "n_envs": 16,
        "policy": "MlpPolicy",
        "n_steps": 2048,
        "batch_size": 64,
        "gae_lambda": 0.95,
        "gamma": 0.99,
        "n_epochs": 10,
        "ent_coef": 0.001,
        "learning_rate": "lin_2.5e-4",
        "clip_range": "lin_0.2",
    },
    # rl-baselines3-zoo hyperparams/td3.yml, BipedalWalkerHardcore-v3 ("To be tuned")
    "td3": {
        "policy": "MlpPolicy",
        "gamma": 0.99,
        "buffer_size": 1_000_000,
        "learning_starts": 10_000,
        "noise_type": "normal",
        "noise_std": 0.1,
        "batch_size": 256,
        "train_freq": 1,
        "learning_rate": "lin_7e-4",
        "policy_kwargs": {"net_arch": [400, 300]},
    },
    # rl-baselines3-zoo hyperparams/sac.yml, BipedalWalkerHardcore-v3 ("Almost tuned")
    "sac": {
        "policy": "MlpPolicy",
        "learning_rate": "lin_7.3e-4",
        "buffer_size": 1_000_000,
        "batch_size": 256,
        "ent_coef": 0.005,
        "gamma": 0.99,
        "tau": 0.01,
        "train_freq": 1,
        "gradient_steps": 1,
        "learning_starts": 10_000,
        "policy_kwargs": {"net_arch": [400, 300]},
    },
}
# rl-baselines3-zoo hyperparams/tqc.yml, BipedalWalkerHardcore-v3: sac.yml's entry with the
# entropy coefficient learned ("auto") instead of 0.005.
_BIPEDAL_HARDCORE["tqc"] = {**copy.deepcopy(_BIPEDAL_HARDCORE["sac"]), "ent_coef": "auto"}

# The small test environment: settings that learn in seconds on one core (ours, not the zoo's).
_CURSOR_OFF_POLICY: dict[str, Any] = {
    "buffer_size": 20_000,
    "learning_starts": 100,
    "batch_size": 64,
    "gamma": 0.98,
    "train_freq": 1,
    "gradient_steps": 1,
    "learning_rate": 1e-3,
    "policy_kwargs": {"net_arch": [64, 64]},
}
_CURSOR: dict[str, dict[str, Any]] = {
    "ppo": {
        "normalize": True,
        "n_envs": 2,
        "n_steps": 128,
        "batch_size": 64,
        "n_epochs": 4,
        "gamma": 0.98,
        "gae_lambda": 0.95,
        "learning_rate": 1e-3,
        "ent_coef": 0.0,
        "policy_kwargs": {"net_arch": [32, 32]},
    },
    "td3": {**_CURSOR_OFF_POLICY, "noise_type": "normal", "noise_std": 0.1},
    "sac": dict(_CURSOR_OFF_POLICY),
    "tqc": dict(_CURSOR_OFF_POLICY),
}

DEFAULTS: dict[str, dict[str, dict[str, Any]]] = {
    "BipedalWalker-v3": _BIPEDAL,
    "BipedalWalkerHardcore-v3": _BIPEDAL_HARDCORE,
    "minsub/CursorPointing-v0": _CURSOR,
}


@functools.cache
def allowed_keys(algo: str) -> frozenset[str]:
    """The hyperparameter names `algo` accepts: its SB3 constructor's, plus `EXTRA_KEYS` and, for
    an off-policy learner, `NOISE_KEYS` (read once: every spec checks its overrides, and
    `inspect.signature` is slow: docs/BENCHMARKS.md)."""
    params = inspect.signature(ALGORITHMS[algo].__init__).parameters
    noise = NOISE_KEYS if BY_NAME[algo].off_policy else frozenset()
    return frozenset(params) - _RESERVED | EXTRA_KEYS | noise


def check_overrides(algo: str, env_id: str, overrides: Mapping[str, Any]) -> dict[str, Any]:
    """`overrides` as a plain dict, after checking it is finite JSON data that `resolve` accepts;
    `ValueError("hyperparams: ...")` otherwise (a job's spec and the config both check this)."""
    plain = dict(overrides)
    try:
        json.dumps(plain, allow_nan=False)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"hyperparams: must be plain JSON-able data ({exc})") from None
    _checked(algo, env_id, plain)
    return plain


def resolve(algo: str, env_id: str, overrides: Mapping[str, Any]) -> dict[str, Any]:
    """The effective hyperparameters (plain data): defaults for (algo, env_id), then overrides.

    Raises `ValueError` naming an unknown or ill-typed key.
    """
    return copy.deepcopy(_checked(algo, env_id, overrides))


def _checked(algo: str, env_id: str, overrides: Mapping[str, Any]) -> dict[str, Any]:
    """The defaults for (algo, env_id), then `overrides`, checked; its values are the defaults'
    and the overrides' own objects (`resolve` copies them; a check only reads, so that checking
    a job spec, as every spec is checked when it is built, copies nothing)."""
    if algo not in ALGORITHMS:
        raise ValueError(f"algo: unknown algorithm {algo!r}; known: {sorted(ALGORITHMS)}")
    unknown = sorted(set(overrides) - allowed_keys(algo))
    if unknown:
        raise ValueError(
            f"hyperparams: unknown key(s) {unknown} for {algo}; known: {sorted(allowed_keys(algo))}"
        )
    merged = {**_BASE[algo], **DEFAULTS.get(env_id, {}).get(algo, {}), **overrides}
    _check(merged)
    return merged


def _check(hp: Mapping[str, Any]) -> None:
    n_envs = hp["n_envs"]
    if isinstance(n_envs, bool) or not isinstance(n_envs, int) or n_envs < 1:
        raise ValueError(f"hyperparams: n_envs must be an integer >= 1, got {n_envs!r}")
    norm = hp["normalize"]
    if not isinstance(norm, bool | Mapping) or (
        isinstance(norm, Mapping) and set(norm) - {"norm_obs", "norm_reward"}
    ):
        raise ValueError(
            f"hyperparams: normalize must be a bool or a dict of norm_obs/norm_reward, got {norm!r}"
        )
    for key, value in hp.items():
        if isinstance(value, float) and not math.isfinite(value):
            raise ValueError(f"hyperparams: {key} must be finite, got {value!r}")
        if key in _SCHEDULE_KEYS and isinstance(value, str):
            _schedule(key, value)
    if "noise_type" in hp and hp["noise_type"] not in ("normal", "ornstein-uhlenbeck"):
        raise ValueError(f"hyperparams: unknown noise_type {hp['noise_type']!r}")
    act = (hp.get("policy_kwargs") or {}).get("activation_fn")
    if act is not None and act not in _ACTIVATIONS:
        raise ValueError(
            f"hyperparams: policy_kwargs.activation_fn must be one of {sorted(_ACTIVATIONS)}"
        )


def _schedule(key: str, value: str) -> LinearSchedule:
    if not value.startswith("lin_"):
        raise ValueError(f"hyperparams: {key} schedule must look like 'lin_3e-4', got {value!r}")
    try:
        start = float(value[4:])
    except ValueError as exc:
        raise ValueError(f"hyperparams: {key}: bad schedule {value!r}") from exc
    # zoo: lin_X is `progress_remaining * X`.
    return LinearSchedule(start=start, end=0.0, end_fraction=1.0)


def normalize_kwargs(hp: Mapping[str, Any]) -> dict[str, Any] | None:
    """VecNormalize arguments, or None when normalisation is off."""
    norm = hp["normalize"]
    if norm is False:
        return None
    kwargs: dict[str, Any] = {"norm_obs": True, "norm_reward": True}
    if isinstance(norm, Mapping):
        kwargs.update(norm)
    if "gamma" in hp:
        kwargs["gamma"] = hp["gamma"]
    return kwargs


def sb3_kwargs(hp: Mapping[str, Any], action_dim: int) -> dict[str, Any]:
    """Constructor arguments for the SB3 class (everything but env, seed, device, logging)."""
    out: dict[str, Any] = {}
    for key, value in hp.items():
        if key in ("n_envs", "normalize", "noise_type", "noise_std"):
            continue
        if key in _SCHEDULE_KEYS and isinstance(value, str):
            out[key] = _schedule(key, value)
        elif key == "train_freq" and isinstance(value, list):
            out[key] = tuple(value)
        elif key == "policy_kwargs":
            kwargs = dict(value)
            if "activation_fn" in kwargs:
                kwargs["activation_fn"] = _ACTIVATIONS[kwargs["activation_fn"]]
            out[key] = kwargs
        else:
            out[key] = copy.deepcopy(value)
    if "noise_type" in hp:
        sigma = float(hp.get("noise_std", 0.1)) * np.ones(action_dim)
        mean = np.zeros(action_dim)
        out["action_noise"] = (
            NormalActionNoise(mean=mean, sigma=sigma)
            if hp["noise_type"] == "normal"
            else OrnsteinUhlenbeckActionNoise(mean=mean, sigma=sigma)
        )
    return out
