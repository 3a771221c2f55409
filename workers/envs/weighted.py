"""The learner's reward of ALGORITHM.md section 2: a weighted sum of the reward components."""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any, SupportsFloat

import gymnasium as gym

__all__ = ["WeightedReward"]


def _wrapped_components(env: gym.Env[Any, Any]) -> tuple[str, ...] | None:
    """The component names declared by a RewardComponentsWrapper in ``env``'s stack, if any."""
    from workers.envs.components import RewardComponentsWrapper

    layer: Any = env
    while isinstance(layer, gym.Wrapper):
        if isinstance(layer, RewardComponentsWrapper):
            return layer.components
        layer = layer.env
    return None


class WeightedReward(gym.Wrapper[Any, Any, Any, Any], gym.utils.RecordConstructorArgs):
    """Reward ``sum_k weights.get(k, default_weight) * r_k`` over ``info["reward_components"]``.

    ``info["reward_components"]`` is left unchanged and ``info["env_reward"]`` holds the env's own
    reward, so that training monitors can log the true return. Weights may be negative (the
    "inverted motor" novice of ALGORITHM.md section 6) or zero (a component removed).

    Args:
        env: an env that puts ``info["reward_components"]`` on every step
            (``workers.envs.make``).
        weights: component name -> weight; components not named get ``default_weight``.
        default_weight: the weight ``u_k`` of the components not in ``weights``.

    Raises:
        ValueError: a weight (or ``default_weight``) is NaN or infinite, or a weight names a
            component the env does not have (checked at construction when the env's stack holds a
            :class:`workers.envs.RewardComponentsWrapper`, else on the first step).

    Example:
        >>> from workers.envs import WeightedReward, make
        >>> env = WeightedReward(make("minsub/CursorPointing-v0"), {"effort": 2.0, "time": 0.5})
        >>> _ = env.reset(seed=0)
        >>> _, reward, *_, info = env.step(env.action_space.sample())
        >>> c = info["reward_components"]
        >>> expected = sum(c.values()) + c["effort"] - 0.5 * c["time"]
        >>> abs(reward - expected) < 1e-12
        True
        >>> abs(info["env_reward"] - sum(c.values())) < 1e-6
        True
    """

    def __init__(
        self,
        env: gym.Env[Any, Any],
        weights: Mapping[str, float],
        *,
        default_weight: float = 1.0,
    ) -> None:
        gym.utils.RecordConstructorArgs.__init__(
            self, weights=dict(weights), default_weight=default_weight
        )
        super().__init__(env)
        clean: dict[str, float] = {}
        for name, value in weights.items():
            w = float(value)
            if not math.isfinite(w):
                raise ValueError(f"weights: weight of {name!r} must be finite, got {value!r}")
            clean[name] = w
        dw = float(default_weight)
        if not math.isfinite(dw):
            raise ValueError(f"default_weight: must be finite, got {default_weight!r}")
        self.weights: dict[str, float] = clean
        self.default_weight = dw
        self._checked: tuple[str, ...] | None = None
        components = _wrapped_components(env)
        if components is not None:
            self._check(components)

    def _check(self, components: tuple[str, ...]) -> None:
        unknown = sorted(set(self.weights) - set(components))
        if unknown:
            raise ValueError(
                f"weights: unknown component(s) {unknown}; the env has {', '.join(components)}"
            )
        self._checked = components

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, info = self.env.step(action)
        try:
            comps: dict[str, float] = info["reward_components"]
        except KeyError:
            raise RuntimeError(
                "WeightedReward: the env's step info has no 'reward_components'; "
                "build the env with workers.envs.make"
            ) from None
        if self._checked is None:
            self._check(tuple(comps))
        weights, dw = self.weights, self.default_weight
        total = 0.0
        for name, value in comps.items():
            total += weights.get(name, dw) * value
        info["env_reward"] = float(reward)
        return obs, total, terminated, truncated, info
