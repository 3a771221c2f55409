"""Model artifacts: round trip, content hash, no unpickling where none is needed; GIFs."""

from __future__ import annotations

import io
import json
import zipfile
from pathlib import Path

import numpy as np
import pytest
import torch
from stable_baselines3 import PPO

from workers.model_bytes import (
    LoadedModel,
    dump_model,
    load_model,
    model_hash,
    read_meta,
    read_norm,
    read_parameters,
)
from workers.render import render_frames, write_gif
from workers.training import TrainOutput, TrainSpec, evaluate, train

CURSOR = "minsub/CursorPointing-v0"


@pytest.fixture(scope="module")
def trained() -> TrainOutput:
    return train(TrainSpec(CURSOR, {"time": 3.0}, seed=4, timesteps=256))


def _entries(data: bytes) -> dict[str, bytes]:
    with zipfile.ZipFile(io.BytesIO(data)) as zf:
        return {n: zf.read(n) for n in zf.namelist()}


def test_artifact_layout_and_meta(trained: TrainOutput) -> None:
    entries = _entries(trained.model)
    assert sorted(entries) == ["meta.json", "sb3.zip", "vecnormalize.json"]
    meta = read_meta(trained.model)
    assert meta["algo"] == "ppo" and meta["env_id"] == CURSOR and meta["seed"] == 4
    assert meta["weights"] == {"time": 3.0} and meta["timesteps"] == 256
    assert meta["hyperparams"]["n_envs"] == 2
    assert trained.model_hash == model_hash(trained.model)
    assert len(trained.model_hash) == 64


def test_sb3_zip_loads_with_plain_sb3(trained: TrainOutput) -> None:
    plain = PPO.load(io.BytesIO(_entries(trained.model)["sb3.zip"]), device="cpu")
    ours = load_model(trained.model)
    for k, v in ours.model.policy.state_dict().items():
        assert torch.equal(plain.policy.state_dict()[k], v)


def test_round_trip_keeps_behaviour_and_hash(trained: TrainOutput) -> None:
    loaded = load_model(trained.model)
    assert isinstance(loaded, LoadedModel) and loaded.norm is not None
    again = dump_model(loaded.model, None, meta={k: v for k, v in loaded.meta.items()})
    assert read_norm(again) is None
    # evaluation from bytes and from a loaded model agree
    assert evaluate(trained.model, CURSOR, [1, 2]) == evaluate(loaded, CURSOR, [1, 2])


def test_hash_ignores_zip_timestamps_but_not_parameters(trained: TrainOutput) -> None:
    loaded = load_model(trained.model)
    meta = dict(loaded.meta)
    meta.pop("format")
    from workers.training import make_train_env

    _, vecnorm = make_train_env(CURSOR, {}, meta["hyperparams"])
    assert vecnorm is not None
    stats = read_norm(trained.model)
    assert stats is not None
    stats.apply_to(vecnorm)
    # re-dumped (new SB3 zip, new pickles): same content, same hash
    assert model_hash(dump_model(loaded.model, vecnorm, meta=meta)) == trained.model_hash
    with torch.no_grad():
        next(loaded.model.policy.parameters()).add_(1e-6)
    assert model_hash(dump_model(loaded.model, vecnorm, meta=meta)) != trained.model_hash
    assert model_hash(dump_model(loaded.model, vecnorm, meta={**meta, "seed": 5})) != (
        trained.model_hash
    )


def test_reading_parameters_does_not_unpickle(
    trained: TrainOutput, monkeypatch: pytest.MonkeyPatch
) -> None:
    import pickle

    def refuse(*_: object, **__: object) -> None:
        raise AssertionError("unpickled")

    monkeypatch.setattr(pickle, "loads", refuse)
    params, _ = read_parameters(trained.model)
    assert "policy" in params
    assert model_hash(trained.model) == trained.model_hash


@pytest.mark.parametrize(
    "data", [b"junk", b"", None, "a string"], ids=["junk", "empty", "none", "str"]
)
def test_bad_artifacts(data: object) -> None:
    with pytest.raises((ValueError, TypeError)):
        load_model(data)  # type: ignore[arg-type]


def test_artifact_of_unknown_format() -> None:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as zf:
        zf.writestr("meta.json", json.dumps({"format": "other/9"}))
        zf.writestr("sb3.zip", b"")
    with pytest.raises(ValueError, match="format"):
        read_meta(buf.getvalue())


def test_write_gif(tmp_path: Path) -> None:
    frames = [np.full((40, 60, 3), i * 20, dtype=np.uint8) for i in range(10)]
    path = write_gif(frames, tmp_path / "sub" / "x.gif", every=2, scale=2)
    import imageio.v3 as iio

    back = iio.imread(path)
    assert back.shape[0] == 5 and back.shape[1:3] == (20, 30)
    with pytest.raises(ValueError):
        write_gif([], tmp_path / "y.gif")


@pytest.mark.slow
def test_render_bipedal_walker(tmp_path: Path) -> None:
    out = train(
        TrainSpec(
            "BipedalWalker-v3", {}, seed=0, timesteps=64, hyperparams={"n_envs": 1, "n_steps": 64}
        )
    )
    frames = render_frames(out.model, "BipedalWalker-v3", seed=3, max_steps=10)
    assert len(frames) == 11 and frames[0].ndim == 3
    assert write_gif(frames, tmp_path / "w.gif").stat().st_size > 0
