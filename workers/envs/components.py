"""The component-splitting wrappers: ``info["reward_components"]`` and ``info["outcome"]``.

:class:`RewardComponentsWrapper` is the base: a subclass implements :meth:`split` (the per-step
components from the action, the reward, the info and the env's own state); the base puts them in
``info`` and decides the episode's outcome. :class:`InfoKeyComponents` reads components that the
env already reports in ``info`` (MuJoCo, ``minsub/CursorPointing-v0``) and checks their sum.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any, Literal, SupportsFloat

import gymnasium as gym

__all__ = [
    "SUM_TOLERANCE",
    "InfoKeyComponents",
    "Outcome",
    "RewardComponentsWrapper",
]

Outcome = Literal["success", "failure", "time_limit"]

SUM_TOLERANCE = 1e-6
"""The components of a step add up to the env's reward within this (absolute) tolerance."""


class RewardComponentsWrapper(gym.Wrapper[Any, Any, Any, Any]):
    """Base wrapper: ``info["reward_components"]`` on every step, ``info["outcome"]`` on the last.

    A concrete subclass should also inherit ``gymnasium.utils.RecordConstructorArgs`` (and call
    its ``__init__`` first with its own arguments), so that ``env.spec`` can rebuild the wrapper
    (gymnasium's ``check_env`` does).

    The outcome of an episode is ``"failure"`` if it terminated and it failed (the failure
    component fired, or ``failure_on_termination`` is set), ``"success"`` if it terminated
    otherwise, and ``"time_limit"`` if it was only truncated.

    Args:
        env: the env to wrap (as built by ``gymnasium.make``).
        components: the component names, in the adapter's order.
        failure_component: the component whose non-zero value marks a failure, or ``None``.
        failure_on_termination: every termination counts as a failure.
    """

    def __init__(
        self,
        env: gym.Env[Any, Any],
        components: tuple[str, ...],
        *,
        failure_component: str | None = None,
        failure_on_termination: bool = False,
    ) -> None:
        super().__init__(env)
        if failure_component is not None and failure_component not in components:
            raise ValueError(
                f"failure_component: {failure_component!r} not among components {components}"
            )
        self.components: tuple[str, ...] = tuple(components)
        self.failure_component = failure_component
        self.failure_on_termination = failure_on_termination

    def split(
        self, action: Any, reward: SupportsFloat, terminated: bool, info: dict[str, Any]
    ) -> dict[str, float]:
        """The components of the step just taken (called right after ``env.step``)."""
        raise NotImplementedError

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, info = self.env.step(action)
        comps = self.split(action, reward, terminated, info)
        info["reward_components"] = comps
        if terminated:
            fc = self.failure_component
            failed = self.failure_on_termination or (fc is not None and comps[fc] != 0.0)
            info["outcome"] = "failure" if failed else "success"
        elif truncated:
            info["outcome"] = "time_limit"
        return obs, reward, terminated, truncated, info


class InfoKeyComponents(RewardComponentsWrapper, gym.utils.RecordConstructorArgs):
    """Components that the env reports in its step ``info``, renamed and checked.

    Args:
        env: the env to wrap.
        keys: component name -> ``info`` key.
        failure_component: see :class:`RewardComponentsWrapper`.
        failure_on_termination: see :class:`RewardComponentsWrapper`.

    Raises (on ``step``):
        RuntimeError: an ``info`` key is missing, or the components do not add up to the reward
            (for example an env version whose ``info`` does not match its reward).
    """

    def __init__(
        self,
        env: gym.Env[Any, Any],
        keys: Mapping[str, str],
        *,
        failure_component: str | None = None,
        failure_on_termination: bool = False,
    ) -> None:
        gym.utils.RecordConstructorArgs.__init__(
            self,
            keys=dict(keys),
            failure_component=failure_component,
            failure_on_termination=failure_on_termination,
        )
        super().__init__(
            env,
            tuple(keys),
            failure_component=failure_component,
            failure_on_termination=failure_on_termination,
        )
        self._keys: tuple[tuple[str, str], ...] = tuple(keys.items())

    def split(
        self, action: Any, reward: SupportsFloat, terminated: bool, info: dict[str, Any]
    ) -> dict[str, float]:
        try:
            comps = {name: float(info[key]) for name, key in self._keys}
        except KeyError as exc:
            env_id = self.env.spec.id if self.env.spec is not None else type(self.env).__name__
            raise RuntimeError(
                f"{env_id}: step info has no key {exc.args[0]!r} (has {sorted(info)}); "
                "this env version does not report that reward component"
            ) from None
        residual = float(reward) - math.fsum(comps.values())
        if not abs(residual) <= SUM_TOLERANCE:
            env_id = self.env.spec.id if self.env.spec is not None else type(self.env).__name__
            raise RuntimeError(
                f"{env_id}: reward components {comps} do not add up to the reward "
                f"{float(reward)!r} (residual {residual!r})"
            )
        return comps
