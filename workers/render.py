"""Rollouts of a model as frames, and GIFs of them (the CLI's `render`, the reward study)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import gymnasium as gym
import imageio.v3 as iio
import numpy as np

from workers.envs import make
from workers.models import LoadedModel, load_model
from workers.rollout import run_episode
from workers.training import single_thread


def render_frames(
    model: bytes | LoadedModel, env_id: str, seed: int, *, max_steps: int | None = None
) -> list[np.ndarray]:
    """The RGB frames of one deterministic episode from `reset(seed=seed)` (first frame: reset).

    `model` is an artifact (bytes: unpickled, so only ones this system wrote) or a loaded model.
    """
    loaded = model if isinstance(model, LoadedModel) else load_model(model)
    frames: list[np.ndarray] = []

    def grab(env: gym.Env[Any, Any]) -> None:
        frame = env.render()
        if frame is not None:
            frames.append(np.asarray(frame))

    with single_thread():
        env = make(env_id, render_mode="rgb_array")
        try:
            run_episode(loaded, env, env_id, seed, max_steps=max_steps, on_step=grab)
        finally:
            env.close()
    return frames


def write_gif(
    frames: Sequence[np.ndarray],
    path: str | Path,
    *,
    fps: int = 30,
    every: int = 2,
    scale: int = 1,
) -> Path:
    """Write every `every`-th frame, downsampled by `scale`, as a looping GIF at `fps` (of the
    episode's time: the GIF plays at real speed)."""
    if not frames:
        raise ValueError("frames: nothing to write")
    if every < 1 or scale < 1 or fps < 1:
        raise ValueError("every, scale and fps must be >= 1")
    kept = np.stack([f[::scale, ::scale] for f in frames[::every]])
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    iio.imwrite(out, kept, extension=".gif", duration=1000.0 * every / fps, loop=0)
    return out
