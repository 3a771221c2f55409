"""Demonstrators brought in by the user (docs/DEMONSTRATIONS.md): a pool of every kind runs to the
end and shows where each member came from; an `sb3` one is evaluated exactly like a novice; the
others join with their own episodes; every bad input exits 2 with nothing written."""

from __future__ import annotations

import hashlib
import json
import pickle
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import tomli_w
from sqlalchemy import select, text
from stable_baselines3 import PPO
from typer.testing import CliRunner

from cli.app import app
from cli.common import STORAGE_FAILED
from cli.console import console, errors
from db.engine import make_engine, make_readonly_engine, session_scope
from db.models import Demonstrator, Episode, Job, Model
from db.values import Member
from orchestrator.config import ConfigError, ExperimentConfig
from orchestrator.decisions import plan_pool
from orchestrator.seeding import eval_seeds, report_seeds
from tests.demonstrator_inputs import (
    minari_root,
    write_actions,
    write_features,
    write_minari,
    write_sb3,
)
from tests.support import drive_inline, tiny_config
from workers.envs import CURSOR_ENV_ID
from workers.model_bytes import LoadedModel, NormStats
from workers.training import evaluate

runner = CliRunner()
KINDS = ["novice", "sb3", "actions", "minari", "features"]


@pytest.fixture(autouse=True)
def wide_console() -> None:
    console.width = 250
    errors.width = 250


@pytest.fixture(scope="module")
def inputs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """One input of each kind, recorded here (the Minari dataset under `datasets/`)."""
    folder = tmp_path_factory.mktemp("inputs")
    normed, norm = write_sb3(folder, vecnormalize=True)
    assert norm is not None
    with minari_root(folder / "datasets"):
        write_minari("minsub/cursor-demo-v0", seeds=(21, 22))
        write_minari("minsub/unseeded-v0", seeds=(None,))
    return {
        "folder": folder,
        "sb3": normed,
        "vecnormalize": norm,
        "actions": write_actions(folder / "play.json", seeds=(11, 12)),
        "features": write_features(folder / "costs.csv"),
        "datasets": folder / "datasets",
    }


def every_kind(inputs: dict[str, Path]) -> list[dict[str, Any]]:
    return [
        {
            "name": "expert",
            "kind": "sb3",
            "path": str(inputs["sb3"]),
            "vecnormalize": str(inputs["vecnormalize"]),
        },
        {"name": "player", "kind": "actions", "path": str(inputs["actions"])},
        {"name": "dataset", "kind": "minari", "path": "minsub/cursor-demo-v0"},
        {"name": "table", "kind": "features", "path": str(inputs["features"])},
    ]


def pool_config(inputs: dict[str, Path], **overrides: Any) -> ExperimentConfig:
    """The smoke preset at test budgets, R = one novice and one demonstrator of each kind."""
    pool = {"timesteps": 512, "novices": [{"name": "default"}], "demonstrators": every_kind(inputs)}
    with minari_root(inputs["datasets"]):
        return tiny_config(iterations=2, pool=pool, **overrides)


@pytest.fixture(scope="module")
def finished(inputs: dict[str, Path]) -> tuple[str, ExperimentConfig]:
    """A database holding a finished run of that pool (driven in-process, no Ray)."""
    url = f"sqlite:///{inputs['folder'] / 'minsub.db'}"
    config = pool_config(inputs)
    with minari_root(inputs["datasets"]):
        assert drive_inline(url, config, inputs["folder"] / "runs") == (1, "done")
    return url, config


def invoke(*args: str) -> tuple[int, str]:
    result = runner.invoke(app, list(args))
    return result.exit_code, result.output + (result.stderr if result.stderr_bytes else "")


def test_a_pool_of_every_kind_runs_to_the_end_and_pool_lists_them(
    finished: tuple[str, ExperimentConfig],
) -> None:
    url, _ = finished
    code, out = invoke("pool", "1", "--iteration", "-1", "--db", url)
    assert code == 0, out
    lines = [line.split() for line in out.splitlines()[1:]]  # under the header
    assert [line[2] for line in lines] == KINDS
    assert [line[3] for line in lines] == ["default", "expert", "player", "dataset", "table"]
    assert "initial pool: demonstrator 'table' (features)" in out
    code, out = invoke("status", "1", "--json", "--db", url)
    status = json.loads(out)
    assert [m["kind"] for m in status["pool"]] == KINDS
    assert [m["rank"] for m in status["pool"]] == [0, 1, 2, 3, 4]
    assert status["pool"][4]["source"].endswith("costs.csv")
    assert status["result"] is not None and status["state"] == "done"


def test_the_sources_are_stored_and_shown_by_the_reference_pool_view(
    finished: tuple[str, ExperimentConfig], inputs: dict[str, Path]
) -> None:
    url, _ = finished
    with make_readonly_engine(url).connect() as conn:
        rows = conn.execute(
            text(
                "SELECT kind, name, source, source_hash, algo FROM reference_pool "
                "WHERE run_id = 1 ORDER BY member_rank"
            )
        ).fetchall()
    assert [r.kind for r in rows] == KINDS
    sha = {k: hashlib.sha256(inputs[k].read_bytes()).hexdigest() for k in ("sb3", "features")}
    assert rows[1].source == str(inputs["sb3"]) and rows[1].source_hash == sha["sb3"]
    assert rows[4].source_hash == sha["features"] and rows[4].algo == "none"
    assert rows[3].source == "minsub/cursor-demo-v0"
    assert rows[0].source.endswith(".zip") and rows[0].name is None  # a novice: its artifact


def _episodes(url: str, model_id: int, purpose: str) -> list[Episode]:
    with session_scope(make_engine(url)) as s:
        query = (
            select(Episode)
            .where(Episode.model_id == model_id, Episode.purpose == purpose)
            .order_by(Episode.env_id, Episode.seed_index)
        )
        rows = list(s.scalars(query))
        s.expunge_all()
        return rows


def _demonstrator(url: str, name: str) -> tuple[Demonstrator, Model]:
    with session_scope(make_engine(url)) as s:
        demo = s.scalars(select(Demonstrator).where(Demonstrator.name == name)).one()
        model = s.get(Model, demo.model_id)
        assert model is not None
        s.expunge_all()
        return demo, model


def test_an_sb3_demonstrator_is_evaluated_like_a_novice_on_the_runs_seeds(
    finished: tuple[str, ExperimentConfig], inputs: dict[str, Path]
) -> None:
    url, config = finished
    demo, model = _demonstrator(url, "expert")
    assert (model.origin, model.algo, demo.rank, demo.episodes) == ("import_sb3", "ppo", 1, None)
    assert Path(model.artifact_path).parent.name == "models"  # stored like trained artifacts
    with inputs["vecnormalize"].open("rb") as f:
        stats = NormStats.from_vecnormalize(pickle.load(f))
    original = LoadedModel("ppo", PPO.load(inputs["sb3"], device="cpu"), stats, {})
    for purpose, seeds in (
        ("selection", eval_seeds(config.seed, config.eval_episodes)),
        ("report", report_seeds(config.seed, config.final_report_episodes)),
    ):
        stored = _episodes(url, model.id, purpose)
        expected = evaluate(original, CURSOR_ENV_ID, seeds)
        assert [(e.seed, e.length, e.env_return, e.outcome, e.costs) for e in stored] == [
            (e.seed, e.length, e.env_return, e.outcome, dict(e.costs)) for e in expected
        ]
    with session_scope(make_engine(url)) as s:
        job = s.scalars(select(Job).where(Job.kind == "demonstrator", Job.slot == 1)).one()
        assert job.model_id == model.id and job.spec["evaluate_only"] and job.state == "done"


def test_a_demonstrator_without_a_policy_joins_with_its_own_episodes(
    finished: tuple[str, ExperimentConfig], inputs: dict[str, Path]
) -> None:
    url, _ = finished
    document = json.loads(inputs["actions"].read_text())
    demo, model = _demonstrator(url, "player")
    assert (model.origin, model.algo, model.timesteps, demo.episodes) == ("actions", "none", 0, 2)
    assert model.artifact_path == str(inputs["actions"]) and model.job_id is None
    selection, report = _episodes(url, model.id, "selection"), _episodes(url, model.id, "report")
    assert [e.seed for e in selection] == [11, 12] == [e.seed for e in report]
    assert [e.env_return for e in selection] == [e["return"] for e in document["episodes"]]
    assert [e.costs for e in selection] == [e.costs for e in report]
    _, table = _demonstrator(url, "table")
    costs = [e.costs for e in _episodes(url, table.id, "selection")]
    assert costs[0] == {"time": 0.5, "effort": 0.3, "precision": 1.2}  # F's components only
    with session_scope(make_engine(url)) as s:
        jobs = s.scalars(select(Job.model_id).where(Job.kind == "pool_report"))
        assert sorted(j for j in jobs if j is not None) == sorted(
            m.model_id for m in _r_members(s)[:2]
        )  # only the novice and the sb3 model are evaluated on the report seeds


def _r_members(session: Any) -> list[Member]:
    from db.repository import reference_members

    return reference_members(session, 1)


def test_a_second_run_reuses_the_sb3_demonstrators_evaluation(
    finished: tuple[str, ExperimentConfig], inputs: dict[str, Path]
) -> None:
    url, config = finished
    with minari_root(inputs["datasets"]):
        run_id, state = drive_inline(url, config, inputs["folder"] / "runs")
    assert state == "done"
    with session_scope(make_engine(url)) as s:
        first, again = (
            s.scalars(
                select(Job).where(Job.run_id == r, Job.kind == "demonstrator", Job.slot == 1)
            ).one()
            for r in (1, run_id)
        )
        assert again.reused_job_id == first.id and again.model_id != first.model_id
        first_model, model = first.model_id, again.model_id
    assert model is not None and first_model is not None
    ours, theirs = _episodes(url, model, "selection"), _episodes(url, first_model, "selection")
    assert [e.costs for e in ours] == [e.costs for e in theirs] and len(ours) == 3


def test_best_pool_never_starts_from_a_demonstrator_without_a_policy(
    inputs: dict[str, Path],
) -> None:
    config = pool_config(inputs, initial_learner="best_pool", warm_start=True,
                         hyperparams={"policy_kwargs": {"net_arch": [64, 64]}})  # fmt: skip
    members = [Member(10 + rank, rank) for rank in range(5)]
    costs = {10: 3.0, 11: 2.0, 12: 0.5, 13: 0.1, 14: 0.0}  # the cost table is the best
    raw = {m: np.full((3, 3), c) + np.arange(9).reshape(3, 3) * 0.01 for m, c in costs.items()}
    plan = plan_pool(config, features=["time", "effort", "precision"], members=members, raw=raw)
    assert plan.first_iteration.parent_model_id == 11  # the sb3 demonstrator: it can act
    reasons = [j.reason for j in plan.joins]
    assert reasons[0] == "initial pool: novice 'default'"
    assert reasons[3] == "initial pool: demonstrator 'dataset' (minari)"


def test_a_pool_of_demonstrators_only_runs(inputs: dict[str, Path], db_url: str) -> None:
    pool = {
        "novices": [],
        "demonstrators": [d for d in every_kind(inputs) if d["kind"] in ("actions", "features")],
    }
    config = tiny_config(iterations=1, pool=pool, augmentation=False)
    assert config.pool_size() == 2
    run_id, state = drive_inline(db_url, config, Path("runs"))
    assert state == "done"
    code, out = invoke("pool", str(run_id), "--iteration", "-1", "--db", db_url)
    assert code == 0 and "player" in out and "table" in out


# Bad input: one clear line, exit code 2, nothing written -----------------------------------------


def _bad(inputs: dict[str, Path], tmp_path: Path, which: str) -> tuple[dict[str, Any], str]:
    """A config table with one bad demonstrator, and what the error must say."""
    novices = [{"name": "default"}]
    if which == "missing file":
        demo = {"name": "gone", "kind": "features", "path": str(tmp_path / "nope.csv")}
        return {"novices": novices, "demonstrators": [demo]}, "no such file"
    if which == "zip for another env":
        import gymnasium as gym

        PPO("MlpPolicy", gym.make("Pendulum-v1"), device="cpu").save(tmp_path / "pendulum.zip")
        demo = {"name": "other", "kind": "sb3", "path": str(tmp_path / "pendulum.zip")}
        return {"novices": novices, "demonstrators": [demo]}, "a model for another env"
    if which == "csv missing a feature":
        path = write_features(tmp_path / "c.csv", header=("episode", "time"), rows=(("a", 1),))
        demo = {"name": "t", "kind": "features", "path": str(path)}
        return {"novices": novices, "demonstrators": [demo]}, "no column 'effort'"
    if which == "csv with a non-numeric cell":
        path = write_features(tmp_path / "c.csv", rows=(("a", 1, "high", 2),))
        demo = {"name": "t", "kind": "features", "path": str(path)}
        return {"novices": novices, "demonstrators": [demo]}, "not a number: 'high'"
    if which in ("wrong action shape", "replay diverges"):
        document = json.loads(inputs["actions"].read_text())
        if which == "wrong action shape":
            document["episodes"][1]["actions"][5] = [0.1]
        else:
            document["episodes"][1]["return"] += 0.5
        path = tmp_path / "play.json"
        path.write_text(json.dumps(document))
        demo = {"name": "p", "kind": "actions", "path": str(path)}
        expected = (
            r"episode 1 \(seed 12\): action 5 has shape \(1,\)"
            if which == "wrong action shape"
            else r"episode 1 \(seed 12\): the replay diverges"
        )
        return {"novices": novices, "demonstrators": [demo]}, expected
    if which == "duplicate name":
        demo = {"name": "default", "kind": "actions", "path": str(inputs["actions"])}
        return {"novices": novices, "demonstrators": [demo]}, "duplicate pool member name"
    if which == "minari without seeds":
        data = inputs["datasets"] / "minsub" / "unseeded-v0"
        demo = {"name": "m", "kind": "minari", "path": str(data)}
        return {"novices": novices, "demonstrators": [demo]}, "has no recorded seed"
    if which == "vecnormalize for recorded play":
        demo = {"name": "p", "kind": "actions", "path": str(inputs["actions"]),
                "vecnormalize": str(inputs["vecnormalize"])}  # fmt: skip
        return {"novices": novices, "demonstrators": [demo]}, "for sb3 only"
    if which == "an empty pool":
        return {"novices": []}, "at least one novice or demonstrator"
    assert which == "best_pool from a model that does not fit", which
    demo = {"name": "e", "kind": "sb3", "path": str(inputs["sb3"]),
            "vecnormalize": str(inputs["vecnormalize"])}  # fmt: skip
    return {"novices": novices, "demonstrators": [demo], "initial": True}, "do not fit"


BAD = [
    "missing file",
    "zip for another env",
    "csv missing a feature",
    "csv with a non-numeric cell",
    "wrong action shape",
    "replay diverges",
    "duplicate name",
    "minari without seeds",
    "vecnormalize for recorded play",
    "an empty pool",
    "best_pool from a model that does not fit",
]


@pytest.mark.parametrize("which", BAD)
def test_bad_demonstrators_exit_2_with_nothing_written(
    inputs: dict[str, Path], tmp_path: Path, which: str
) -> None:
    import re

    pool, message = _bad(inputs, tmp_path, which)
    table: dict[str, Any] = {"preset": "smoke"}
    if pool.pop("initial", False):
        table |= {"initial_learner": "best_pool", "warm_start": True}
    table["pool"] = pool
    config = tmp_path / "bad.toml"
    config.write_text(tomli_w.dumps(table))
    database = tmp_path / "minsub.db"
    storage = tmp_path / "runs"
    code, out = invoke(
        "launch", "--config", str(config), "--db", f"sqlite:///{database}", "--storage",
        str(storage),
    )  # fmt: skip
    assert code == 2, out
    assert re.search(message, out), out
    assert len(set(out.strip().splitlines())) == 1 and "Traceback" not in out  # one line
    assert not database.exists() and not storage.exists()


def test_a_config_that_names_a_bad_demonstrator_is_refused_by_load_config_too(
    inputs: dict[str, Path], tmp_path: Path
) -> None:
    pool = {"novices": [], "demonstrators": [{"name": "x", "kind": "actions", "path": "no.json"}]}
    with pytest.raises(ConfigError, match=r"pool\.demonstrators\[x\]: no such file 'no.json'"):
        tiny_config(pool=pool)


def test_a_launch_whose_demonstrator_artifact_the_disk_refuses_exits_75_with_no_run(
    inputs: dict[str, Path], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    demo = {"name": "e", "kind": "sb3", "path": str(inputs["sb3"]),
            "vecnormalize": str(inputs["vecnormalize"])}  # fmt: skip
    config = tmp_path / "pool.toml"
    config.write_text(tomli_w.dumps({"preset": "smoke", "pool": {"demonstrators": [demo]}}))
    url, storage = f"sqlite:///{tmp_path / 'minsub.db'}", tmp_path / "runs"
    monkeypatch.setenv("MINSUB_FAILPOINT", "demonstrators:1:ENOSPC")
    code, out = invoke("launch", "--config", str(config), "--db", url, "--storage", str(storage))
    assert code == STORAGE_FAILED, out
    [line] = set(out.strip().splitlines())  # the runner's output holds stderr twice
    assert line.startswith("error: launch stopped: the storage is full (No space left on device: ")
    assert line.endswith("); no run was created: once there is space again, launch again")
    with make_readonly_engine(url).connect() as conn:
        assert conn.execute(text("SELECT count(*) FROM runs")).scalar_one() == 0
        assert conn.execute(text("SELECT count(*) FROM demonstrators")).scalar_one() == 0
    assert not [p for p in storage.rglob("*") if p.is_file()]  # nothing half-written
