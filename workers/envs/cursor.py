"""``minsub/CursorPointing-v0``: a small, fast 2-D pointing task with conflicting reward terms.

After the cursor pointing task of Ziebart et al. (ICML 2022). A cursor moves in the box
``[-1, 1]^2`` toward a round target; both start and target are drawn by the seeded ``reset``. The
action is the cursor's velocity command ``a`` in ``[-1, 1]^2``; the cursor moves by
``max_speed * (a + noise * |a| * eps)`` with ``eps ~ N(0, I)``: signal-dependent motor noise, so
fast movements are imprecise. The episode ends with success when the cursor *clicks* inside the
target: it is within ``target_radius`` and the command is slow (``|a| <= click_speed``); with
failure when the cursor leaves the box; with the time limit after ``max_steps`` steps. The env
applies that limit itself (so that it can charge the end-point error on the time-limit step): by
default it is the ``max_episode_steps`` its id was registered with (100 for
``minsub/CursorPointing-v0``; 100 too for an env built without ``gymnasium.make``). A
``max_episode_steps`` override in ``make`` is not visible to the env: pass both,
``make(CURSOR_ENV_ID, max_steps=N, max_episode_steps=N)``.

Reward components (per step, all reported in ``info`` under ``reward_<name>``):

- ``approach``: ``d_{t-1} - d_t``, the distance gained toward the target (telescoping, dense);
- ``time``: ``-time_cost`` on every step until the episode ends;
- ``effort``: ``-effort_cost * |a|^2``;
- ``precision``: ``-precision_cost * d / target_radius`` on the last step (click, exit or time
  limit), the end-point error in target radii; 0 before;
- ``out``: ``-out_cost`` on the step the cursor leaves the box (the failure component).

They conflict: moving faster saves time but costs effort quadratically (the best constant speed for
time + effort alone is ``sqrt(time_cost / effort_cost)`` ≈ 0.71 of the maximum, not the maximum);
clicking near the target's centre instead of at its rim costs more steps (time) and, with the
signal-dependent noise, a slower final approach.

``render_mode="rgb_array"`` draws the box, the target and the cursor's path as a 160 x 160 image
(what ``minsub-orch render`` writes as a GIF). Pure Python and numpy, about 10 µs a step. Build
it with ``workers.envs.make("minsub/CursorPointing-v0")`` to get ``info["reward_components"]``.
"""

from __future__ import annotations

import math
from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from workers.envs.registry import EnvAdapter, register_adapter

__all__ = ["CURSOR_COMPONENTS", "CURSOR_ENV_ID", "CursorPointingEnv"]

CURSOR_ENV_ID = "minsub/CursorPointing-v0"
CURSOR_COMPONENTS = ("approach", "time", "effort", "precision", "out")
CURSOR_MAX_STEPS = 100


class CursorPointingEnv(gym.Env[np.ndarray, np.ndarray]):
    """A 2-D cursor reaching and clicking a target (see the module docstring).

    Observation (float32, 4): cursor position (x, y) and the vector to the target
    (target - position). Action (float32, 2): the velocity command in ``[-1, 1]^2``.
    """

    metadata: dict[str, Any] = {"render_modes": ["rgb_array"], "render_fps": 20}  # noqa: RUF012

    def __init__(
        self,
        *,
        render_mode: str | None = None,
        max_speed: float = 0.05,
        noise: float = 0.3,
        target_radius: float = 0.1,
        click_speed: float = 0.3,
        time_cost: float = 0.01,
        effort_cost: float = 0.02,
        precision_cost: float = 0.2,
        out_cost: float = 1.0,
        min_distance: float = 0.3,
        max_steps: int | None = None,
    ) -> None:
        if max_steps is not None and (
            isinstance(max_steps, bool) or not isinstance(max_steps, int) or max_steps < 1
        ):
            raise ValueError(f"max_steps: must be an int >= 1 or None, got {max_steps!r}")
        for name, value in {
            "max_speed": max_speed,
            "target_radius": target_radius,
            "click_speed": click_speed,
            "min_distance": min_distance,
        }.items():
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name}: must be finite and > 0, got {value!r}")
        for name, value in {
            "noise": noise,
            "time_cost": time_cost,
            "effort_cost": effort_cost,
            "precision_cost": precision_cost,
            "out_cost": out_cost,
        }.items():
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"{name}: must be finite and >= 0, got {value!r}")
        if render_mode not in (None, *self.metadata["render_modes"]):
            raise ValueError(f"render_mode: must be None or 'rgb_array', got {render_mode!r}")
        self.render_mode = render_mode
        if min_distance >= 1.6:
            raise ValueError(
                f"min_distance: must be < 1.6 for targets in the box, got {min_distance}"
            )
        self.max_speed = max_speed
        self.noise = noise
        self.target_radius = target_radius
        self.click_speed = click_speed
        self.time_cost = time_cost
        self.effort_cost = effort_cost
        self.precision_cost = precision_cost
        self.out_cost = out_cost
        self.min_distance = min_distance
        self.max_steps = max_steps
        # A step moves at most 2 * max_speed per axis, so positions stay within 1 + 2 * max_speed.
        bound = 1.0 + 2.0 * max_speed
        high = np.array([bound, bound, 2.0 * bound, 2.0 * bound], dtype=np.float32)
        self.observation_space = spaces.Box(-high, high, dtype=np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
        self._x = self._y = 0.0  # cursor
        self._tx = self._ty = 0.0  # target
        self._dist = 0.0
        self._steps = 0
        self._limit = CURSOR_MAX_STEPS
        self._path: list[tuple[float, float]] = []

    def _obs(self) -> np.ndarray:
        x, y = self._x, self._y
        return np.array([x, y, self._tx - x, self._ty - y], dtype=np.float32)

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        rng = self.np_random
        self._tx, self._ty = (float(v) for v in rng.uniform(-0.8, 0.8, size=2))
        while True:
            x, y = (float(v) for v in rng.uniform(-0.9, 0.9, size=2))
            dist = math.hypot(self._tx - x, self._ty - y)
            if dist >= self.min_distance:
                break
        self._x, self._y, self._dist = x, y, dist
        self._path = [(x, y)]
        self._steps = 0
        self._limit = self.max_steps if self.max_steps is not None else self._registered_limit()
        return self._obs(), {"distance": dist}

    def _registered_limit(self) -> int:
        """The ``max_episode_steps`` this env's id was registered with (default 100)."""
        spec = self.spec  # set by gymnasium.make, without max_episode_steps
        registered = gym.registry.get(spec.id) if spec is not None else None
        if registered is not None and registered.max_episode_steps is not None:
            return int(registered.max_episode_steps)
        return CURSOR_MAX_STEPS

    def step(
        self, action: np.ndarray
    ) -> tuple[np.ndarray, SupportsFloat, bool, bool, dict[str, Any]]:
        ax, ay = (min(max(float(v), -1.0), 1.0) for v in np.asarray(action).reshape(2))
        speed = math.hypot(ax, ay)
        ex, ey = self.np_random.standard_normal(2).tolist()
        vmax, sd = self.max_speed, self.noise * speed
        limit = 2.0 * vmax
        self._x += min(max(vmax * (ax + sd * ex), -limit), limit)
        self._y += min(max(vmax * (ay + sd * ey), -limit), limit)
        dist = math.hypot(self._tx - self._x, self._ty - self._y)
        approach, self._dist = self._dist - dist, dist
        self._path.append((self._x, self._y))
        self._steps += 1
        out = abs(self._x) > 1.0 or abs(self._y) > 1.0
        clicked = not out and dist <= self.target_radius and speed <= self.click_speed
        terminated = out or clicked
        truncated = not terminated and self._steps >= self._limit
        last = terminated or truncated
        comps = {
            "approach": approach,
            "time": -self.time_cost,
            "effort": -self.effort_cost * speed * speed,
            "precision": -self.precision_cost * dist / self.target_radius if last else 0.0,
            "out": -self.out_cost if out else 0.0,
        }
        reward = math.fsum(comps.values())
        info: dict[str, Any] = {f"reward_{k}": v for k, v in comps.items()}
        info["distance"] = dist
        return self._obs(), reward, terminated, truncated, info

    def render(self) -> np.ndarray | None:
        """The box (grey frame), the target (green disk) and the cursor's path so far (blue, the
        cursor itself red), as a `(160, 160, 3)` uint8 image; None without a render mode."""
        if self.render_mode is None:
            return None
        size, half = 160, 80.0
        yy, xx = np.mgrid[0:size, 0:size]
        # Pixel centres in env units: the image spans [-1.1, 1.1]^2, y pointing up.
        ux, uy = (xx + 0.5 - half) / half * 1.1, (half - yy - 0.5) / half * 1.1
        frame = np.full((size, size, 3), 255, dtype=np.uint8)
        frame[(np.abs(ux) > 1.0) | (np.abs(uy) > 1.0)] = (200, 200, 200)
        frame[np.hypot(ux - self._tx, uy - self._ty) <= self.target_radius] = (60, 170, 60)
        for px, py in self._path:
            frame[np.hypot(ux - px, uy - py) <= 0.015] = (70, 110, 220)
        frame[np.hypot(ux - self._x, uy - self._y) <= 0.035] = (220, 50, 50)
        return frame


CURSOR_ADAPTER = EnvAdapter.from_info_keys(
    {name: f"reward_{name}" for name in CURSOR_COMPONENTS},
    rate_components={"effort"},
    failure_component="out",
    default_features=("time", "effort", "precision"),
)


def _register() -> None:
    if CURSOR_ENV_ID not in gym.registry:
        gym.register(
            id=CURSOR_ENV_ID,
            entry_point="workers.envs.cursor:CursorPointingEnv",
            max_episode_steps=CURSOR_MAX_STEPS,
        )
    register_adapter(CURSOR_ENV_ID, CURSOR_ADAPTER, replace=True)


_register()
