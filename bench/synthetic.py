"""A synthetic job stream, for benchmarks of orchestration cost only: never a training.

`synthetic_job` stands in for `workers.training.run_job` in `RayDispatcher(job=synthetic_job)`:
it sleeps for the job's time and returns a plausible result: a real model artifact (a template
trained for one short rollout, 146 KB like a trained quick-preset model, made unique per job by
one key of its metadata, with its content hash) and one BipedalWalker episode per evaluation
seed with the env's cost components. Everything else is the real path: the coordinator, its
`JobRunner`, the Ray dispatcher and its task wrapper (`execute_job`), the progress board,
writing the artifact, storing the job, model and episodes, the features and the MinSub update.
So what it measures is what orchestration costs per result; it says nothing about training.

A training sleeps `timesteps / STEPS_PER_SECOND` seconds (so a config's `candidate_timesteps`
sets the task time) and reports progress every `PROGRESS_SECONDS`; an evaluation-only job (a
held-out report) takes no time. The tasks import no torch: they stay light
(`workers.outcome`), so that 64 of them fit beside each other on a small machine. The template
and what its variants' content hash is made of are written by `make_template` in the driver
(which has the training stack) to the folder `$MINSUB_SYNTHETIC_TEMPLATE`, which Ray's
workers inherit; `make_template` checks the variants against `workers.model_bytes.model_hash`.
"""

from __future__ import annotations

import functools
import hashlib
import io
import os
import time
import zipfile
from collections.abc import Callable
from pathlib import Path
from unittest import mock

import numpy as np

from workers.envs import horizon
from workers.outcome import JobResult
from workers.rollout import EpisodeRecord
from workers.specs import JobSpec

STEPS_PER_SECOND = 1000
"""Synthetic training speed: about a PPO training's on one core of the development VM."""
PROGRESS_SECONDS = 2.0
"""Between two progress reports: a training here reports every 2,048 steps, about 2 s."""
ENV_ID = "BipedalWalker-v3"
TEMPLATE_ENV = "MINSUB_SYNTHETIC_TEMPLATE"
TEMPLATE_HYPERPARAMS = {"n_envs": 1, "n_steps": 64, "batch_size": 64, "n_epochs": 1}
"""One PPO update: parameters and optimiser state as dense as a trained model's."""
MARK = b"synthetic_result"
"""The metadata key that makes each job's artifact its own."""
_META = "meta.json"  # workers.model_bytes' entry (make_template checks the variants it makes)
_PROBE = 123_456_789


def synthetic_job(
    spec: JobSpec, *, progress: Callable[[int, int], None] | None = None
) -> JobResult:
    """Sleep for the job's time; return a unique real artifact and plausible episodes."""
    started = time.perf_counter()
    if spec.train is not None:
        total = spec.train.timesteps
        deadline = started + total / STEPS_PER_SECOND
        while (left := deadline - time.perf_counter()) > 0:
            time.sleep(min(left, PROGRESS_SECONDS))
            if progress is not None:
                done = total - max(0.0, deadline - time.perf_counter()) * STEPS_PER_SECOND
                progress(int(done), total)
    trained = time.perf_counter() - started
    identity = spec.train.seed if spec.train is not None else spec.parent_model_id or 0
    episodes = tuple(
        episode(env_id, seed, identity)
        for env_id in (spec.env_id, *spec.eval_env_ids)
        for seed in spec.eval_seeds
    )
    if spec.train is None:
        return JobResult(None, None, 0, episodes, 0.0, time.perf_counter() - started - trained)
    model, digest = artifact(spec.train.seed)
    return JobResult(
        model,
        digest,
        spec.train.timesteps,
        episodes,
        trained,
        time.perf_counter() - started - trained,
    )


def episode(env_id: str, seed: int, model: int) -> EpisodeRecord:
    """One BipedalWalker-like episode of a model of skill drawn from `model`, on `seed`: costs
    in the ranges a quick-preset run stores (progress -360 to 0, posture 0 to 18, torque 2 to
    110, fall 0 or 100; about a third of the episodes reach the end)."""
    skill = np.random.default_rng([model]).uniform(0.1, 0.9)
    rng = np.random.default_rng([model, seed])
    limit = horizon(env_id)
    success = bool(rng.random() < skill)
    if success:
        length = int(rng.integers(900, limit))
        progress = -rng.normal(320.0, 20.0)
    else:
        length = int(rng.integers(50, limit))
        progress = -300.0 * length / limit * rng.uniform(0.2, 1.0)
    costs = {
        "progress": float(progress),
        "posture": float(abs(rng.normal(4.0, 3.0))),
        "torque": float(0.07 * length * rng.uniform(0.5, 1.5)),
        "fall": 0.0 if success else 100.0,
    }
    return EpisodeRecord(
        env_id=env_id,
        seed=seed,
        length=length,
        env_return=-sum(costs.values()),
        costs=costs,
        outcome="success" if success else "failure",
        horizon=limit,
    )


def artifact(n: int) -> tuple[bytes, str]:
    """The template with `MARK = n` in its metadata, and its content hash."""
    entries, head, tail = _template()
    marked = b'"%s":%d' % (MARK, n)
    entries = {**entries, _META: entries[_META][:-1] + b"," + marked + b"}"}
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as zf:
        for name, data in entries.items():
            zf.writestr(name, data)
    return buf.getvalue(), hashlib.sha256(head + marked + tail).hexdigest()


@functools.cache
def _template() -> tuple[dict[str, bytes], bytes, bytes]:
    folder = Path(os.environ[TEMPLATE_ENV])
    with zipfile.ZipFile(folder / "template.zip") as zf:
        entries = {name: zf.read(name) for name in zf.namelist()}
    return entries, (folder / "head").read_bytes(), (folder / "tail").read_bytes()


def make_template(folder: Path) -> None:
    """Driver side: train the template, write it and the bytes that `model_hash` hashes around
    its `MARK` (recorded from `model_hash` itself), set `$MINSUB_SYNTHETIC_TEMPLATE` (before
    Ray starts, so that its workers inherit it), and check two variants' hashes."""
    from workers import model_bytes
    from workers.specs import TrainSpec
    from workers.training import train

    template = train(TrainSpec(ENV_ID, {}, 0, 64, hyperparams=TEMPLATE_HYPERPARAMS)).model
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "template.zip").write_bytes(template)
    os.environ[TEMPLATE_ENV] = str(folder)
    (folder / "head").write_bytes(b"")
    (folder / "tail").write_bytes(b"")
    probe, _ = artifact(_PROBE)
    hashed: list[bytes] = []
    canonical = model_bytes._canonical

    def record(obj: object) -> bytes:
        hashed.append(canonical(obj))
        return hashed[-1]

    with mock.patch.object(model_bytes, "_canonical", record):
        digest = model_bytes.model_hash(probe)
    if hashlib.sha256(hashed[-1]).hexdigest() != digest:
        raise RuntimeError("model_hash no longer hashes its canonical content last")
    head, tail = hashed[-1].split(b'"%s":%d' % (MARK, _PROBE))
    (folder / "head").write_bytes(head)
    (folder / "tail").write_bytes(tail)
    _template.cache_clear()
    for n in (1, 2):
        data, digest = artifact(n)
        if model_bytes.model_hash(data) != digest:
            raise RuntimeError("a synthetic artifact's hash differs from model_hash's")
