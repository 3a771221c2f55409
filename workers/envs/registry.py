"""The adapter registry: which reward components an environment family has and how to split them.

An :class:`EnvAdapter` describes one environment family (ALGORITHM.md section 1): the names of its
reward components, which of them are *rates* (padded to the horizon for failed episodes by
``minsub_core.features``), which one marks a failure, the default feature set F, and how to build
the wrapper that puts ``info["reward_components"]`` on every step.

Registering an adapter for your own environment takes a few lines. If the environment already
reports its reward terms in ``info`` (as MuJoCo does)::

    >>> import gymnasium as gym
    >>> from workers.envs import EnvAdapter, register_adapter
    >>> adapter = EnvAdapter.from_info_keys(
    ...     {"forward": "reward_forward", "ctrl": "reward_ctrl"},
    ...     rate_components={"ctrl"},
    ... )
    >>> register_adapter("MyCheetah-v0", adapter)  # doctest: +SKIP

Otherwise subclass :class:`workers.envs.RewardComponentsWrapper`, implement ``split`` and pass the
class as ``wrap`` (see docs/ENVIRONMENTS.md).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from functools import partial
from typing import Any

import gymnasium as gym

__all__ = [
    "EnvAdapter",
    "adapter_for",
    "check_features",
    "horizon",
    "known_env_ids",
    "make",
    "register_adapter",
]

WrapFn = Callable[[gym.Env[Any, Any]], gym.Env[Any, Any]]


@dataclass(frozen=True)
class EnvAdapter:
    """How one environment family splits its reward into named components.

    Attributes:
        components: the component names, in a fixed order; their per-step values add up to the
            environment's reward.
        rate_components: components that accrue per step (torque, control cost, effort): for an
            episode that ends by failure before the horizon they are extrapolated to the full
            horizon (ALGORITHM.md section 1, ``pad``).
        failure_component: the component that fires (is non-zero) on the step the episode fails,
            or ``None`` when the family has none.
        default_features: the default feature set F, a subset of ``components``.
        wrap: builds the component-splitting wrapper around a ``gymnasium.make`` env; the wrapper
            must put ``info["reward_components"]`` on every step and ``info["outcome"]`` on the
            last one (subclass :class:`workers.envs.RewardComponentsWrapper` for both).
    """

    components: tuple[str, ...]
    rate_components: frozenset[str]
    failure_component: str | None
    default_features: tuple[str, ...]
    wrap: WrapFn = field(repr=False, compare=False)

    def __post_init__(self) -> None:
        comps = tuple(self.components)
        object.__setattr__(self, "components", comps)
        object.__setattr__(self, "rate_components", frozenset(self.rate_components))
        object.__setattr__(self, "default_features", tuple(self.default_features))
        if not comps:
            raise ValueError("components: at least one component is required")
        if len(set(comps)) != len(comps):
            raise ValueError(f"components: duplicate names in {comps}")
        unknown_rate = sorted(self.rate_components - set(comps))
        if unknown_rate:
            raise ValueError(f"rate_components: {unknown_rate} not among components {comps}")
        if self.failure_component is not None and self.failure_component not in comps:
            raise ValueError(
                f"failure_component: {self.failure_component!r} not among components {comps}"
            )
        if not self.default_features:
            raise ValueError("default_features: at least one feature is required")
        _check_subset("default_features", self.default_features, comps)
        if not callable(self.wrap):
            raise ValueError("wrap: must be callable (env -> wrapped env)")

    @classmethod
    def from_info_keys(
        cls,
        keys: Mapping[str, str],
        *,
        rate_components: Iterable[str] = (),
        failure_component: str | None = None,
        default_features: Iterable[str] | None = None,
        failure_on_termination: bool = False,
    ) -> EnvAdapter:
        """An adapter for an env that reports its reward terms in ``info``.

        Args:
            keys: component name -> the ``info`` key holding its per-step value.
            rate_components: see the class attributes.
            failure_component: see the class attributes.
            default_features: the default feature set; all components when omitted.
            failure_on_termination: every termination (not truncation) is a failure, as for the
                MuJoCo locomotion tasks that terminate only when the body is unhealthy.
        """
        from workers.envs.components import InfoKeyComponents

        comps = tuple(keys)
        return cls(
            components=comps,
            rate_components=frozenset(rate_components),
            failure_component=failure_component,
            default_features=tuple(default_features) if default_features is not None else comps,
            wrap=partial(
                InfoKeyComponents,
                keys=dict(keys),
                failure_component=failure_component,
                failure_on_termination=failure_on_termination,
            ),
        )


_ADAPTERS: dict[str, EnvAdapter] = {}


def register_adapter(env_id: str, adapter: EnvAdapter, *, replace: bool = False) -> None:
    """Register ``adapter`` for the gymnasium id ``env_id``.

    Raises:
        ValueError: ``env_id`` already has an adapter and ``replace`` is false.
    """
    if not isinstance(adapter, EnvAdapter):
        raise ValueError(f"adapter: expected an EnvAdapter, got {type(adapter).__name__}")
    if env_id in _ADAPTERS and not replace and _ADAPTERS[env_id] is not adapter:
        raise ValueError(
            f"env_id: {env_id!r} already has an adapter; pass replace=True to override it"
        )
    _ADAPTERS[env_id] = adapter


def known_env_ids() -> tuple[str, ...]:
    """The env ids that have an adapter, sorted."""
    return tuple(sorted(_ADAPTERS))


def adapter_for(env_id: str) -> EnvAdapter:
    """The adapter registered for ``env_id``.

    Raises:
        ValueError: no adapter is registered for ``env_id``; the message lists the known ids.
    """
    try:
        return _ADAPTERS[env_id]
    except KeyError:
        raise ValueError(
            f"unknown env id {env_id!r}: no reward-component adapter is registered for it. "
            f"Known env ids: {', '.join(known_env_ids())}. "
            "Register one with workers.envs.register_adapter."
        ) from None


def _check_subset(what: str, names: Iterable[str], available: tuple[str, ...]) -> None:
    for name in names:
        if name not in available:
            raise ValueError(f"{what}: unknown feature {name!r}; available: {', '.join(available)}")


def check_features(env_id: str, features: Iterable[str]) -> tuple[str, ...]:
    """Validate a feature set F for ``env_id`` and return it as a tuple.

    Raises:
        ValueError: unknown env id; an empty or duplicated feature list; a feature that is not one
            of the env's components (the message names it and lists the available ones).
    """
    adapter = adapter_for(env_id)
    feats = tuple(features)
    if not feats:
        raise ValueError(f"features: at least one feature is required for {env_id!r}")
    if len(set(feats)) != len(feats):
        raise ValueError(f"features: duplicate names in {feats}")
    for name in feats:
        if name not in adapter.components:
            raise ValueError(
                f"features: unknown feature {name!r} for {env_id!r}; "
                f"available: {', '.join(adapter.components)}"
            )
    return feats


def make(env_id: str, **kwargs: Any) -> gym.Env[Any, Any]:
    """``gymnasium.make(env_id, **kwargs)`` wrapped by the env's reward-component adapter.

    Every ``step`` of the result puts ``info["reward_components"]`` (name -> float, summing to the
    reward) and, on the last step of an episode, ``info["outcome"]`` in
    ``{"success", "failure", "time_limit"}``.

    Raises:
        ValueError: ``env_id`` has no adapter (checked before the env is built).
    """
    adapter = adapter_for(env_id)
    return adapter.wrap(gym.make(env_id, **kwargs))


def horizon(env: gym.Env[Any, Any] | str) -> int:
    """The step limit H of an env (or env id): its spec's ``max_episode_steps``.

    Raises:
        ValueError: the env has no spec or no step limit.
    """
    spec = gym.spec(env) if isinstance(env, str) else env.spec
    if spec is None or spec.max_episode_steps is None:
        name = env if isinstance(env, str) else type(env.unwrapped).__name__
        raise ValueError(f"env {name!r} has no max_episode_steps: its horizon is undefined")
    return int(spec.max_episode_steps)
