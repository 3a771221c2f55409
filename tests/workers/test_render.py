"""Rendering a model on another env with the same spaces, and MP4 beside GIF."""

from __future__ import annotations

from pathlib import Path

import gymnasium as gym
import imageio.v3 as iio
import numpy as np
import pytest

from workers.envs import register_adapter
from workers.envs.cursor import CURSOR_ADAPTER
from workers.model_bytes import load_model
from workers.render import render_frames, video_format, write_mp4, write_video
from workers.training import TrainSpec, train

CURSOR = "minsub/CursorPointing-v0"
LONG = "minsub-test/CursorPointingLong-v0"
"""The cursor task with a longer time limit: another env id with the cursor's spaces."""


def register_long() -> None:
    """Register `LONG` with gymnasium and the adapter registry (idempotent)."""
    if LONG not in gym.registry:
        gym.register(
            id=LONG, entry_point="workers.envs.cursor:CursorPointingEnv", max_episode_steps=150
        )
    register_adapter(LONG, CURSOR_ADAPTER, replace=True)


register_long()


@pytest.fixture(scope="module")
def cursor_model() -> bytes:
    spec = TrainSpec(
        CURSOR, {}, seed=0, timesteps=64, hyperparams={"n_envs": 1, "n_steps": 64, "n_epochs": 1}
    )
    return train(spec).model


def _frame_count(path: Path) -> int:
    return int(iio.imread(path, plugin="FFMPEG", extension=".mp4", index=None).shape[0])


def test_a_model_renders_on_another_env_with_its_spaces(cursor_model: bytes) -> None:
    own = render_frames(cursor_model, CURSOR, seed=4, max_steps=5)
    other = render_frames(load_model(cursor_model), LONG, seed=4, max_steps=5)
    assert len(other) == len(own) == 6
    # the same env class, reset from the same seed: the same first picture
    np.testing.assert_array_equal(other[0], own[0])


def test_an_env_with_other_spaces_or_no_adapter_is_refused(cursor_model: bytes) -> None:
    with pytest.raises(ValueError, match=r"BipedalWalker-v3.*observation space"):
        render_frames(cursor_model, "BipedalWalker-v3", seed=0, max_steps=2)
    with pytest.raises(ValueError, match="unknown env id"):
        render_frames(cursor_model, "NoSuchEnv-v9", seed=0, max_steps=2)


def test_mp4_keeps_every_frame_at_an_even_size(tmp_path: Path) -> None:
    frames = [np.full((41, 61, 3), 10 * i, dtype=np.uint8) for i in range(12)]
    path = write_mp4(frames, tmp_path / "sub" / "x.mp4")
    assert _frame_count(path) == 12
    props = iio.immeta(path, plugin="FFMPEG")
    assert props["size"] == (60, 40) and props["fps"] == 30.0
    assert _frame_count(write_mp4(frames, tmp_path / "half.mp4", every=3, scale=2)) == 4
    with pytest.raises(ValueError, match="nothing to write"):
        write_mp4([], tmp_path / "y.mp4")


def test_the_format_comes_from_the_suffix_unless_given(tmp_path: Path) -> None:
    assert video_format("a.gif") == "gif"
    assert video_format("a.MP4") == "mp4"
    assert video_format("a.gif", "mp4") == "mp4"
    with pytest.raises(ValueError, match="cannot tell the video format"):
        video_format("a.webm")
    with pytest.raises(ValueError, match="--format must be gif or mp4"):
        video_format("a.gif", "avi")
    frames = [np.zeros((16, 16, 3), dtype=np.uint8) for _ in range(4)]
    assert write_video(frames, tmp_path / "a.gif").read_bytes()[:6] in (b"GIF87a", b"GIF89a")
    assert _frame_count(write_video(frames, tmp_path / "a.video", fmt="mp4")) == 4
