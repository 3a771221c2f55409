"""`minsub-orch export`: the sb3 and zoo layouts, read back by plain SB3 and by the zoo's `enjoy`.

The models are trained for a few hundred timesteps (seconds); what is checked is the format,
not the policy: the exported files load with SB3's and the zoo's own loaders and act exactly
as the stored model does.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from stable_baselines3 import PPO
from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize
from typer.testing import CliRunner

from cli.app import app
from cli.common import STORAGE_FAILED
from cli.console import console, errors
from db.engine import make_engine
from db.open import open_writable
from orchestrator.failpoints import failpoint
from orchestrator.standalone import stored_artifact, train_and_store
from workers.envs import make
from workers.export import zoo_env_name
from workers.model_bytes import LoadedModel, NormStats, load_model, read_norm
from workers.training import TrainSpec, evaluate

CURSOR = "minsub/CursorPointing-v0"
BIPEDAL = "BipedalWalker-v3"
TINY = {"n_steps": 64, "batch_size": 64, "n_envs": 1, "n_epochs": 1}
SEEDS = (5, 6, 7)

runner = CliRunner()


@pytest.fixture(autouse=True)
def wide_console() -> None:
    console.width = 250
    errors.width = 250


def _store(url: str, env_id: str, storage: Path, **hyperparams: Any) -> int:
    spec = TrainSpec(
        env_id=env_id, weights={}, seed=0, timesteps=128, hyperparams={**TINY, **hyperparams}
    )
    summary = train_and_store(open_writable(url), spec, episodes=1, storage=storage)
    return int(summary["model"])


@pytest.fixture(scope="module")
def stored(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """A database with two tiny cursor models: 1 normalised (the default), 2 not."""
    folder = tmp_path_factory.mktemp("export")
    url = f"sqlite:///{folder / 'minsub.db'}"
    storage = folder / "runs"
    normalised = _store(url, CURSOR, storage)
    plain = _store(url, CURSOR, storage, normalize=False)
    return {"url": url, "storage": storage, "normalised": normalised, "plain": plain}


def invoke(*args: str) -> tuple[int, str]:
    result = runner.invoke(app, list(args))
    return result.exit_code, result.output + (result.stderr if result.stderr_bytes else "")


def on_model(
    stored: dict[str, Any], command: str, model: int | str, out: Path, *extra: str
) -> tuple[int, str]:
    """`minsub-orch COMMAND MODEL -o OUT EXTRA... --db` the fixture's database."""
    return invoke(command, str(model), "-o", str(out), *extra, "--db", stored["url"])


def _artifact(url: str, model_id: int) -> bytes:
    return stored_artifact(make_engine(url), model_id)[0]


def _enjoy(folder: Path, env_id: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    command = [sys.executable, "-m", "rl_zoo3.enjoy", "--algo", "ppo", "--env", env_id]
    command += ["-f", str(folder), "--exp-id", "1", "--no-render", "-n", "200"]
    command += ["--device", "cpu", "--gym-packages", "workers.envs"]
    env = os.environ | {"CUDA_VISIBLE_DEVICES": ""}
    return subprocess.run(
        command, cwd=cwd, env=env, capture_output=True, text=True, timeout=300, check=False
    )


def test_zoo_layout_is_the_zoos_experiment_folder(stored: dict[str, Any], tmp_path: Path) -> None:
    out = tmp_path / "zoo"
    code, text = on_model(stored, "export", stored["normalised"], out)
    assert code == 0, text
    name = "minsub-CursorPointing-v0"
    experiment = out / "ppo" / f"{name}_1"
    params = experiment / name
    assert sorted(p.name for p in experiment.iterdir()) == [name, f"{name}.zip"]
    files = sorted(p.name for p in params.iterdir())
    assert files == ["args.yml", "config.yml", "meta.json", "vecnormalize.pkl"]
    assert "rl_zoo3.enjoy --algo ppo --env minsub/CursorPointing-v0" in text
    # what the zoo's loader reads: config.yml through its own get_saved_hyperparams
    from rl_zoo3.utils import get_saved_hyperparams

    hyperparams, stats_path = get_saved_hyperparams(str(params), test_mode=True)
    assert stats_path == str(params)
    assert hyperparams["normalize"] is True and hyperparams["n_steps"] == 64
    assert hyperparams["n_timesteps"] == 128
    args = yaml.load((params / "args.yml").read_text(), Loader=yaml.UnsafeLoader)
    assert args["env_kwargs"] is None and args["algo"] == "ppo" and args["env"] == CURSOR
    meta = json.loads((params / "meta.json").read_text())
    assert meta["env_id"] == CURSOR and meta["timesteps"] == 128
    assert isinstance(PPO.load(experiment / f"{name}.zip", device="cpu"), PPO)


@pytest.mark.slow  # the zoo's `enjoy` in a subprocess
@pytest.mark.parametrize("env_id", [CURSOR, pytest.param(BIPEDAL, id="bipedal")])
def test_the_zoos_enjoy_runs_an_exported_model(
    stored: dict[str, Any], tmp_path: Path, env_id: str
) -> None:
    if env_id == CURSOR:
        model_id = stored["normalised"]
    else:
        model_id = _store(stored["url"], env_id, stored["storage"])
    out = tmp_path / "zoo"
    code, text = on_model(stored, "export", model_id, out)
    assert code == 0, text
    done = _enjoy(out, env_id, tmp_path)
    assert done.returncode == 0, done.stdout + done.stderr
    name = zoo_env_name(env_id)
    assert f"Loading {out / 'ppo' / f'{name}_1' / f'{name}.zip'}" in done.stdout
    assert "Loading running average" in done.stdout  # it used our vecnormalize.pkl


def _plain_sb3_rollouts(
    folder: Path, original: LoadedModel, env_id: str, seeds: tuple[int, ...]
) -> list[tuple[int, float]]:
    """Episodes of the exported files driven by plain SB3 (PPO.load, VecNormalize.load), each
    action checked against the original's; (length, return) per seed."""
    model = PPO.load(folder / "model.zip", device="cpu")
    vecnorm = VecNormalize.load(
        str(folder / "vecnormalize.pkl"), DummyVecEnv([lambda: make(env_id)])
    )
    assert vecnorm.training is False and vecnorm.norm_reward is False
    episodes = []
    env = make(env_id)
    for seed in seeds:
        obs, _ = env.reset(seed=seed)
        total, length, done = 0.0, 0, False
        while not done:
            action, _ = model.predict(vecnorm.normalize_obs(obs), deterministic=True)
            np.testing.assert_array_equal(action, original.act(obs))
            obs, reward, terminated, truncated, _ = env.step(action)
            total, length, done = total + float(reward), length + 1, terminated or truncated
        episodes.append((length, total))
    env.close()
    vecnorm.close()
    return episodes


def test_sb3_export_round_trips_to_the_same_evaluation(
    stored: dict[str, Any], tmp_path: Path
) -> None:
    out = tmp_path / "sb3"
    code, text = on_model(stored, "export", stored["normalised"], out, "--format", "sb3")
    assert code == 0, text
    assert sorted(p.name for p in out.iterdir()) == ["meta.json", "model.zip", "vecnormalize.pkl"]
    data = _artifact(stored["url"], stored["normalised"])
    original = load_model(data)
    expected = evaluate(data, CURSOR, SEEDS)

    # the pickle holds exactly the stored statistics
    vecnorm = VecNormalize.load(str(out / "vecnormalize.pkl"), DummyVecEnv([lambda: make(CURSOR)]))
    norm = read_norm(data)
    assert norm is not None
    exported_norm = NormStats.from_vecnormalize(vecnorm)
    np.testing.assert_array_equal(exported_norm.obs_mean, norm.obs_mean)
    np.testing.assert_array_equal(exported_norm.obs_var, norm.obs_var)
    assert (exported_norm.clip_obs, exported_norm.epsilon) == (norm.clip_obs, norm.epsilon)

    # our evaluation of the re-loaded files: the same episodes, component by component
    reloaded = LoadedModel(
        algo="ppo", model=PPO.load(out / "model.zip", device="cpu"), norm=exported_norm, meta={}
    )
    assert evaluate(reloaded, CURSOR, SEEDS) == expected

    # plain SB3, no minsub code in the loop: the same actions, lengths and returns
    plain = _plain_sb3_rollouts(out, original, CURSOR, SEEDS)
    assert plain == [(r.length, pytest.approx(r.env_return, abs=1e-9)) for r in expected]


@pytest.mark.parametrize("layout", ["sb3", "zoo"])
def test_an_export_imported_as_an_sb3_demonstrator_evaluates_the_same(
    stored: dict[str, Any], tmp_path: Path, layout: str
) -> None:
    """The issue's round trip: export, import as `kind = "sb3"`, the same evaluation vectors."""
    demonstrators = pytest.importorskip("workers.demonstrators")
    out = tmp_path / layout
    model_id = str(stored["normalised"])
    code, text = on_model(stored, "export", model_id, out, "--format", layout)
    assert code == 0, text
    if layout == "sb3":
        imported = demonstrators.import_sb3(
            out / "model.zip", CURSOR, vecnormalize=out / "vecnormalize.pkl"
        )
    else:
        imported = demonstrators.import_sb3(out / "ppo" / "minsub-CursorPointing-v0_1", CURSOR)
    data = _artifact(stored["url"], stored["normalised"])
    assert imported.algo == "ppo"
    assert evaluate(imported.data, CURSOR, SEEDS) == evaluate(data, CURSOR, SEEDS)


def test_a_model_without_normalisation_exports_no_pickle(
    stored: dict[str, Any], tmp_path: Path
) -> None:
    model_id = str(stored["plain"])
    code, text = on_model(stored, "export", model_id, tmp_path / "s", "--format", "sb3")
    assert code == 0, text
    assert sorted(p.name for p in (tmp_path / "s").iterdir()) == ["meta.json", "model.zip"]
    code, text = on_model(stored, "export", model_id, tmp_path / "z")
    assert code == 0, text
    params = tmp_path / "z" / "ppo" / "minsub-CursorPointing-v0_1" / "minsub-CursorPointing-v0"
    assert not (params / "vecnormalize.pkl").exists()
    assert yaml.safe_load((params / "config.yml").read_text())["normalize"] is False
    data = _artifact(stored["url"], stored["plain"])
    model = PPO.load(tmp_path / "s" / "model.zip", device="cpu")
    reloaded = LoadedModel(algo="ppo", model=model, norm=None, meta={})
    assert evaluate(reloaded, CURSOR, SEEDS) == evaluate(data, CURSOR, SEEDS)


def test_export_refuses_a_missing_model_and_a_bad_format(
    stored: dict[str, Any], tmp_path: Path
) -> None:
    out = tmp_path / "out"
    result = runner.invoke(app, ["export", "999", "-o", str(out), "--db", stored["url"]])
    assert result.exit_code == 2
    assert result.stderr.strip() == "error: model 999 does not exist in this database"
    code, text = on_model(stored, "export", 1, out, "--format", "onnx")
    assert code == 2 and "--format must be one of sb3, zoo" in text
    code, text = invoke("export", "1", "-o", str(out), "--db", str(tmp_path / "missing.db"))
    assert code == 2
    assert not out.exists()


@pytest.mark.parametrize(
    ("env_id", "expected"),
    [
        ("BipedalWalker-v3", "BipedalWalker-v3"),
        (CURSOR, "minsub-CursorPointing-v0"),
        ("mymodule:My/Env-v1", "My-Env-v1"),
    ],
)
def test_zoo_env_name_follows_the_zoo(env_id: str, expected: str) -> None:
    from huggingface_sb3 import EnvironmentName

    assert zoo_env_name(env_id) == expected == str(EnvironmentName(env_id))


# render: MP4 and another env --------------------------------------------------------------------


def test_render_writes_an_mp4_that_imageio_reads(stored: dict[str, Any], tmp_path: Path) -> None:
    import imageio.v3 as iio

    for name, extra in (("by-suffix.mp4", []), ("by-option.video", ["--format", "mp4"])):
        video = tmp_path / name
        code, text = on_model(
            stored, "render", stored["normalised"], video, "--max-steps", "15", *extra
        )
        assert code == 0, text
        assert "(16 frames)" in text
        frames = iio.imread(video, plugin="FFMPEG", extension=".mp4", index=None)
        assert frames.shape[:3] == (16, 160, 160)


def test_render_on_another_env_with_the_same_spaces(stored: dict[str, Any], tmp_path: Path) -> None:
    from tests.workers.test_render import LONG, register_long

    register_long()
    gif = tmp_path / "long.gif"
    code, text = on_model(
        stored, "render", stored["normalised"], gif, "--env", LONG, "--max-steps", "5"
    )
    assert code == 0, text
    assert gif.read_bytes()[:6] in (b"GIF87a", b"GIF89a")


def test_render_refuses_other_spaces_and_unknown_formats(
    stored: dict[str, Any], tmp_path: Path
) -> None:
    model_id = str(stored["normalised"])
    for args, expected in (
        (["-o", str(tmp_path / "w.gif"), "--env", "BipedalWalker-v3"], "observation space"),
        (["-o", str(tmp_path / "w.gif"), "--env", "NoSuchEnv-v9"], "unknown env id"),
        (["-o", str(tmp_path / "w.webm")], "cannot tell the video format"),
        (["-o", str(tmp_path / "w.gif"), "--format", "avi"], "--format must be gif or mp4"),
    ):
        result = runner.invoke(app, ["render", model_id, *args, "--db", stored["url"]])
        assert result.exit_code == 2, (args, result.output)
        assert expected in result.stderr and result.stderr.count("error:") == 1, args
    assert list(tmp_path.iterdir()) == []


def test_render_and_export_that_cannot_write_exit_with_one_line_and_leave_nothing(
    stored: dict[str, Any], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    model_id, url = str(stored["normalised"]), stored["url"]
    # A full disk under the video: exit 75 (EX_TEMPFAIL: run it again once there is space).
    monkeypatch.setenv("MINSUB_FAILPOINT", "render_output:1:ENOSPC")
    failpoint("render_output")  # arms the next file write
    gif = tmp_path / "w.gif"
    result = runner.invoke(
        app, ["render", model_id, "-o", str(gif), "--max-steps", "5", "--db", url]
    )
    assert result.exit_code == STORAGE_FAILED, result.output
    assert result.stderr.strip() == f"error: cannot write {gif}: No space left on device"
    assert list(tmp_path.iterdir()) == []  # not even the temporary file
    # An output under a file, which no folder can be made at: the user's to fix, exit 2.
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    for command, out in (("render", blocker / "w.gif"), ("export", blocker / "out")):
        result = runner.invoke(app, [command, model_id, "-o", str(out), "--db", url])
        assert result.exit_code == 2, (command, result.output)
        [line] = result.stderr.strip().splitlines()
        assert line.startswith(f"error: cannot write {blocker}"), line
    assert list(tmp_path.iterdir()) == [blocker]
