"""The learners (`workers.learners`): one list for the config and the workers, what sets the
off-policy ones apart, and sb3-contrib's TQC plugged in as SB3's own are."""

from __future__ import annotations

from pathlib import Path
from typing import get_args

import pytest

from orchestrator.config import Algo
from workers.demonstrators import import_sb3
from workers.envs import CURSOR_ENV_ID
from workers.hyperparams import check_overrides
from workers.learners import LEARNERS, Learner
from workers.model_bytes import load_model
from workers.specs import TrainSpec
from workers.training import evaluate, train


def test_the_config_names_every_learner_and_no_other() -> None:
    assert get_args(Algo) == tuple(learner.name for learner in LEARNERS)


@pytest.mark.parametrize("learner", LEARNERS, ids=lambda learner: learner.name)
def test_action_noise_is_for_the_off_policy_learners(learner: Learner) -> None:
    noise = {"noise_type": "normal", "noise_std": 0.2}
    if learner.off_policy:
        assert check_overrides(learner.name, CURSOR_ENV_ID, noise) == noise
    else:
        with pytest.raises(ValueError, match=r"unknown key\(s\) \['noise_std', 'noise_type'\]"):
            check_overrides(learner.name, CURSOR_ENV_ID, noise)


@pytest.mark.slow  # a real TQC training
def test_a_tqc_zip_is_a_tqc_demonstrator(tmp_path: Path) -> None:
    """Saved by plain sb3-contrib, imported as a demonstrator: its algorithm is read off the zip,
    and it evaluates as the trained artifact does."""
    spec = TrainSpec(
        env_id=CURSOR_ENV_ID,
        weights={},
        seed=5,
        timesteps=200,
        algo="tqc",
        hyperparams={"learning_starts": 100},
    )
    out = train(spec)
    zip_path = tmp_path / "tqc.zip"
    load_model(out.model).model.save(zip_path)
    imported = import_sb3(zip_path, CURSOR_ENV_ID)
    assert imported.algo == "tqc"
    seeds = [3, 4]
    imported_episodes = evaluate(imported.data, CURSOR_ENV_ID, seeds)
    assert imported_episodes == evaluate(out.model, CURSOR_ENV_ID, seeds)
