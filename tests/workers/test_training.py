"""train / evaluate / run_job on the small test env (tiny budgets: the module runs in seconds)."""

from __future__ import annotations

import math
import os
import pickle
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch

from tests.extra_env import WIDE_CURSOR, register_wide_cursor
from workers.envs import adapter_for
from workers.learners import BY_NAME, OFF_POLICY
from workers.model_bytes import load_model, read_meta
from workers.training import (
    EpisodeRecord,
    JobResult,
    JobSpec,
    TrainOutput,
    TrainSpec,
    build_model,
    evaluate,
    run_job,
    train,
)

CURSOR = "minsub/CursorPointing-v0"
WIDE = WIDE_CURSOR  # an extra evaluation env with the same spaces
SEEDS = (11, 12, 13)
# PPO on the cursor env: 2 envs x 128 steps = 256 timesteps per rollout.

register_wide_cursor()


def _spec(**kw: Any) -> TrainSpec:
    args: dict[str, Any] = {"env_id": CURSOR, "weights": {}, "seed": 0, "timesteps": 512}
    args.update(kw)
    return TrainSpec(**args)


@pytest.fixture(scope="module")
def parent() -> TrainOutput:
    return train(_spec(weights={"effort": 2.0}))


def _policy_state(data: bytes) -> dict[str, torch.Tensor]:
    return load_model(data).model.policy.state_dict()


def _same_params(a: dict[str, torch.Tensor], b: dict[str, torch.Tensor]) -> bool:
    return a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


def _vector(episodes: list[EpisodeRecord]) -> list[tuple[Any, ...]]:
    return [
        (e.seed, e.length, e.env_return, tuple(sorted(e.costs.items())), e.outcome)
        for e in episodes
    ]


def test_same_spec_twice_gives_same_model_and_evaluation(parent: TrainOutput) -> None:
    again = train(_spec(weights={"effort": 2.0}))
    assert again.model_hash == parent.model_hash
    # In one process the bytes are equal too; across processes only the hash is (below).
    assert again.model == parent.model
    assert _vector(evaluate(parent.model, CURSOR, SEEDS)) == _vector(
        evaluate(again.model, CURSOR, SEEDS)
    )


@pytest.mark.slow  # a training in a subprocess
def test_same_hash_in_another_process(parent: TrainOutput) -> None:
    # A Ray worker is another process, with another PYTHONHASHSEED: the pickled part of the SB3
    # zip may differ there, the content hash must not.
    code = (
        "from workers.training import TrainSpec, train;"
        f"print(train(TrainSpec({CURSOR!r}, {{'effort': 2.0}}, 0, 512)).model_hash)"
    )
    env = {**os.environ, "PYTHONHASHSEED": "12345"}
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True, env=env
    )
    assert out.stdout.strip().splitlines()[-1] == parent.model_hash


def test_different_seed_or_weights_give_different_models(parent: TrainOutput) -> None:
    assert train(_spec(weights={"effort": 2.0}, seed=1)).model_hash != parent.model_hash
    assert train(_spec(weights={"effort": 1.0})).model_hash != parent.model_hash


def test_evaluate_records_every_component(parent: TrainOutput) -> None:
    episodes = evaluate(parent.model, CURSOR, SEEDS)
    comps = adapter_for(CURSOR).components
    assert [e.seed for e in episodes] == list(SEEDS)
    for e in episodes:
        assert e.env_id == CURSOR
        assert set(e.costs) == set(comps)
        assert math.isclose(sum(e.costs.values()), -e.env_return, abs_tol=1e-6)
        assert e.outcome in {"success", "failure", "time_limit"}
        assert e.horizon == 100
        assert 1 <= e.length <= e.horizon
        assert (e.outcome == "time_limit") == (e.length == e.horizon)


def test_warm_start_begins_at_the_parents_parameters(parent: TrainOutput) -> None:
    built = build_model(_spec(parent=parent.model, seed=7))
    assert _same_params(built.model.policy.state_dict(), _policy_state(parent.model))
    stats = load_model(parent.model).norm
    assert stats is not None and built.vecnorm is not None
    assert np.array_equal(built.vecnorm.obs_rms.mean, stats.obs_mean)
    assert np.array_equal(built.vecnorm.obs_rms.var, stats.obs_var)
    assert built.vecnorm.ret_rms.var == stats.ret_var
    assert built.start_timesteps == 0
    built.venv.close()


def test_warm_started_children_use_their_own_seed(parent: TrainOutput) -> None:
    a = train(_spec(parent=parent.model, seed=1, timesteps=256))
    b = train(_spec(parent=parent.model, seed=2, timesteps=256))
    a_again = train(_spec(parent=parent.model, seed=1, timesteps=256))
    assert a.model_hash == a_again.model_hash
    assert a.model_hash != b.model_hash
    assert not _same_params(_policy_state(a.model), _policy_state(b.model))
    assert not _same_params(_policy_state(a.model), _policy_state(parent.model))
    meta = read_meta(a.model)
    assert meta["seed"] == 1 and meta["parent_hash"] == parent.model_hash
    assert meta["timesteps"] == 256  # a warm start counts its own timesteps


def test_warm_start_rejects_another_network(parent: TrainOutput) -> None:
    spec = _spec(parent=parent.model, hyperparams={"policy_kwargs": {"net_arch": [8]}})
    with pytest.raises(ValueError, match="parent"):
        train(spec)


@pytest.mark.slow  # real off-policy trainings
@pytest.mark.parametrize("algo", OFF_POLICY)
def test_off_policy_algorithms_end_to_end(algo: str) -> None:
    spec = _spec(algo=algo, timesteps=300, hyperparams={"learning_starts": 100})
    out = train(spec)
    assert out.timesteps == 300
    assert read_meta(out.model)["algo"] == algo
    episodes = evaluate(out.model, CURSOR, SEEDS[:2])
    assert len(episodes) == 2
    assert train(spec).model_hash == out.model_hash
    child = train(
        _spec(
            algo=algo, timesteps=150, seed=3, parent=out.model, hyperparams={"learning_starts": 100}
        )
    )
    assert child.model_hash != out.model_hash


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"weights": {"effort": float("nan")}}, "weights"),
        ({"weights": {"effort": float("inf")}}, "weights"),
        ({"weights": {"nope": 1.0}}, "weights"),
        ({"weights": {"effort": "2"}}, "weights"),
        ({"timesteps": 0}, "timesteps"),
        ({"timesteps": -5}, "timesteps"),
        ({"timesteps": 1.5}, "timesteps"),
        ({"algo": "dqn"}, "algo"),
        ({"env_id": "NoSuchEnv-v0"}, "env_id"),
        ({"seed": -1}, "seed"),
        ({"hyperparams": {"n_stepz": 8}}, "hyperparams"),
        ({"hyperparams": {"learning_rate": float("nan")}}, "hyperparams"),
        ({"hyperparams": {"learning_rate": "cos_1e-3"}}, "hyperparams"),
        ({"hyperparams": {"n_envs": 0}}, "hyperparams"),
        ({"checkpoint_every": 100}, "checkpoint_dir"),
        ({"parent": b"not a model"}, "parent"),
    ],
)
def test_bad_specs_fail_before_training(
    kwargs: dict[str, Any], field: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    import workers.training as training

    def boom(*_: Any, **__: Any) -> None:
        raise AssertionError("training started")

    monkeypatch.setattr(training, "build_model", boom)
    with pytest.raises(ValueError, match=field):
        training.train(_spec(**kwargs))


def test_parent_of_another_algorithm_is_refused(parent: TrainOutput) -> None:
    with pytest.raises(ValueError, match="parent"):
        _spec(algo="sac", parent=parent.model)


def test_progress_is_reported_up_to_the_total() -> None:
    calls: list[tuple[int, int]] = []
    train(_spec(timesteps=2304), progress=lambda done, total: calls.append((done, total)))
    assert calls[0] == (0, 2304)
    assert calls[-1] == (2304, 2304)
    assert all(total == 2304 for _, total in calls)
    assert [d for d, _ in calls] == sorted(d for d, _ in calls)
    assert len(calls) >= 3  # start, every 2048, end


def test_checkpoints_resume_from_the_latest(tmp_path: Path) -> None:
    spec = _spec(timesteps=1024, checkpoint_dir=str(tmp_path), checkpoint_every=256)
    full = train(spec)
    kept = sorted(tmp_path.glob("*.minsub"))
    assert [int(p.stem.rsplit("-", 1)[1]) for p in kept] == [768, 1024]  # the 2 latest
    kept[-1].unlink()  # as if the task died after the checkpoint at 768
    built = build_model(spec)
    assert built.start_timesteps == 768
    assert _same_params(built.model.policy.state_dict(), _policy_state(kept[0].read_bytes()))
    built.venv.close()
    calls: list[int] = []
    resumed = train(spec, progress=lambda done, _total: calls.append(done))
    assert calls[0] == 768 and calls[-1] == 1024
    assert resumed.resumed_from == 768 and resumed.timesteps == 1024
    assert full.resumed_from == 0
    # a checkpoint of another spec in the same folder is not picked up
    assert (
        build_model(_spec(timesteps=1024, seed=5, checkpoint_dir=str(tmp_path))).checkpoint is None
    )


def test_run_job_evaluates_the_extra_envs(parent: TrainOutput) -> None:
    job = JobSpec(train=_spec(timesteps=256), eval_seeds=SEEDS, eval_env_ids=(WIDE,))
    result = run_job(job)
    assert [e.env_id for e in result.episodes] == [CURSOR] * 3 + [WIDE] * 3
    assert [e.horizon for e in result.episodes] == [100] * 3 + [60] * 3
    assert result.timesteps == 256 and result.resumed_from == 0
    back = pickle.loads(pickle.dumps(result))
    assert isinstance(back, JobResult) and back == result
    assert pickle.loads(pickle.dumps(job)) == job


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"eval_seeds": ()}, "eval_seeds"),
        ({"eval_seeds": (1, -2)}, "eval_seeds"),
        ({"eval_env_ids": ("NoSuchEnv-v0",)}, "eval_env_ids"),
        ({"eval_env_ids": (CURSOR,)}, "eval_env_ids"),
    ],
)
def test_bad_job_specs(kwargs: dict[str, Any], field: str) -> None:
    args: dict[str, Any] = {"train": _spec(), "eval_seeds": SEEDS}
    args.update(kwargs)
    with pytest.raises(ValueError, match=field):
        JobSpec(**args)


@pytest.mark.parametrize("algo", list(BY_NAME))
def test_torch_threads_are_pinned_then_restored(algo: str) -> None:
    """One torch thread per training, whichever the learner (one Ray task = one CPU; two threads
    made SAC ten times slower on a busy machine), and the caller's count back afterwards."""
    outside = torch.get_num_threads()
    torch.set_num_threads(2)  # the caller's, not one already
    try:
        seen: list[int] = []
        spec = _spec(timesteps=256, algo=algo)
        train(spec, progress=lambda *_: seen.append(torch.get_num_threads()))
        assert seen and set(seen) == {1}
        assert torch.get_num_threads() == 2
    finally:
        torch.set_num_threads(outside)


def test_tensorboard_logs(tmp_path: Path) -> None:
    pytest.importorskip("tensorboard")
    train(_spec(timesteps=256, tensorboard_dir=str(tmp_path)))
    assert list(tmp_path.rglob("events.out.tfevents.*"))


@pytest.mark.parametrize("algo", ["ppo", "td3"])
def test_a_training_without_logs_writes_nothing_to_the_temp_dir(
    algo: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """SB3's default logger makes an empty `SB3-<time>` folder in the temp dir at every
    `learn`: a campaign of thousands of trainings left thousands of them."""
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    out = train(_spec(timesteps=256, algo=algo))
    assert out.timesteps == 256
    # (torch's first optimiser step may make its own cache folder there once: not per training)
    assert list(tmp_path.glob("SB3-*")) == []


def test_spec_is_plain_data() -> None:
    spec = _spec(weights={"effort": 2}, hyperparams={"n_steps": 64})
    assert spec.weights == {"effort": 2.0}
    assert pickle.loads(pickle.dumps(spec)) == spec
    assert "parent" not in repr(spec)


@pytest.mark.slow
def test_bipedal_walker_smoke() -> None:
    job = JobSpec(
        train=TrainSpec(
            "BipedalWalker-v3",
            {"torque": 2.0},
            seed=0,
            timesteps=512,
            hyperparams={"n_envs": 2, "n_steps": 256},
        ),
        eval_seeds=(0,),
        eval_env_ids=("BipedalWalkerHardcore-v3",),
    )
    result = run_job(job)
    assert result.timesteps == 512
    assert [e.env_id for e in result.episodes] == ["BipedalWalker-v3", "BipedalWalkerHardcore-v3"]
    for e in result.episodes:
        assert set(e.costs) == {"progress", "posture", "torque", "fall"}
        assert math.isclose(sum(e.costs.values()), -e.env_return, abs_tol=1e-6)
        assert e.horizon in (1600, 2000)


@pytest.mark.slow
def test_a_bipedal_episode_does_not_depend_on_the_episodes_before_it() -> None:
    """BipedalWalker keeps its Box2D world across `reset(seed)`: each episode gets its own env."""
    spec = TrainSpec(
        "BipedalWalker-v3", {}, seed=0, timesteps=512, hyperparams={"n_envs": 2, "n_steps": 256}
    )
    model = train(spec).model
    with_others = evaluate(model, "BipedalWalker-v3", (18, 19, 20, 20))
    alone = [evaluate(model, "BipedalWalker-v3", (s,))[0] for s in (18, 19, 20)]
    assert _vector(with_others) == _vector([*alone, alone[2]])
