"""Behaviour cloning of a run's R (`minsub-orch clone`, `workers.cloning`): the clone acts like
the demonstrations it was fitted to, is the same file every time, and is a valid `sb3`
demonstrator of a run config (a run with it: tests/test_second_campaign.py)."""

from __future__ import annotations

import hashlib
import pickle
from pathlib import Path

import numpy as np
import pytest

import workers  # noqa: F401  # the numeric path before torch
from db.engine import make_engine
from orchestrator.loading import build_config
from orchestrator.seeding import eval_seeds
from orchestrator.standalone import clone_reference
from tests.support import drive_inline, tiny_config


@pytest.fixture(scope="module")
def finished(tmp_path_factory: pytest.TempPathFactory) -> tuple[str, Path]:
    folder = tmp_path_factory.mktemp("cloning")
    url = f"sqlite:///{folder / 'runs.db'}"
    _, state = drive_inline(url, tiny_config(iterations=1), folder / "storage")
    assert state == "done"
    return url, folder


def test_the_clone_acts_like_the_demonstrations_it_was_fitted_to(
    finished: tuple[str, Path],
) -> None:
    from stable_baselines3 import PPO

    from db.engine import session_scope
    from db.repository import get_model, reference_members
    from orchestrator.artifacts import read_artifact
    from workers.cloning import demonstrations
    from workers.model_bytes import NormStats, load_model

    url, folder = finished
    engine = make_engine(url)
    done, pairs, members = clone_reference(engine, 1, folder / "clone", episodes=3)
    config = tiny_config(iterations=1)
    assert [p.name for p in done.files] == ["model.zip", "vecnormalize.pkl", "meta.json"]
    assert len(members) == len(config.pool.novices)
    with session_scope(engine) as session:
        stored = [get_model(session, m.model_id) for m in reference_members(session, 1)]
        models = [load_model(read_artifact(Path(m.artifact_path), m.artifact_hash)) for m in stored]
    observations, actions = demonstrations(models, config.env_id, eval_seeds(config.seed, 3))
    assert len(observations) == pairs
    # Loaded with plain SB3, as a user (or an `sb3` demonstrator) loads it.
    clone = PPO.load(done.model, device="cpu")
    assert done.vecnormalize is not None  # the smoke preset's PPO normalises observations
    with done.vecnormalize.open("rb") as f:
        norm = NormStats.from_vecnormalize(pickle.load(f))
    assert np.allclose(norm.obs_mean, observations.mean(axis=0))
    acted, _ = clone.predict(norm.normalize_obs(observations), deterministic=True)
    # Closer to the demonstrators' actions than their own spread around their mean.
    assert np.mean((acted - actions) ** 2) < 0.5 * np.mean((actions - actions.mean(axis=0)) ** 2)


def test_cloning_again_writes_the_same_files(finished: tuple[str, Path]) -> None:
    url, folder = finished
    engine = make_engine(url)
    digests = []
    for name in ("a", "b"):
        done, _, _ = clone_reference(engine, 1, folder / name, episodes=2)
        digests.append(hashlib.sha256(done.model.read_bytes()).hexdigest())
    assert digests[0] == digests[1]


def test_the_clone_is_a_valid_sb3_demonstrator_of_a_run_config(finished: tuple[str, Path]) -> None:
    url, folder = finished
    done, _, _ = clone_reference(make_engine(url), 1, folder / "joins", episodes=2)
    base = tiny_config(iterations=1)
    demonstrator = {
        "name": "clone",
        "kind": "sb3",
        "path": str(done.model),
        "vecnormalize": str(done.vecnormalize),
    }
    config = build_config(
        preset="smoke",
        overrides={**base.model_dump(mode="json"), "pool": {"demonstrators": [demonstrator]}},
    )
    assert [d.name for d in config.pool.demonstrators] == ["clone"]
    assert len(config.pool.policy_ranks()) == len(base.pool.novices) + 1
