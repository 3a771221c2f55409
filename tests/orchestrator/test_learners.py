"""A run's learner and its novices' (`algo`, `pool.algo`): the `td3` preset's TD3 candidates beside
the quick preset's PPO novices, each job trained by its own learner."""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import pytest
from sqlalchemy import select

from db.engine import make_engine, session_scope
from db.models import Job
from db.schema import upgrade
from db.states import JobKind
from orchestrator.config import ConfigError
from orchestrator.coordinator import create_run
from orchestrator.loading import build_config
from tests.orchestrator.scripted import ScriptedDispatcher
from tests.orchestrator.test_tracking import costs, report_costs
from tests.support import TINY, drive_inline, tiny_config
from workers.model_bytes import read_meta
from workers.specs import JobSpec

PPO_TINY = TINY["hyperparams"]
TD3_WITH_PPO_NOVICES = {
    "algo": "td3",
    "hyperparams": {},
    "iterations": 2,
    "pool": {**TINY["pool"], "algo": "ppo", "hyperparams": PPO_TINY},
}


def _jobs(url: str) -> list[tuple[JobKind, str, dict[str, Any], str | None]]:
    """The training jobs of the database: (kind, algo, hyperparameter overrides, training key)."""
    with session_scope(make_engine(url)) as s:
        found = [
            (j.kind, JobSpec.from_json(j.spec).train, j.training_key)
            for j in s.scalars(select(Job).order_by(Job.id))
        ]
    return [(kind, t.algo, dict(t.hyperparams), key) for kind, t, key in found if t is not None]


def test_the_td3_preset_has_the_quick_presets_novices(tmp_path: Path) -> None:
    """Its R is the quick preset's PPO novices, job key for job key (a database holding a quick run
    reuses them); its candidates are TD3 from scratch at the workers' (the zoo's) settings."""
    keys = {}
    for preset in ("quick", "td3"):
        url = f"sqlite:///{tmp_path / f'{preset}.db'}"
        engine = make_engine(url)
        upgrade(engine)
        create_run(engine, build_config(preset=preset), storage_root=tmp_path / preset)
        jobs = _jobs(url)
        assert {(kind, algo) for kind, algo, _, _ in jobs} == {(JobKind.POOL, "ppo")}
        keys[preset] = [key for *_, key in jobs]
    assert len(keys["td3"]) == 4 and keys["td3"] == keys["quick"]
    td3 = build_config(preset="td3")
    assert (td3.algo, td3.hyperparams, td3.initial_learner) == ("td3", {}, "scratch")


def test_each_job_trains_with_its_own_learner(tmp_path: Path) -> None:
    """Through the scripted dispatcher: the novices' specs name PPO and its overrides, the
    candidates' TD3 and the run's (none)."""
    url = f"sqlite:///{tmp_path / 'runs.db'}"
    dispatcher = ScriptedDispatcher(make_engine(url), costs, report=report_costs)
    config = tiny_config(**TD3_WITH_PPO_NOVICES)
    assert drive_inline(url, config, tmp_path / "runs", dispatcher) == (1, "done")
    learners = {(kind, algo, str(hp)) for kind, algo, hp, _ in _jobs(url)}
    assert learners == {
        (JobKind.POOL, "ppo", str(PPO_TINY)),
        (JobKind.CANDIDATE, "td3", "{}"),
    }


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        (
            {**TD3_WITH_PPO_NOVICES, "initial_learner": "best_pool"},
            "initial_learner = 'best_pool' continues a novice, but the novices' learner "
            "(pool.algo = 'ppo') is not the run's ('td3')",
        ),
        (
            {**TD3_WITH_PPO_NOVICES, "pool": {**TINY["pool"], "algo": "ppo"}},
            None,  # the novices' PPO takes its own defaults, not the run's TD3 overrides
        ),
        (
            {"pool": {**TINY["pool"], "hyperparams": {"n_stepz": 8}}},
            "invalid config: pool: hyperparams: unknown key(s) ['n_stepz'] for ppo",
        ),
    ],
)
def test_the_novices_learner_is_checked_before_anything_is_written(
    overrides: dict[str, object], message: str | None
) -> None:
    if message is None:
        config = tiny_config(**overrides)
        assert config.novice_learner() == ("ppo", {})
        return
    with pytest.raises(ConfigError, match=re.escape(message)):
        tiny_config(**overrides)


@pytest.mark.slow
def test_a_td3_run_with_ppo_novices_trains_and_warm_starts_td3(tmp_path: Path) -> None:
    """Real trainings in this process: PPO novices, TD3 candidates, iteration 1's continuing
    iteration 0's chosen TD3 learner (actor, critics and targets; a fresh replay buffer)."""
    url = f"sqlite:///{tmp_path / 'minsub.db'}"
    assert drive_inline(url, tiny_config(**TD3_WITH_PPO_NOVICES), tmp_path / "runs") == (1, "done")
    from db.models import Model

    with session_scope(make_engine(url)) as s:
        made = {
            (j.kind, j.iteration): read_meta(Path(m.artifact_path).read_bytes())
            for j in s.scalars(select(Job))
            for m in s.scalars(select(Model).where(Model.job_id == j.id))
        }
    assert {meta["algo"] for (kind, _), meta in made.items() if kind == JobKind.POOL} == {"ppo"}
    assert made[(JobKind.CANDIDATE, 0)]["algo"] == "td3"
    assert made[(JobKind.CANDIDATE, 1)]["algo"] == "td3"
    assert made[(JobKind.CANDIDATE, 1)]["parent_hash"] is not None
