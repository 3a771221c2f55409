"""An extra evaluation env for tests: the small test env with a larger target, the same spaces.

Light (gymnasium and the env adapters only), so that the worker tests can use it without the
orchestrator that `tests.support` pulls in."""

from __future__ import annotations

import gymnasium as gym

from workers.envs import register_adapter
from workers.envs.cursor import CURSOR_ADAPTER

WIDE_CURSOR = "minsub/CursorPointingWide-v0"


def register_wide_cursor() -> None:
    """Register `WIDE_CURSOR` with gymnasium and give it the cursor env's adapter (again:
    idempotent)."""
    if WIDE_CURSOR not in gym.registry:
        gym.register(
            id=WIDE_CURSOR,
            entry_point="workers.envs.cursor:CursorPointingEnv",
            max_episode_steps=60,
            kwargs={"target_radius": 0.2},
        )
    register_adapter(WIDE_CURSOR, CURSOR_ADAPTER, replace=True)
