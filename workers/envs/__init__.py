"""Environment layer: reward components, adapters, the weighted reward, the small test env.

- :func:`make` builds a gymnasium env whose every ``step`` puts ``info["reward_components"]``
  (name -> float, summing to the reward within 1e-6) and, on an episode's last step,
  ``info["outcome"]`` in ``{"success", "failure", "time_limit"}``.
- :func:`adapter_for`, :func:`register_adapter`, :func:`check_features`: the adapter registry
  (:class:`EnvAdapter`). Adapters ship for BipedalWalker-v3, BipedalWalkerHardcore-v3, the MuJoCo
  locomotion tasks and ``minsub/CursorPointing-v0`` (registered with gymnasium on import).
- :class:`WeightedReward`: the learner's reward ``sum_k w_k r_k`` (ALGORITHM.md section 2).

Example:
    >>> from workers.envs import WeightedReward, adapter_for, make
    >>> adapter_for("BipedalWalker-v3").default_features
    ('progress', 'torque', 'fall')
    >>> env = WeightedReward(make("BipedalWalker-v3"), {"torque": -1.0})
    >>> _ = env.reset(seed=0)
    >>> _, reward, *_, info = env.step(env.action_space.sample())
    >>> sorted(info["reward_components"])
    ['fall', 'posture', 'progress', 'torque']
"""

from workers.envs import bipedal, cursor, mujoco
from workers.envs.bipedal import BipedalComponents
from workers.envs.components import (
    SUM_TOLERANCE,
    InfoKeyComponents,
    Outcome,
    RewardComponentsWrapper,
)
from workers.envs.cursor import CURSOR_ENV_ID, CursorPointingEnv
from workers.envs.registry import (
    EnvAdapter,
    adapter_for,
    check_features,
    horizon,
    known_env_ids,
    make,
    register_adapter,
)
from workers.envs.weighted import WeightedReward

__all__ = [
    "CURSOR_ENV_ID",
    "SUM_TOLERANCE",
    "BipedalComponents",
    "CursorPointingEnv",
    "EnvAdapter",
    "InfoKeyComponents",
    "Outcome",
    "RewardComponentsWrapper",
    "WeightedReward",
    "adapter_for",
    "bipedal",
    "check_features",
    "cursor",
    "horizon",
    "known_env_ids",
    "make",
    "mujoco",
    "register_adapter",
]
