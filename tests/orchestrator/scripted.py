"""A dispatcher that trains nothing: each job's episodes carry costs from a script.

`ScriptedDispatcher(engine, script)` answers every submitted job at once. The script is
`script(kind, iteration, slot, eval_seeds) -> one cost dict per seed`, with the job's kind,
iteration and slot read from the database (what the job *is*, never its row id). A cost dict
names components of the run's env; a component it leaves out costs 0. Every episode ends by
success halfway to the horizon, so no length padding applies (ALGORITHM.md section 1) and a
model's normalised features are exactly its scripted costs over the run's scales.

A training job's model is a unique fake (`fake_model`): an artifact in the project's format whose
only tensor is the job's id, so that the coordinator checks its hash as any artifact's before it
hands it on, and never needs to load it. A parent handed to `submit` is such a fake, so a test
can see which model a job warm-starts from (`Submission.parent_key`). An evaluation-only job (a
held-out report or a selection round, `spec.train is None`) gets `report(...)`'s costs when a
`report` script is given; else, when an `evaluations` script is, the costs that script gives on
its seeds for the training job that made the model it evaluates (its kind, iteration and slot);
else the costs of that model, repeated over its seeds.
"""

from __future__ import annotations

import io
import json
import time
import zipfile
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import torch
from sqlalchemy import Engine

from db.engine import session_scope
from db.models import Job, Model
from workers.envs import adapter_for, horizon
from workers.model_bytes import FORMAT, model_hash, read_meta
from workers.training import EpisodeRecord, JobResult, TaskOutcome

Costs = Mapping[str, float]
Script = Callable[[str, int, int, tuple[int, ...]], Sequence[Costs]]


def fake_model(key: int) -> bytes:
    """The model bytes of job `key`: `meta.json` names it, and its SB3 zip holds one tensor."""
    tensor = io.BytesIO()
    torch.save({"key": torch.tensor(key)}, tensor)
    entries = {"meta.json": json.dumps({"format": FORMAT, "scripted": key}).encode()}
    entries["sb3.zip"] = _zip({"policy.pth": tensor.getvalue()})
    return _zip(entries)


def _zip(entries: Mapping[str, bytes]) -> bytes:
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w") as zf:
        for name, data in entries.items():
            zf.writestr(name, data)
    return buffer.getvalue()


def key_of(model: object) -> int | None:
    """The job id whose fake model `model` is (None for anything else)."""
    if not isinstance(model, bytes):
        return None
    try:
        key = read_meta(model).get("scripted")
    except ValueError:  # not an artifact
        return None
    return key if isinstance(key, int) else None


@dataclass(frozen=True)
class Submission:
    """One job as the dispatcher received it."""

    key: int
    kind: str
    iteration: int
    slot: int
    spec: Any
    parent_key: int | None
    """the job whose model this one starts from (or evaluates); None without a parent"""


def episodes_of(env_id: str, seeds: Sequence[int], costs: Sequence[Costs]) -> list[EpisodeRecord]:
    """Successful episodes with `costs[i]` on `seeds[i]` (components not named cost 0)."""
    if len(costs) != len(seeds):
        raise ValueError(f"the script gave {len(costs)} cost dicts for {len(seeds)} seeds")
    components = adapter_for(env_id).components
    limit = horizon(env_id)
    records = []
    for seed, given in zip(seeds, costs, strict=True):
        unknown = set(given) - set(components)
        if unknown:
            raise ValueError(f"unknown components {sorted(unknown)} of {env_id}")
        full = {c: float(given.get(c, 0.0)) for c in components}
        records.append(
            EpisodeRecord(
                env_id=env_id,
                seed=seed,
                length=max(1, limit // 2),
                env_return=-sum(full.values()),
                costs=full,
                outcome="success",
                horizon=limit,
            )
        )
    return records


class ScriptedDispatcher:
    """The `orchestrator.jobs.Dispatcher` of a test: scripted episodes, no training, no Ray."""

    def __init__(
        self,
        engine: Engine,
        script: Script,
        *,
        report: Script | None = None,
        evaluations: Script | None = None,
        workers: int = 4,
    ) -> None:
        self.engine = engine
        self.script = script
        self.report = report
        self.evaluations = evaluations
        self.workers = workers
        self.submissions: list[Submission] = []
        self._queue: list[Submission] = []
        self._costs: dict[int, list[Costs]] = {}  # job id -> its episodes' costs on its env

    @property
    def in_flight(self) -> int:
        return len(self._queue)

    def share(self, model_id: int, data: bytes) -> bytes:
        return data

    def submit(self, key: int, spec: Any, parent: object | None) -> str:
        with session_scope(self.engine) as session:
            job = session.get(Job, key)
            if job is None:
                raise KeyError(f"job {key} is not in the database")
            what = (str(job.kind), job.iteration, job.slot)
        entry = Submission(key, *what, spec=spec, parent_key=key_of(parent))
        self.submissions.append(entry)
        self._queue.append(entry)
        return f"scripted-{key}-{len(self.submissions)}"

    def wait(self, timeout: float) -> list[TaskOutcome]:
        done, self._queue = self._queue, []
        return [self._answer(entry) for entry in done]

    def progress(self) -> dict[int, tuple[int, int, float]]:
        return {}

    def cancel_all(self) -> list[int]:
        keys = [entry.key for entry in self._queue]
        self._queue.clear()
        return keys

    def _answer(self, entry: Submission) -> TaskOutcome:
        started = time.time()
        spec = entry.spec
        train = getattr(spec, "train", None)
        env_id = getattr(spec, "env_id", "") or train.env_id
        seeds = tuple(spec.eval_seeds)
        if train is None:
            costs = list(self._report_costs(entry, seeds))
        else:
            costs = list(self.script(entry.kind, entry.iteration, entry.slot, seeds))
            self._costs[entry.key] = costs
        episodes = episodes_of(env_id, seeds, costs)
        for extra in getattr(spec, "eval_env_ids", ()):
            names = set(adapter_for(extra).components)
            episodes += episodes_of(
                extra, seeds, [{c: v for c, v in e.items() if c in names} for e in costs]
            )
        model: bytes | None = None
        digest: str | None = None
        if train is not None:
            model = fake_model(entry.key)
            digest = model_hash(model)
        result = JobResult(
            model=model,  # None for an evaluation-only job
            model_hash=digest,
            timesteps=0 if train is None else train.timesteps,
            episodes=tuple(episodes),
            train_seconds=0.0,
            eval_seconds=0.0,
        )
        return TaskOutcome(entry.key, result, None, None, "scripted", None, started, time.time())

    def _report_costs(self, entry: Submission, seeds: tuple[int, ...]) -> Sequence[Costs]:
        if self.report is not None:
            return self.report(entry.kind, entry.iteration, entry.slot, seeds)
        source = entry.parent_key
        if source is None or source not in self._costs:
            with session_scope(self.engine) as session:
                model = session.get(Model, entry.spec.parent_model_id)
                source = None if model is None else model.job_id
        if source is not None and self.evaluations is not None:
            with session_scope(self.engine) as session:
                made = session.get(Job, source)
                assert made is not None
                what = (str(made.kind), made.iteration, made.slot)
            return self.evaluations(*what, seeds)
        if source is None or source not in self._costs:
            raise KeyError(f"job {entry.key}: no scripted costs of the model it evaluates")
        own = self._costs[source]
        return [own[i % len(own)] for i in range(len(seeds))]
