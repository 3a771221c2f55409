"""Rollouts of a model as frames, and GIFs or MP4 videos of them (the CLI's `render`, the reward
study).

A model can be rendered on another env than its own (`render --env`, e.g. a BipedalWalker-v3
model on BipedalWalkerHardcore-v3) when that env's observation and action spaces equal the
model's (`check_spaces`). MP4 goes through imageio's FFMPEG plugin (the `imageio-ffmpeg`
package, which ships an ffmpeg binary).
"""

from __future__ import annotations

import importlib.util
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import gymnasium as gym
import imageio.v3 as iio
import numpy as np

from workers.envs import adapter_for, make
from workers.model_bytes import LoadedModel, load_model
from workers.rollout import run_episode
from workers.training import single_thread


def render_frames(
    model: bytes | LoadedModel, env_id: str, seed: int, *, max_steps: int | None = None
) -> list[np.ndarray]:
    """The RGB frames of one deterministic episode from `reset(seed=seed)` (first frame: reset).

    `model` is an artifact (bytes: unpickled, so only ones this system wrote) or a loaded model.
    `env_id` may be another env than the model's own if its spaces match (else `ValueError`).
    """
    adapter_for(env_id)  # a clear ValueError for an env without a components adapter
    loaded = model if isinstance(model, LoadedModel) else load_model(model)
    frames: list[np.ndarray] = []

    def grab(env: gym.Env[Any, Any]) -> None:
        frame = env.render()
        if frame is not None:
            frames.append(np.asarray(frame))

    with single_thread():
        env = make(env_id, render_mode="rgb_array")
        try:
            check_spaces(loaded, env, env_id)
            run_episode(loaded, env, env_id, seed, max_steps=max_steps, on_step=grab)
        finally:
            env.close()
    return frames


def check_spaces(loaded: LoadedModel, env: gym.Env[Any, Any], env_id: str) -> None:
    """Raise `ValueError` unless `env`'s observation and action spaces equal the model's (as
    SB3 compares them: shape, dtype and bounds)."""
    model = loaded.model
    own = loaded.meta.get("env_id", "its env")
    for what, theirs, ours in (
        ("observation", env.observation_space, model.observation_space),
        ("action", env.action_space, model.action_space),
    ):
        if theirs != ours:
            mine, other = _describe(ours), _describe(theirs)
            differs = f"is {other}, the model's {mine}" if mine != other else "has other bounds"
            raise ValueError(
                f"env {env_id!r} does not fit this model (trained on {own}): its {what} space "
                f"{differs}"
            )


def _describe(space: gym.Space[Any]) -> str:
    """A space in one short line: its class, shape and dtype (bounds left out)."""
    return f"{type(space).__name__} {space.shape} {space.dtype}"


VIDEO_FORMATS = ("gif", "mp4")
"""What `write_video` writes (and `render --format` takes)."""


def video_format(path: str | Path, fmt: str | None = None) -> str:
    """`fmt` if given, else the format `path`'s suffix names; `ValueError` for anything that is
    not one of `VIDEO_FORMATS`, and for mp4 without the imageio-ffmpeg package."""
    chosen = fmt if fmt is not None else Path(path).suffix.lower().lstrip(".")
    if chosen not in VIDEO_FORMATS:
        if fmt is None:
            raise ValueError(
                f"cannot tell the video format from {str(path)!r}: name it .gif or .mp4, "
                "or give --format gif|mp4"
            )
        raise ValueError(f"--format must be gif or mp4, not {fmt!r}")
    if chosen == "mp4" and importlib.util.find_spec("imageio_ffmpeg") is None:
        raise ValueError("mp4 needs the imageio-ffmpeg package: pip install 'minsub-orch[video]'")
    return chosen


def _kept(frames: Sequence[np.ndarray], *, every: int, scale: int, fps: int) -> np.ndarray:
    if not frames:
        raise ValueError("frames: nothing to write")
    if every < 1 or scale < 1 or fps < 1:
        raise ValueError("every, scale and fps must be >= 1")
    return np.stack([f[::scale, ::scale] for f in frames[::every]])


def _output(path: str | Path) -> Path:
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    return out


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
    kept = _kept(frames, every=every, scale=scale, fps=fps)
    out = _output(path)
    iio.imwrite(out, kept, extension=".gif", duration=1000.0 * every / fps, loop=0)
    return out


def write_mp4(
    frames: Sequence[np.ndarray],
    path: str | Path,
    *,
    fps: int = 30,
    every: int = 1,
    scale: int = 1,
) -> Path:
    """Write every `every`-th frame, downsampled by `scale`, as an H.264 MP4 playing `fps`
    episode frames a second (real speed, as the GIF). Frames are cropped to even sizes (what
    H.264's yuv420p needs) rather than resized."""
    kept = _kept(frames, every=every, scale=scale, fps=fps)
    height, width = kept.shape[1] // 2 * 2, kept.shape[2] // 2 * 2
    out = _output(path)
    iio.imwrite(
        out,
        kept[:, :height, :width],
        plugin="FFMPEG",
        extension=".mp4",
        fps=fps / every,
        macro_block_size=1,
        output_params=["-f", "mp4"],  # the container, whatever the file's name
    )
    return out


def write_video(
    frames: Sequence[np.ndarray], path: str | Path, *, fmt: str | None = None, scale: int = 1
) -> Path:
    """Write `frames` as a GIF or an MP4 (`fmt`, default from `path`'s suffix: `video_format`)
    with each format's defaults."""
    if video_format(path, fmt) == "mp4":
        return write_mp4(frames, path, scale=scale)
    return write_gif(frames, path, scale=scale)
