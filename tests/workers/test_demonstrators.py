"""Reading demonstrators (`workers.demonstrators`): replays are exact and divergence is refused,
SB3 zips become artifacts that act like the zip, cost tables are checked cell by cell."""

from __future__ import annotations

import json
import math
import pickle
import zipfile
from pathlib import Path

import numpy as np
import pytest
from stable_baselines3 import PPO

from tests.demonstrator_inputs import (
    minari_root,
    play,
    write_actions,
    write_features,
    write_minari,
    write_sb3,
)
from workers.demonstrators import (
    DemonstratorError,
    fits_learner,
    import_sb3,
    read_actions,
    read_features,
    read_minari,
    replay,
    zoo_env_name,
)
from workers.envs import CURSOR_ENV_ID
from workers.model_bytes import LoadedModel, NormStats, read_meta, read_norm
from workers.training import evaluate

FEATURES = ("time", "effort", "precision")


def test_a_replay_gives_exactly_the_recorded_return_and_its_components() -> None:
    actions, recorded = play(7, np.random.default_rng(1))
    record = replay(CURSOR_ENV_ID, 7, actions, label="e", recorded_return=recorded)
    assert record.env_return == recorded  # the same floats, summed the same way
    assert record.length == len(actions) and record.seed == 7
    assert math.fsum(record.costs.values()) == pytest.approx(-recorded, abs=1e-12)
    assert set(record.costs) == {"approach", "time", "effort", "precision", "out"}


def test_a_recorded_file_replays_every_episode(tmp_path: Path) -> None:
    path = write_actions(tmp_path / "play.json", seeds=(11, 12, 13))
    document = json.loads(path.read_text())
    records = read_actions(path, CURSOR_ENV_ID)
    assert [r.seed for r in records] == [11, 12, 13]
    assert [r.env_return for r in records] == [e["return"] for e in document["episodes"]]


def _rewrite(path: Path, episode: int, **changes: object) -> Path:
    document = json.loads(path.read_text())
    document["episodes"][episode].update(changes)
    path.write_text(json.dumps(document))
    return path


def test_a_replay_that_diverges_is_refused_naming_the_episode(tmp_path: Path) -> None:
    path = write_actions(tmp_path / "play.json")
    document = json.loads(path.read_text())
    wrong_return = document["episodes"][1]["return"] + 0.01
    _rewrite(path, 1, **{"return": wrong_return})
    with pytest.raises(DemonstratorError, match=r"episode 1 \(seed 12\).*diverges.*return"):
        read_actions(path, CURSOR_ENV_ID)
    # A record cut short: the env's episode goes on after its last action.
    actions = document["episodes"][0]["actions"]
    with pytest.raises(DemonstratorError, match="goes on after its"):
        replay(CURSOR_ENV_ID, 11, actions[:-3], label="e")
    # Another seed: the episode ends at another step (or later), never as recorded.
    with pytest.raises(DemonstratorError, match="diverges"):
        replay(
            CURSOR_ENV_ID,
            999,
            actions,
            label="e",
            recorded_return=document["episodes"][0]["return"],
        )


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"actions": [[0.1, 0.2, 0.3]]}, r"action 0 has shape \(3,\)"),
        ({"actions": [["fast", 0.2]]}, "not numeric"),
        ({"seed": -1}, "seed must be an integer"),
        ({"retrun": 3.0}, "unknown key 'retrun'"),
    ],
)
def test_bad_recorded_play_is_refused(
    tmp_path: Path, change: dict[str, object], message: str
) -> None:
    path = _rewrite(write_actions(tmp_path / "play.json"), 0, **change)
    with pytest.raises(DemonstratorError, match=message):
        read_actions(path, CURSOR_ENV_ID)


def test_recorded_play_on_another_env_is_refused(tmp_path: Path) -> None:
    path = write_actions(tmp_path / "play.json", env_id="BipedalWalker-v3")
    with pytest.raises(DemonstratorError, match="recorded on 'BipedalWalker-v3'"):
        read_actions(path, CURSOR_ENV_ID)


def test_a_minari_dataset_replays_from_its_seeds_and_one_without_seeds_is_refused(
    tmp_path: Path,
) -> None:
    with minari_root(tmp_path / "datasets"):
        dataset = write_minari("minsub/cursor-test-v0", seeds=(21, 22))
        records, data = read_minari("minsub/cursor-test-v0", CURSOR_ENV_ID)
        write_minari("minsub/unseeded-v0", seeds=(None,))
        with pytest.raises(DemonstratorError, match="episode 0 has no recorded seed"):
            read_minari("minsub/unseeded-v0", CURSOR_ENV_ID)
        with pytest.raises(DemonstratorError, match="not found locally"):
            read_minari("minsub/missing-v0", CURSOR_ENV_ID)
    assert data == tmp_path / "datasets" / "minsub" / "cursor-test-v0" / "data"
    episodes = list(dataset.iterate_episodes())
    assert [r.seed for r in records] == [21, 22]
    assert [r.length for r in records] == [len(e) for e in episodes]
    assert [r.env_return for r in records] == pytest.approx(
        [float(np.sum(e.rewards)) for e in episodes], abs=1e-9
    )
    # The dataset's own folder works as well as its id.
    again, _ = read_minari(str(data.parent), CURSOR_ENV_ID)
    assert [r.env_return for r in again] == [r.env_return for r in records]


def test_a_cost_table_is_read_as_given(tmp_path: Path) -> None:
    path = write_features(
        tmp_path / "costs.csv",
        header=("episode", "time", "effort", "precision", "length", "outcome", "return"),
        rows=(("a", 0.5, 0.3, 1.2, 40, "failure", -3.0), ("b", 0.7, 0.2, 0.4, "", "", "")),
    )
    first, second = read_features(path, CURSOR_ENV_ID, FEATURES)
    assert first.costs == {"time": 0.5, "effort": 0.3, "precision": 1.2}
    assert (first.length, first.outcome, first.env_return, first.seed) == (40, "failure", -3.0, -1)
    assert (second.length, second.outcome) == (100, "time_limit")  # the horizon; not padded
    assert second.env_return == pytest.approx(-(0.7 + 0.2 + 0.4))


@pytest.mark.parametrize(
    ("header", "rows", "message"),
    [
        (("episode", "time", "effort"), (("a", 1, 2),), "no column 'precision'"),
        (("episode", *FEATURES), (("a", 1, "lots", 2),), "line 2 .*'effort'.*not a number"),
        (("episode", *FEATURES), (("a", 1, "nan", 2),), "not finite"),
        (("episode", *FEATURES, "speed"), (("a", 1, 2, 3, 4),), "unknown column 'speed'"),
        (("episode", *FEATURES), (("a", 1, 2, 3), ("a", 1, 2, 3)), "named twice"),
        (("episode", *FEATURES, "length"), (("a", 1, 2, 3, 101),), "length must be"),
        (("episode", *FEATURES), (), "no episodes"),
    ],
)
def test_a_bad_cost_table_is_refused(
    tmp_path: Path, header: tuple[str, ...], rows: tuple[tuple[object, ...], ...], message: str
) -> None:
    path = write_features(tmp_path / "costs.csv", header=header, rows=rows)
    with pytest.raises(DemonstratorError, match=message):
        read_features(path, CURSOR_ENV_ID, FEATURES)


@pytest.fixture(scope="module")
def zips(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    folder = tmp_path_factory.mktemp("sb3")
    plain, _ = write_sb3(folder, vecnormalize=False)
    normed, norm = write_sb3(folder, vecnormalize=True)
    assert norm is not None
    return {"plain": plain, "normed": normed, "vecnormalize": norm}


def test_an_sb3_zip_becomes_an_artifact_that_acts_like_it(zips: dict[str, Path]) -> None:
    imported = import_sb3(zips["normed"], CURSOR_ENV_ID, vecnormalize=zips["vecnormalize"])
    assert imported.algo == "ppo" and imported.timesteps == 256
    meta = read_meta(imported.data)
    assert meta["algo"] == "ppo" and meta["imported"]["kind"] == "sb3"
    norm = read_norm(imported.data)
    assert norm is not None
    with zips["vecnormalize"].open("rb") as f:
        stats = NormStats.from_vecnormalize(pickle.load(f))  # what VecNormalize.load reads
    original = LoadedModel(
        algo="ppo", model=PPO.load(zips["normed"], device="cpu"), norm=stats, meta={}
    )
    seeds = [3, 4, 5]
    assert evaluate(imported.data, CURSOR_ENV_ID, seeds) == evaluate(original, CURSOR_ENV_ID, seeds)
    plain = import_sb3(zips["plain"], CURSOR_ENV_ID)
    assert read_norm(plain.data) is None and plain.model_hash != imported.model_hash


def test_an_rl_zoo_experiment_folder_is_read_with_its_vecnormalize(
    zips: dict[str, Path], tmp_path: Path
) -> None:
    name = zoo_env_name(CURSOR_ENV_ID)
    assert name == "minsub-CursorPointing-v0"
    experiment = tmp_path / "ppo" / f"{name}_1"
    (experiment / name).mkdir(parents=True)
    (experiment / f"{name}.zip").write_bytes(zips["normed"].read_bytes())
    (experiment / name / "vecnormalize.pkl").write_bytes(zips["vecnormalize"].read_bytes())
    (experiment / name / "config.yml").write_text("!!python/object/apply:collections.OrderedDict\n")
    from_zoo = import_sb3(experiment, CURSOR_ENV_ID)
    direct = import_sb3(zips["normed"], CURSOR_ENV_ID, vecnormalize=zips["vecnormalize"])
    assert from_zoo.vecnormalize == experiment / name / "vecnormalize.pkl"
    assert from_zoo.model_hash == direct.model_hash
    with pytest.raises(DemonstratorError, match="not an rl-baselines3-zoo experiment folder"):
        import_sb3(tmp_path, CURSOR_ENV_ID)


def test_a_zip_for_another_env_is_refused_before_anything_is_unpickled(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import gymnasium as gym

    PPO("MlpPolicy", gym.make("Pendulum-v1"), n_steps=64, device="cpu").save(tmp_path / "p.zip")
    loaded = []
    monkeypatch.setattr(PPO, "load", classmethod(lambda cls, *a, **k: loaded.append(a)))
    with pytest.raises(DemonstratorError, match=r"observations have shape \(3,\).*\(4,\)"):
        import_sb3(tmp_path / "p.zip", CURSOR_ENV_ID)
    assert not loaded  # the shapes came from the zip's JSON


def test_bad_sb3_inputs_are_refused(zips: dict[str, Path], tmp_path: Path) -> None:
    with pytest.raises(DemonstratorError, match="no such file"):
        import_sb3(tmp_path / "missing.zip", CURSOR_ENV_ID)
    (tmp_path / "text.zip").write_text("not a zip")
    with pytest.raises(DemonstratorError, match="not a stable-baselines3 model zip"):
        import_sb3(tmp_path / "text.zip", CURSOR_ENV_ID)
    with pytest.raises(DemonstratorError, match="holds a ppo model, not sac"):
        import_sb3(zips["plain"], CURSOR_ENV_ID, algo="sac")
    (tmp_path / "norm.pkl").write_bytes(b"\x80\x04K\x01.")  # the pickle of the int 1
    with pytest.raises(DemonstratorError, match="holds a 'int', not a VecNormalize"):
        import_sb3(zips["plain"], CURSOR_ENV_ID, vecnormalize=tmp_path / "norm.pkl")
    with zipfile.ZipFile(zips["plain"]) as zf:
        data = json.loads(zf.read("data"))
    assert "clip_range" in data  # how a PPO zip is told apart


def test_a_learner_can_start_only_from_a_model_that_fits_it(zips: dict[str, Path]) -> None:
    normed = import_sb3(zips["normed"], CURSOR_ENV_ID, vecnormalize=zips["vecnormalize"])
    plain = import_sb3(zips["plain"], CURSOR_ENV_ID)
    sb3_default = {"policy_kwargs": {"net_arch": [64, 64]}}  # the test zips' network
    fits_learner(normed.data, env_id=CURSOR_ENV_ID, algo="ppo", hyperparams=sb3_default)
    with pytest.raises(DemonstratorError, match=r"cannot start from it.*do not fit"):
        fits_learner(normed.data, env_id=CURSOR_ENV_ID, algo="ppo", hyperparams={})  # [32, 32]
    with pytest.raises(DemonstratorError, match="normalisation differs"):
        fits_learner(plain.data, env_id=CURSOR_ENV_ID, algo="ppo", hyperparams=sb3_default)
    with pytest.raises(DemonstratorError, match="cannot start from it"):
        fits_learner(normed.data, env_id=CURSOR_ENV_ID, algo="sac", hyperparams={})
