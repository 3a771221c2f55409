"""The coordinator: one state machine per run, driven by what the database holds.

    created/pool_init --(all novices done)--> running --(T iterations or gamma = 1)--> done
                       \\-- a stage cannot proceed --> failed (resumable once the cause is fixed)

Every transition is one transaction (`session_scope`), and every decision is a pure function of
stored rows (ALGORITHM.md section 8), so a coordinator killed at any moment and started again
ends in the state an uninterrupted one reaches: done jobs are never run again, pending and
running ones are submitted again, and a stage whose jobs are all settled is applied then.
Only this module (through `db.repository`) writes the database.
"""

from __future__ import annotations

import functools
import hashlib
import json
import logging
import math
import time
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np
from sqlalchemy import Engine
from sqlalchemy.orm import Session

from db import repository as repo
from db.engine import session_scope
from db.models import Iteration, Job, Model, Run, utcnow
from minsub_core import (
    IterationUpdate,
    MinSubParams,
    choose_learner,
    demonstrator_to_remove,
    feature_scales,
    interquartile_mean,
    is_better,
    minsub_update,
)
from orchestrator.artifacts import read_artifact, run_folder, write_artifact
from orchestrator.config import ExperimentConfig, resolved_features
from orchestrator.failpoints import failpoint
from orchestrator.features import FeatureSpace, demonstration_matrix
from orchestrator.progress import IterationSummary, NullReporter, Reporter
from orchestrator.seeding import derive_seed, eval_seeds
from workers import hyperparams as hp_mod
from workers.envs import adapter_for
from workers.training import EpisodeRecord, JobResult, JobSpec, TrainSpec

log = logging.getLogger("minsub_orch")

POOL, CANDIDATE = "pool_init", "candidate"
ACTIVE_STATES = ("created", "pool_init", "running")


class Dispatcher(Protocol):
    """What the coordinator needs from an executor (`orchestrator.dispatcher.RayDispatcher`)."""

    workers: int

    @property
    def in_flight(self) -> int: ...

    def share(self, model_id: int, data: bytes) -> Any: ...

    def submit(self, key: int, spec: JobSpec, parent: Any) -> str: ...

    def wait(self, timeout: float) -> list[Any]: ...

    def progress(self) -> dict[int, tuple[int, int, float]]: ...

    def cancel_all(self) -> Any: ...


class RunFailedError(RuntimeError):
    pass


# Creating a run ----------------------------------------------------------------------------------


def train_weights(config: ExperimentConfig, w: dict[str, float]) -> dict[str, float]:
    """The reward weights of ALGORITHM.md section 2: w_k on F, u_k (default 1) elsewhere."""
    components = adapter_for(config.env_id).components
    return {
        c: float(w[c]) if c in w else float(config.fixed_weights.get(c, 1.0)) for c in components
    }


def job_spec_dict(
    config: ExperimentConfig,
    *,
    weights: dict[str, float],
    seed: int,
    timesteps: int,
    parent_model_id: int | None,
) -> dict[str, Any]:
    """What a job is, as stored JSON (the parent by model id; its bytes travel at dispatch)."""
    return {
        "env_id": config.env_id,
        "algo": config.algo,
        "weights": weights,
        "seed": seed,
        "timesteps": timesteps,
        "hyperparams": dict(config.hyperparams),
        "parent_model_id": parent_model_id,
        "eval_seeds": list(eval_seeds(config.seed, config.eval_episodes)),
        "eval_env_ids": list(config.extra_eval_envs),
        "checkpoint_every": config.checkpoint_every,
    }


def training_key(spec: dict[str, Any], parent_hash: str | None) -> str:
    """sha256 of what a job's training and evaluation yield: its stored spec with the parent
    named by artifact hash instead of this database's row id, the *effective* hyperparameters
    (so that changed defaults never match), and the versions of the libraries that train (so
    that an upgrade trains again). Checkpointing changes where a training saves, not what it is:
    `checkpoint_every` is left out."""
    what = {k: v for k, v in spec.items() if k not in ("parent_model_id", "checkpoint_every")}
    what["hyperparams"] = hp_mod.resolve(spec["algo"], spec["env_id"], spec["hyperparams"])
    what["parent_hash"] = parent_hash
    what["versions"] = {k: v for k, v in library_versions().items() if k != "ray"}
    return hashlib.sha256(json.dumps(what, sort_keys=True).encode()).hexdigest()


def episode_rows(
    model_id: int, episodes: Sequence[EpisodeRecord], seeds: Sequence[int]
) -> list[dict[str, Any]]:
    """Episode rows of a model; `seed_index` is the seed's position in the run's common seeds."""
    index = {seed: i for i, seed in enumerate(seeds)}
    return [
        {
            "model_id": model_id,
            "env_id": e.env_id,
            "seed": e.seed,
            "seed_index": index.get(e.seed, -1),
            "length": e.length,
            "horizon": e.horizon,
            "env_return": e.env_return,
            "outcome": e.outcome,
            "costs": dict(e.costs),
        }
        for e in episodes
    ]


@functools.cache
def library_versions() -> dict[str, str]:
    """The versions of the libraries this process runs (read once: every job's key uses them)."""
    from importlib.metadata import PackageNotFoundError, version

    found = {}
    for name in ("minsub-orch", "torch", "stable-baselines3", "gymnasium", "ray", "numpy"):
        try:
            found[name] = version(name)
        except PackageNotFoundError:
            found[name] = "not installed"
    return found


def create_run(engine: Engine, config: ExperimentConfig) -> int:
    """Write the run row and its pool-initialisation jobs, in one transaction."""
    features = resolved_features(config)
    with session_scope(engine) as session:
        run = Run(
            name=config.name,
            state="created",
            config=config.model_dump(mode="json"),
            seed=config.seed,
            env_id=config.env_id,
            features=features,
            versions=dict(library_versions()),
        )
        session.add(run)
        session.flush()
        for slot, novice in enumerate(config.pool.novices):
            seed = derive_seed(config.seed, "pool", slot)
            spec = job_spec_dict(
                config,
                weights=train_weights(config, {}) | novice.weights,
                seed=seed,
                timesteps=novice.timesteps or config.pool.timesteps,
                parent_model_id=None,
            )
            session.add(
                Job(
                    run_id=run.id,
                    kind=POOL,
                    iteration=-1,
                    slot=slot,
                    seed=seed,
                    spec=spec,
                    training_key=training_key(spec, None),
                )
            )
        return run.id


def _label(job: Job) -> str:
    return f"novice {job.slot}" if job.kind == POOL else f"t={job.iteration} seed #{job.slot}"


# Driving a run -----------------------------------------------------------------------------------


@dataclass(frozen=True)
class Stage:
    kind: str  # POOL or CANDIDATE
    iteration: int
    job_ids: tuple[int, ...]  # jobs not yet settled, in slot order


class Coordinator:
    """Drives one run to the end (or to failure), resuming from whatever the database holds."""

    def __init__(
        self,
        engine: Engine,
        run_id: int,
        *,
        storage_root: Path,
        dispatcher: Dispatcher,
        reporter: Reporter | None = None,
        heartbeat_every: float = 10.0,
        poll_interval: float = 0.5,
    ) -> None:
        self.engine = engine
        self.run_id = run_id
        self.storage = run_folder(storage_root, run_id)
        self.dispatcher = dispatcher
        self.reporter: Reporter = reporter or NullReporter()
        self.heartbeat_every = heartbeat_every
        self.poll_interval = poll_interval
        self.owner = repo.lock_owner()
        with session_scope(engine) as session:
            run = repo.get_run(session, run_id)
            self.config = ExperimentConfig.model_validate(run.config)
            adapter = adapter_for(run.env_id)
            self.space = FeatureSpace(
                components=adapter.components,
                features=tuple(run.features),
                rate_components=adapter.rate_components,
                pad=self.config.pad,
                scales=tuple(run.scales) if run.scales else None,
            )
        self.params = MinSubParams(
            lam=self.config.minsub.lam,
            alpha_min=self.config.minsub.alpha_min,
            alpha_max=self.config.minsub.alpha_max,
            eta0=self.config.minsub.eta0,
            sv_cap=self.config.minsub.sv_cap,
            alpha_update=self.config.minsub.alpha_update,
            dominance_tol=self.config.minsub.dominance_tol,
        )
        self._features_cache: dict[int, np.ndarray] = {}
        self._last_heartbeat = 0.0
        self._log_handler: logging.Handler | None = None

    # The loop ------------------------------------------------------------------------------------

    def drive(self) -> str:
        """Run to the end; returns the final run state (`done` or `failed`)."""
        with session_scope(self.engine) as session:
            repo.acquire_lock(session, self.run_id, self.owner)
        self._open_log()
        try:
            with session_scope(self.engine) as session:
                self._prepare(session)
            while (stage := self._next_stage()) is not None:
                if stage.job_ids:
                    self._run_jobs(stage)
                with session_scope(self.engine) as session:
                    if stage.kind == POOL:
                        self._finish_pool(session)
                    else:
                        self._apply_update(session, stage.iteration)
        except KeyboardInterrupt:
            self._interrupt()
            raise
        finally:
            with session_scope(self.engine) as session:
                repo.release_lock(session, self.run_id, self.owner)
            self._close_log()
        with session_scope(self.engine) as session:
            run = repo.get_run(session, self.run_id)
            return run.state

    def _prepare(self, session: Session) -> None:
        """Make an interrupted, crashed or failed run drivable again."""
        run = repo.get_run(session, self.run_id)
        if run.state == "done":
            return
        retry_failed = run.state == "failed"
        for job in session.query(Job).filter(Job.run_id == self.run_id):
            if job.state == "running":
                job.state = "pending"  # its attempt counts; it is submitted again
            elif job.state == "failed" and retry_failed:
                job.state, job.attempts = "pending", 0
        if retry_failed or run.state == "interrupted":
            run.state = "running" if run.scales else "pool_init"
            run.message = None
        if run.state == "created":
            run.state = "pool_init"
        log.info("run %s: driving from state %s", self.run_id, run.state)

    def _next_stage(self) -> Stage | None:
        with session_scope(self.engine) as session:
            run = repo.get_run(session, self.run_id)
            if run.state not in ACTIVE_STATES:
                return None
            if run.scales is None:
                kind, index = POOL, -1
            else:
                current = repo.last_iteration(session, self.run_id)
                assert current is not None and current.state == "training"
                kind, index = CANDIDATE, current.index
            jobs = repo.jobs_of(session, self.run_id, kind=kind, iteration=index)
            open_jobs = tuple(j.id for j in jobs if j.state in ("pending", "running"))
            label = "pool initialisation" if kind == POOL else f"iteration {index}"
            self.reporter.stage(label, jobs=len(open_jobs))
            return Stage(kind, index, open_jobs)

    def _run_jobs(self, stage: Stage) -> None:
        queue = deque(stage.job_ids)
        labels: dict[int, str] = {}
        while queue or self.dispatcher.in_flight:
            while queue and self.dispatcher.in_flight < self.dispatcher.workers:
                job_id = queue.popleft()
                if self.config.reuse_trainings and (label := self._reuse(job_id)) is not None:
                    self.reporter.job_finished(job_id, f"{label} (reused)", ok=True)
                    failpoint(f"{stage.kind}_job_stored")
                    continue
                labels[job_id] = self._submit(job_id)
            for outcome in self.dispatcher.wait(self.poll_interval):
                state = self._store_outcome(outcome)
                if state == "done":
                    self.reporter.job_finished(outcome.key, labels[outcome.key], ok=True)
                    failpoint(f"{stage.kind}_job_stored")
                else:
                    retry = state == "pending"
                    self.reporter.job_finished(
                        outcome.key,
                        labels[outcome.key],
                        ok=False,
                        message=f"{outcome.error} ({'retrying' if retry else 'giving up'})",
                    )
                    if retry:
                        queue.append(outcome.key)
            for key, (done, total, _) in self.dispatcher.progress().items():
                if key in labels:
                    self.reporter.job_progress(key, labels[key], done, total)
            self._heartbeat()

    def _heartbeat(self) -> None:
        if time.monotonic() - self._last_heartbeat >= self.heartbeat_every:
            with session_scope(self.engine) as session:
                repo.heartbeat(session, self.run_id, self.owner)
            self._last_heartbeat = time.monotonic()

    def _interrupt(self) -> None:
        """Ctrl-C: stop the tasks, leave every unfinished job pending for `resume`."""
        keys = self.dispatcher.cancel_all()
        with session_scope(self.engine) as session:
            for job in session.query(Job).filter(Job.run_id == self.run_id, Job.state == "running"):
                job.state = "pending"
                job.error = "interrupted (Ctrl-C); resubmitted on resume"
            run = repo.get_run(session, self.run_id)
            if run.state in ACTIVE_STATES:
                run.state = "interrupted"
        log.info("run %s interrupted; %d running job(s) left pending", self.run_id, len(keys))

    # Jobs ----------------------------------------------------------------------------------------

    def _submit(self, job_id: int) -> str:
        with session_scope(self.engine) as session:
            job = session.get(Job, job_id)
            assert job is not None
            spec = job.spec
            parent_ref = None
            if spec["parent_model_id"] is not None:
                parent = session.get(Model, spec["parent_model_id"])
                assert parent is not None
                parent_ref = self.dispatcher.share(
                    parent.id, read_artifact(Path(parent.artifact_path))
                )
            checkpoint_dir = (
                str(self.storage / "checkpoints" / f"job-{job.id}")
                if spec["checkpoint_every"]
                else None
            )
            job_spec = JobSpec(
                train=TrainSpec(
                    env_id=spec["env_id"],
                    weights=spec["weights"],
                    seed=spec["seed"],
                    timesteps=spec["timesteps"],
                    algo=spec["algo"],
                    hyperparams=spec["hyperparams"],
                    checkpoint_dir=checkpoint_dir,
                    checkpoint_every=spec["checkpoint_every"],
                ),
                eval_seeds=tuple(spec["eval_seeds"]),
                eval_env_ids=tuple(spec["eval_env_ids"]),
            )
            task_id = self.dispatcher.submit(job.id, job_spec, parent_ref)
            job.state, job.attempts = "running", job.attempts + 1
            job.started_at, job.ray_task_id = utcnow(), task_id
            return _label(job)

    def _reuse(self, job_id: int) -> str | None:
        """Store the model and episodes of the same training done before, in this or another run,
        as this job's (one transaction); returns the job's label, or None (it must train) when
        there is none or its artifact is gone or damaged."""
        with session_scope(self.engine) as session:
            job = session.get(Job, job_id)
            assert job is not None
            if job.training_key is None:  # a job written before schema 0002
                return None
            done = repo.finished_training(session, job.training_key, other_than=job.id)
            if done is None:
                return None
            try:
                data = read_artifact(Path(done.artifact_path), done.artifact_hash)
            except Exception as err:  # gone, undecodable or no longer matching its hash
                log.warning("job %s trains: the artifact of its earlier training: %s", job.id, err)
                return None
            path = write_artifact(self.storage, data, done.artifact_hash)
            model = self._add_model(
                session, job, timesteps=done.timesteps, digest=done.artifact_hash, path=path
            )
            repo.add_episodes(session, repo.episode_copies(session, done.id, model.id))
            self._settle(session, job, model)
            assert done.job_id is not None
            job.reused_job_id = done.job_id
            job.started_at = job.finished_at = utcnow()
            job.train_seconds = job.eval_seconds = 0.0
            log.info("job %s reused the training of job %s", job.id, done.job_id)
            return _label(job)

    def _store_outcome(self, outcome: Any) -> str:
        """Store one task's outcome in one transaction; returns the job's new state (`done`,
        `pending` for a retry, or `failed`)."""
        result: JobResult | None = outcome.result
        path = None
        if result is not None:
            path = write_artifact(self.storage, result.model, result.model_hash)
        with session_scope(self.engine) as session:
            job = session.get(Job, outcome.key)
            assert job is not None
            job.host, job.node_id = outcome.host, outcome.node_id
            job.finished_at = utcnow()
            if result is None:
                job.error, job.traceback = outcome.error, outcome.traceback
                job.log_tail = outcome.log_tail
                job.state = "pending" if job.attempts < self.config.max_attempts else "failed"
                log.warning("job %s attempt %s failed: %s", job.id, job.attempts, outcome.error)
                return job.state
            assert path is not None
            model = self._add_model(
                session, job, timesteps=result.timesteps, digest=result.model_hash, path=path
            )
            rows = episode_rows(model.id, result.episodes, job.spec["eval_seeds"])
            repo.add_episodes(session, rows)
            self._settle(session, job, model)
            job.train_seconds, job.eval_seconds = result.train_seconds, result.eval_seconds
            return job.state

    def _add_model(
        self, session: Session, job: Job, *, timesteps: int, digest: str, path: Path
    ) -> Model:
        spec = job.spec
        model = Model(
            run_id=self.run_id,
            job_id=job.id,
            origin=job.kind,
            parent_id=spec["parent_model_id"],
            algo=spec["algo"],
            env_id=spec["env_id"],
            weights=spec["weights"],
            seed=job.seed,
            timesteps=timesteps,
            artifact_hash=digest,
            artifact_path=str(path),
        )
        session.add(model)
        session.flush()
        return model

    def _settle(self, session: Session, job: Job, model: Model) -> None:
        """The job is done with `model`, whose episodes are stored."""
        if self.space.scales is not None:
            self._describe_model(session, model)
        job.state, job.model_id = "done", model.id
        job.error = job.traceback = job.log_tail = None

    # Features ------------------------------------------------------------------------------------

    def _features(self, session: Session, model_ids: list[int]) -> dict[int, np.ndarray]:
        """Per model, the normalised `(M, K)` features of its episodes on the run's env (cached:
        stored episodes never change)."""
        missing = [m for m in model_ids if m not in self._features_cache]
        if missing:
            tables = repo.episodes_of(session, missing, self.config.env_id).by_model()
            for model_id, episodes in tables.items():
                self._features_cache[model_id] = self.space.normalised(episodes)
        return {m: self._features_cache[m] for m in model_ids}

    def _describe_model(self, session: Session, model: Model) -> None:
        """The model's mean features and mean env return, for the views and `pool`."""
        episodes = repo.episodes_of(session, [model.id], self.config.env_id)
        model.features = self.space.as_dict(self.space.normalised(episodes).mean(axis=0))
        model.return_mean = float(episodes.returns.mean())

    def _matrix(
        self, session: Session, members: list[repo.Member]
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        per_model = self._features(session, [m.model_id for m in members])
        return demonstration_matrix(per_model, members, mode=self.config.demonstrations)

    # Stage transitions ---------------------------------------------------------------------------

    def _fail(self, session: Session, message: str) -> None:
        run = repo.get_run(session, self.run_id)
        run.state, run.message = "failed", message
        log.error("run %s failed: %s", self.run_id, message)
        self.reporter.log(f"run {self.run_id} failed: {message}")

    def _finish_pool(self, session: Session) -> None:
        """Scales from R, the initial pool events, and iteration 0 (ALGORITHM.md sections 1, 6)."""
        run = repo.get_run(session, self.run_id)
        jobs = repo.jobs_of(session, self.run_id, kind=POOL, iteration=-1)
        failed = [j for j in jobs if j.state != "done"]
        if failed:
            self._fail(
                session,
                f"{len(failed)} novice training(s) failed; see `minsub-orch status "
                f"{self.run_id}` and resume after fixing the cause",
            )
            return
        members = [repo.Member(j.model_id, j.slot) for j in jobs if j.model_id is not None]
        ids = [m.model_id for m in members]
        tables = repo.episodes_of(session, ids, self.config.env_id).by_model()
        raw = {m: self.space.raw(tables[m]) for m in ids}
        raw_demos, _, _ = demonstration_matrix(raw, members, mode=self.config.demonstrations)
        scales = feature_scales(raw_demos)
        run.scales = [float(s) for s in scales]
        self.space = FeatureSpace(
            components=self.space.components,
            features=self.space.features,
            rate_components=self.space.rate_components,
            pad=self.space.pad,
            scales=tuple(run.scales),
        )
        models = repo.models_by_id(session, ids)
        names = [n.name for n in self.config.pool.novices]
        for member in members:
            self._describe_model(session, models[member.model_id])
            repo.add_pool_event(
                session,
                run_id=self.run_id,
                iteration=-1,
                member=member,
                event="join",
                reason=f"initial pool: novice {names[member.member_rank]!r}",
            )
        w0 = self.config.minsub.w0 or {f: 1.0 for f in self.space.features}
        alpha0 = min(max(self.config.minsub.alpha0, self.params.alpha_min), self.params.alpha_max)
        parent = None
        if self.config.warm_start and self.config.initial_learner == "best_pool":
            w = np.array([w0[f] for f in self.space.features])
            per_model = self._features(session, ids)
            best = min(
                members,
                key=lambda m: (float(w @ per_model[m.model_id].mean(axis=0)), m.member_rank),
            )
            parent = best.model_id
        self._schedule_iteration(session, 0, w0, {f: alpha0 for f in self.space.features}, parent)
        run.state = "running"

    def _schedule_iteration(
        self,
        session: Session,
        t: int,
        w: dict[str, float],
        alpha: dict[str, float],
        parent: int | None,
    ) -> None:
        eta = self.params.eta0 / math.sqrt(1 + t)
        session.add(
            Iteration(
                run_id=self.run_id,
                index=t,
                weights=w,
                alphas=alpha,
                eta=eta,
                parent_model_id=parent,
            )
        )
        parent_hash = None
        if parent is not None:
            parent_model = session.get(Model, parent)
            assert parent_model is not None
            parent_hash = parent_model.artifact_hash
        for slot in range(self.config.candidates):
            seed = derive_seed(self.config.seed, "candidate", t, slot)
            spec = job_spec_dict(
                self.config,
                weights=train_weights(self.config, w),
                seed=seed,
                timesteps=self.config.candidate_timesteps,
                parent_model_id=parent,
            )
            session.add(
                Job(
                    run_id=self.run_id,
                    kind=CANDIDATE,
                    iteration=t,
                    slot=slot,
                    seed=seed,
                    spec=spec,
                    training_key=training_key(spec, parent_hash),
                )
            )

    def _apply_update(self, session: Session, t: int) -> None:
        """ALGORITHM.md section 5, steps 3 to 6, and the next iteration: one transaction."""
        failpoint("before_update")
        run = repo.get_run(session, self.run_id)
        it = repo.iteration_row(session, self.run_id, t)
        assert it is not None
        jobs = repo.jobs_of(session, self.run_id, kind=CANDIDATE, iteration=t)
        done = [j for j in jobs if j.state == "done" and j.model_id is not None]
        if len(done) < self.config.min_candidates:
            self._fail(
                session,
                f"iteration {t}: {len(done)} of {len(jobs)} candidates done, fewer than "
                f"min_candidates={self.config.min_candidates}; resume after fixing the cause",
            )
            return
        names = self.space.features
        w = np.array([it.weights[f] for f in names])
        alpha = np.array([it.alphas[f] for f in names])
        w0 = np.array([(self.config.minsub.w0 or {}).get(f, 1.0) for f in names])

        members = repo.pool_members(session, self.run_id)
        demos, owners, seed_index = self._matrix(session, members)
        reference, _, _ = self._matrix(session, repo.reference_members(session, self.run_id))
        model_ids = [j.model_id for j in done if j.model_id is not None]
        per_model = self._features(session, model_ids)
        candidates = np.stack([per_model[m].mean(axis=0) for m in model_ids])
        chosen = choose_learner(
            candidates, demos, alpha, lam=self.params.lam, seeds=[j.seed for j in done]
        )
        if self.config.combine == "mean":
            learner = np.concatenate([per_model[m] for m in model_ids]).mean(axis=0)
        else:
            learner = candidates[chosen]
        update = minsub_update(
            t=t,
            learner=learner,
            demos=demos,
            alpha=alpha,
            w=w,
            w0=w0,
            reference=reference,
            params=self.params,
        )
        models = repo.models_by_id(session, model_ids)
        returns = np.array([models[m].return_mean or 0.0 for m in model_ids])
        chosen_model = models[model_ids[chosen]]

        it.state = "updated"
        it.chosen_candidate = done[chosen].slot
        it.chosen_model_id = chosen_model.id
        it.learner_features = self.space.as_dict(learner)
        it.subdominance = update.J
        it.alphas_next = self.space.as_dict(update.alpha_next)
        it.weights_next = self.space.as_dict(update.w_next)
        it.support_counts = {f: int(c) for f, c in zip(names, update.sv_counts, strict=True)}
        it.support_counts_next = {
            f: int(c) for f, c in zip(names, update.support_next.sum(axis=0), strict=True)
        }
        it.gamma, it.gamma_exact, it.gamma_strict = (
            update.gamma,
            update.gamma_exact,
            update.gamma_strict,
        )
        it.gamma_per_feature = self.space.as_dict(update.gamma_k)
        it.return_mean = float(returns.mean())
        it.return_std = float(returns.std())
        it.return_iqm = interquartile_mean(returns)
        it.chosen_return = chosen_model.return_mean
        it.n_candidates_done = len(done)
        self._write_support_sets(
            session, it.id, update.support, update.hinges, members, owners, seed_index
        )
        if self.config.augmentation:
            self._augment(session, t, members, chosen_model.id, update.w_next)

        it.best_iteration, it.best_model_id = self._best_so_far(session, t, update, chosen_model.id)
        run.best_model_id = it.best_model_id

        self.reporter.iteration(
            IterationSummary(
                run_id=self.run_id,
                index=t,
                iterations=self.config.iterations,
                weights=dict(it.weights),
                alphas=dict(it.alphas),
                support_counts=dict(it.support_counts),
                gamma=update.gamma,
                gamma_per_feature=dict(it.gamma_per_feature),
                chosen_return=float(chosen_model.return_mean or 0.0),
                weights_next=dict(it.weights_next),
            )
        )
        if self._should_stop(session, t, update.gamma):
            run.state = "done"
            log.info(
                "run %s done after iteration %s; best model %s", self.run_id, t, run.best_model_id
            )
            return
        parent = chosen_model.id if self.config.warm_start else None
        self._schedule_iteration(
            session, t + 1, dict(it.weights_next), dict(it.alphas_next), parent
        )

    def _write_support_sets(
        self,
        session: Session,
        iteration_id: int,
        support: np.ndarray,
        hinges: np.ndarray,
        members: list[repo.Member],
        owners: np.ndarray,
        seed_index: np.ndarray,
    ) -> None:
        """The support vectors at alpha_t, one row of arrays per feature (`support_sets`)."""
        model_of_rank = np.zeros(max(m.member_rank for m in members) + 1, dtype=np.int64)
        for member in members:
            model_of_rank[member.member_rank] = member.model_id
        model_ids_of_rows = model_of_rank[owners]
        sets = []
        for k, feature in enumerate(self.space.features):
            rows = np.flatnonzero(support[:, k])
            sets.append(
                {
                    "iteration_id": iteration_id,
                    "feature": feature,
                    "count": len(rows),
                    "demonstrations": rows.tolist(),
                    "model_ids": model_ids_of_rows[rows].tolist(),
                    "seed_indices": [s if s >= 0 else None for s in seed_index[rows].tolist()],
                    "hinges": hinges[rows, k].tolist(),
                }
            )
        repo.add_support_sets(session, sets)

    def _best_so_far(
        self, session: Session, t: int, update: IterationUpdate, chosen_model_id: int
    ) -> tuple[int | None, int | None]:
        """(iteration, model) of the best learner so far: highest gamma against R, then lowest
        J, then the earliest iteration (ALGORITHM.md section 5)."""
        previous = repo.iteration_row(session, self.run_id, t - 1) if t > 0 else None
        incumbent = None
        if previous is not None and previous.best_iteration is not None:
            best = repo.iteration_row(session, self.run_id, previous.best_iteration)
            assert best is not None and best.gamma is not None and best.subdominance is not None
            incumbent = (best.gamma, best.subdominance, best.index)
        if is_better((update.gamma, update.J, t), incumbent):
            return t, chosen_model_id
        assert previous is not None
        return previous.best_iteration, previous.best_model_id

    def _should_stop(self, session: Session, t: int, gamma: float) -> bool:
        if t + 1 >= self.config.iterations:
            return True
        if gamma < 1.0 or t + 1 < self.config.patience:
            return False
        recent = [
            repo.iteration_row(session, self.run_id, i)
            for i in range(t - self.config.patience + 1, t)
        ]
        return all(r is not None and r.gamma == 1.0 for r in recent)

    def _augment(
        self,
        session: Session,
        t: int,
        members: list[repo.Member],
        learner_id: int,
        w_next: np.ndarray,
    ) -> None:
        """Gradual data augmentation (ALGORITHM.md section 6): the learner joins, the worst
        leave."""
        joined = repo.Member(learner_id, len(self.config.pool.novices) + t)
        repo.add_pool_event(
            session,
            run_id=self.run_id,
            iteration=t,
            member=joined,
            event="join",
            reason=f"chosen learner of iteration {t}",
        )
        failpoint("augmentation")
        current = [*members, joined]
        while len(current) > self.config.pool_size():
            demos, owners, _ = self._matrix(session, current)
            leaving = demonstrator_to_remove(demos, owners, w_next)
            member = next(m for m in current if m.member_rank == leaving)
            cost = float(
                w_next @ self._features(session, [member.model_id])[member.model_id].mean(axis=0)
            )
            repo.add_pool_event(
                session,
                run_id=self.run_id,
                iteration=t,
                member=member,
                event="leave",
                reason=f"largest weighted cost w_{t + 1} . f = {cost:.4g}",
            )
            current.remove(member)

    # Logging -------------------------------------------------------------------------------------

    def _open_log(self) -> None:
        self.storage.mkdir(parents=True, exist_ok=True)
        handler = logging.FileHandler(self.storage / "run.log")
        handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(message)s"))
        log.addHandler(handler)
        log.setLevel(logging.INFO)
        self._log_handler = handler

    def _close_log(self) -> None:
        if self._log_handler is not None:
            log.removeHandler(self._log_handler)
            self._log_handler.close()
