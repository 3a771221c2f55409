"""BipedalWalker-v3 / BipedalWalkerHardcore-v3: the reward split of ALGORITHM.md section 1.

gymnasium's ``BipedalWalker.step`` computes (``bipedal_walker.py``)::

    shaping = 130 * pos.x / SCALE - 5 * abs(hull.angle)
    reward = shaping - prev_shaping            # 0 while prev_shaping is None
    reward -= 0.00035 * MOTORS_TORQUE * clip(abs(a_i), 0, 1)   for each of the 4 motors
    if game_over or pos.x < 0: reward = -100   # and terminated

:class:`BipedalComponents` recomputes these terms from the env's own state after each step (the
hull's position and angle, ``game_over``), without a fork or patch of gymnasium:

=========  ==========================================================
progress   ``130 * (x_t - x_{t-1}) / SCALE``
posture    ``-5 * (|angle_t| - |angle_{t-1}|)``
torque     ``-0.00035 * MOTORS_TORQUE * sum_i clip(|a_i|, 0, 1)``
fall       ``-100`` on the fall step (the other components are 0 there)
=========  ==========================================================

``reset`` itself runs one internal ``step`` with a zero action, which sets ``prev_shaping``: the
"first step without previous shaping" is that internal step, so the first step a caller sees
already has a previous shaping, and ``x_{t-1}``, ``angle_{t-1}`` are read off the hull right after
``reset``.

Float rounding: the terms above are computed in float64, while the env's reward is rounded to
float32 (its torque loop subtracts float32 scalars, even for a zero action), so the two differ by
a few float32 ulps of the reward (~1e-7 for the per-step rewards of normal play, ~1e-5 for an
artificial jump of the hull past the finish line). So that the components always add up to the
returned reward, that rounding residual ``reward - (progress + posture + torque)`` is folded into
``posture`` and recorded in :attr:`BipedalComponents.last_residual`; a residual larger than float32
rounding can explain (``RESIDUAL_LIMIT * (1 + |reward|)``) raises ``RuntimeError``: it would mean
that gymnasium's reward no longer matches the formulas.
"""

from __future__ import annotations

from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np
from gymnasium.envs.box2d import bipedal_walker as _bw

from workers.envs.components import RewardComponentsWrapper
from workers.envs.registry import EnvAdapter, register_adapter

__all__ = ["BIPEDAL_COMPONENTS", "BIPEDAL_ENV_IDS", "RESIDUAL_LIMIT", "BipedalComponents"]

BIPEDAL_COMPONENTS = ("progress", "posture", "torque", "fall")
BIPEDAL_ENV_IDS = ("BipedalWalker-v3", "BipedalWalkerHardcore-v3")

_PROGRESS_COEF = 130.0 / _bw.SCALE
_POSTURE_COEF = 5.0
_TORQUE_COEF = 0.00035 * _bw.MOTORS_TORQUE
_FALL_REWARD = -100.0

RESIDUAL_LIMIT = 1e-5
"""Relative bound on the float32 rounding residual folded into ``posture``."""


class BipedalComponents(RewardComponentsWrapper, gym.utils.RecordConstructorArgs):
    """Splits BipedalWalker's reward into ``progress``, ``posture``, ``torque`` and ``fall``."""

    def __init__(self, env: gym.Env[Any, Any]) -> None:
        gym.utils.RecordConstructorArgs.__init__(self)
        super().__init__(env, BIPEDAL_COMPONENTS, failure_component="fall")
        walker = env.unwrapped
        if not isinstance(walker, _bw.BipedalWalker):
            raise ValueError(
                f"env: BipedalComponents needs a BipedalWalker, got {type(walker).__name__}"
            )
        self._walker: _bw.BipedalWalker = walker
        # The previous step's shaping terms (130 x / SCALE and 5 |angle|); None before a reset.
        self._prev: tuple[float, float] | None = None
        self.last_residual = 0.0
        """The float rounding residual folded into ``posture`` on the last step."""

    def _shaping_terms(self) -> tuple[float, float]:
        hull = self._walker.hull
        assert hull is not None
        return _PROGRESS_COEF * hull.position.x, _POSTURE_COEF * abs(hull.angle)

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[Any, dict[str, Any]]:
        obs, info = self.env.reset(seed=seed, options=options)
        # reset's internal zero-action step has set the env's prev_shaping from this state.
        self._prev = self._shaping_terms()
        return obs, info

    def split(
        self, action: Any, reward: SupportsFloat, terminated: bool, info: dict[str, Any]
    ) -> dict[str, float]:
        walker = self._walker
        hull = walker.hull
        assert hull is not None
        x = hull.position.x
        prog, post = _PROGRESS_COEF * x, _POSTURE_COEF * abs(hull.angle)
        prev, self._prev = self._prev, (prog, post)
        if walker.game_over or x < 0:
            self.last_residual = 0.0
            return {"progress": 0.0, "posture": 0.0, "torque": 0.0, "fall": _FALL_REWARD}
        a0, a1, a2, a3 = (
            action.tolist() if isinstance(action, np.ndarray) else [float(a) for a in action]
        )
        torque = -_TORQUE_COEF * (
            min(abs(a0), 1.0) + min(abs(a1), 1.0) + min(abs(a2), 1.0) + min(abs(a3), 1.0)
        )
        progress, posture = (0.0, 0.0) if prev is None else (prog - prev[0], prev[1] - post)
        r = float(reward)
        residual = r - (progress + posture + torque)
        if not abs(residual) <= RESIDUAL_LIMIT * (1.0 + abs(r)):
            raise RuntimeError(
                f"BipedalComponents: the env's reward {r!r} differs from the components "
                f"progress={progress!r}, posture={posture!r}, torque={torque!r} by {residual!r}: "
                "has gymnasium's BipedalWalker reward changed?"
            )
        self.last_residual = residual
        return {"progress": progress, "posture": posture + residual, "torque": torque, "fall": 0.0}


BIPEDAL_ADAPTER = EnvAdapter(
    components=BIPEDAL_COMPONENTS,
    rate_components=frozenset({"torque"}),
    failure_component="fall",
    default_features=("progress", "torque", "fall"),
    wrap=BipedalComponents,
)

for _env_id in BIPEDAL_ENV_IDS:
    register_adapter(_env_id, BIPEDAL_ADAPTER)
