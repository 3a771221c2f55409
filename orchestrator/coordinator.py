"""The coordinator: one state machine per run, driven by what the database holds.

    created/pool_init --(all novices done)--> running --(T iterations or gamma = 1)--> done
                       \\-- a stage cannot proceed --> failed (resumable once the cause is fixed)

Every transition is one transaction (`session_scope`), and every decision is a pure function of
stored rows (`orchestrator.decisions`; ALGORITHM.md section 8), so a coordinator killed at any
moment and started again ends in the state an uninterrupted one reaches: done jobs are never run
again, pending and running ones are submitted again (`orchestrator.jobs`), and a stage whose
jobs are all settled is applied then (`orchestrator.recording`). Only the coordinator's process
writes the database. docs/ARCHITECTURE.md draws the whole flow.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Sequence
from dataclasses import dataclass
from enum import StrEnum
from pathlib import Path

from sqlalchemy import Engine
from sqlalchemy.orm import Session

from db import lifecycle
from db import repository as repo
from db.engine import session_scope
from db.models import Iteration, Job, Run
from db.states import (
    HELD_OUT_KINDS,
    REFERENCE_POOL_KINDS,
    IterationState,
    JobKind,
    JobState,
    RunState,
)
from db.values import Member
from orchestrator.artifacts import run_folder
from orchestrator.artifacts import storage_root as default_storage_root
from orchestrator.cluster import RayLostError
from orchestrator.config import ExperimentConfig, resolved_features
from orchestrator.decisions import (
    UpdateInputs,
    gather_evidence,
    plan_final,
    plan_pool,
    plan_update,
)
from orchestrator.demonstrators import load_demonstrators, store_demonstrators
from orchestrator.evidence import Evidence
from orchestrator.failpoints import failpoint
from orchestrator.features import FeatureStore
from orchestrator.jobs import Dispatcher, JobRunner, new_jobs, train_weights
from orchestrator.outcomes import OutcomeWriter
from orchestrator.progress import (
    IterationSummary,
    NullObserver,
    Observer,
    open_run_log,
    summary_of,
)
from orchestrator.recording import (
    read_update_inputs,
    record_final,
    record_pool,
    record_reports,
    record_result,
    record_selection_round,
    record_update,
)
from orchestrator.tracking import tensorboard_folder
from workers import numerics
from workers.specs import library_versions


def create_run(
    engine: Engine, config: ExperimentConfig, *, storage_root: Path | None = None
) -> int:
    """Write the run row, its pool-initialisation jobs and its demonstrators, in one transaction.

    The demonstrators (`pool.demonstrators`) are read and checked first (`ConfigError`, nothing
    written); an `sb3` one's artifact goes to `storage_root` (default
    `orchestrator.artifacts.storage_root()`), like the artifacts of trained models."""
    imported = load_demonstrators(config) if config.pool.demonstrators else []
    with session_scope(engine) as session:
        run = Run(
            name=config.name,
            state=RunState.CREATED,
            config=config.model_dump(mode="json"),
            seed=config.seed,
            env_id=config.env_id,
            features=resolved_features(config),
            versions=dict(library_versions()) | {"numerics": numerics.path()},
        )
        session.add(run)
        session.flush()
        novices = config.pool.novices
        new_jobs(
            session,
            config,
            run_id=run.id,
            kind=JobKind.POOL,
            iteration=-1,
            weights=[train_weights(config, {}) | n.weights for n in novices],
            timesteps=[n.timesteps or config.pool.timesteps for n in novices],
            parent=None,
        )
        failpoint("demonstrators")  # in the run's transaction, before their artifacts
        store_demonstrators(
            session,
            config,
            run_id=run.id,
            storage_root=storage_root or default_storage_root(),
            loaded=imported,
        )
        return run.id


class StageKind(StrEnum):
    """What a stage of a run is: a `JobRunner.run` call, then one transition transaction."""

    POOL = "pool"
    """the initial pool's jobs (novices, `sb3` demonstrators), then `_finish_pool`"""
    ITERATION = "iteration"
    """one iteration's candidates or one round of its learner contest (open reports behind
    them), then `_apply_update`"""
    FINAL = "final"
    """the final retraining's learners after the last iteration T (iteration T + 1) or one
    round of their contest, then `_decide_final`"""
    HELD_OUT = "held_out"
    """the reports still open after the last update, then `_finish_run`"""


@dataclass(frozen=True)
class Stage:
    kind: StageKind
    iteration: int
    job_ids: tuple[int, ...]
    """the stage's jobs not yet settled, in slot order"""
    background: tuple[int, ...]
    """open report jobs, run on the workers the stage leaves free"""


class Coordinator:
    """Drives one run to the end (or to failure), resuming from whatever the database holds."""

    def __init__(
        self,
        engine: Engine,
        run_id: int,
        *,
        storage_root: Path,
        dispatcher: Dispatcher,
        observer: Observer | None = None,
        tensorboard: bool = False,
        heartbeat_every: float = 10.0,
        poll_interval: float = 0.5,
    ) -> None:
        """`tensorboard`: each training the run submits writes SB3's TensorBoard logs under
        `<storage>/run-<id>/tb/job-<id>` (where a training logs is not what it is: no job key
        or decision changes)."""
        self.engine = engine
        self.run_id = run_id
        self.storage = run_folder(storage_root, run_id)
        self.observer: Observer = observer or NullObserver()
        self.heartbeat_every = heartbeat_every
        self.owner = repo.lock_owner()
        # One logger per run, so that a run's file handler never sees another run's lines.
        self.log = logging.getLogger(f"minsub_orch.run.{run_id}")
        with session_scope(engine) as session:
            run = repo.get_run(session, run_id)
            self.config = ExperimentConfig.model_validate(run.config)
            self.features = FeatureStore.of_run(run, self.config)
            self._recorded_path = run.versions.get("numerics")
        self.numerics = numerics.path()
        self.params = self.config.minsub.to_params()
        writer = OutcomeWriter(
            engine,
            run_id=run_id,
            config=self.config,
            storage=self.storage,
            features=self.features,
            log=self.log,
            warn=self.warn,
            numerics=self.numerics,
        )
        self.jobs = JobRunner(
            writer,
            config=self.config,
            storage=self.storage,
            tensorboard_dir=tensorboard_folder(self.storage) if tensorboard else None,
            dispatcher=dispatcher,
            observer=self.observer,
            poll_interval=poll_interval,
            heartbeat=self._heartbeat,
        )
        self._dispatcher = dispatcher
        self._last_heartbeat = 0.0

    def drive(self) -> RunState:
        """Run to the end; returns the final run state (`done` or `failed`)."""
        with session_scope(self.engine) as session:
            repo.acquire_lock(session, self.run_id, self.owner)
        handler = open_run_log(self.storage, self.log)
        try:
            with session_scope(self.engine) as session:
                self._prepare(session)
            if change := numerics.difference(self._recorded_path, self.numerics):
                self.warn(
                    f"run {self.run_id} was created on another numeric path ({change}): what it "
                    "trains from now on may differ from an uninterrupted run's"
                )
            self.observer.started(self._updated())
            while (stage := self._next_stage()) is not None:
                self.jobs.run(stage.job_ids, background=stage.background)
                with session_scope(self.engine) as session:
                    if stage.kind == StageKind.POOL:
                        self._finish_pool(session)
                    elif stage.kind == StageKind.ITERATION:
                        self._apply_update(session, stage.iteration)
                    elif stage.kind == StageKind.FINAL:
                        self._decide_final(session, stage.iteration)
                    else:
                        self._finish_run(session)
        except KeyboardInterrupt:
            self._interrupt("interrupted (Ctrl-C); resubmitted on resume")
            raise
        except RayLostError as lost:
            self._interrupt(f"this machine's Ray stopped ({lost}); resubmitted on resume")
            raise
        finally:
            with session_scope(self.engine) as session:
                repo.release_lock(session, self.run_id, self.owner)
            self.log.removeHandler(handler)
            handler.close()
        with session_scope(self.engine) as session:
            run = repo.get_run(session, self.run_id)
            state, result = run.state, run.result
        self.observer.finished(state, result)
        return state

    def warn(self, text: str) -> None:
        """A warning for the run's log and for people (one line)."""
        self.log.warning(text)
        self.observer.log(f"warning: {text}")

    def _updated(self) -> list[IterationSummary]:
        """The run's updated iterations, oldest first, as stored."""
        with session_scope(self.engine) as session:
            return [
                summary_of(it, iterations=self.config.iterations)
                for it in repo.get_run(session, self.run_id).iterations
                if it.state == IterationState.UPDATED
            ]

    def _prepare(self, session: Session) -> None:
        """Make an interrupted, crashed or failed run drivable again."""
        run = repo.get_run(session, self.run_id)
        if run.state == RunState.DONE:
            return
        # Its attempts count; each is submitted again.
        lifecycle.reopen_running_jobs(session, self.run_id)
        if run.state == RunState.FAILED:
            lifecycle.retry_failed_jobs(session, self.run_id)
        if run.state in (RunState.FAILED, RunState.INTERRUPTED):
            lifecycle.set_run_state(run, RunState.RUNNING if run.scales else RunState.POOL_INIT)
        elif run.state == RunState.CREATED:
            lifecycle.set_run_state(run, RunState.POOL_INIT)
        self.log.info("run %s: driving from state %s", self.run_id, run.state)

    def _next_stage(self) -> Stage | None:
        """What the run does next (`next_stage`); None once it is done or failed."""
        with session_scope(self.engine) as session:
            found = next_stage(session, self.run_id, self.config)
        if found is not None:
            stage, label = found
            self.observer.stage(label, jobs=len(stage.job_ids) + len(stage.background))
            return stage
        return None

    def _heartbeat(self) -> None:
        if time.monotonic() - self._last_heartbeat >= self.heartbeat_every:
            with session_scope(self.engine) as session:
                repo.heartbeat(session, self.run_id, self.owner)
            self._last_heartbeat = time.monotonic()

    def _interrupt(self, error: str) -> None:
        """Ctrl-C, or Ray lost: stop the tasks, leave every unfinished job pending for `resume`
        (`error` says why, on each)."""
        keys = self._dispatcher.cancel_all()
        with session_scope(self.engine) as session:
            lifecycle.reopen_running_jobs(session, self.run_id, error=error)
            run = repo.get_run(session, self.run_id)
            if run.state.is_active():
                lifecycle.set_run_state(run, RunState.INTERRUPTED, message=run.message)
        self.log.info("run %s interrupted; %d running job(s) left pending", self.run_id, len(keys))

    def _fail(self, session: Session, message: str) -> None:
        run = repo.get_run(session, self.run_id)
        lifecycle.set_run_state(run, RunState.FAILED, message=message)
        self.log.error("run %s failed: %s", self.run_id, message)
        self.observer.log(f"run {self.run_id} failed: {message}")

    # Stage transitions: read, decide (pure), write -----------------------------------------------

    def _finish_pool(self, session: Session) -> None:
        """Scales from R, the initial pool events, and iteration 0 (ALGORITHM.md sections 1, 6)."""
        jobs = repo.jobs_of(session, self.run_id, kind=REFERENCE_POOL_KINDS, iteration=-1)
        failed = [j for j in jobs if j.state != JobState.DONE]
        if failed:
            self._fail(
                session,
                f"{len(failed)} pool job(s) failed (novice trainings, demonstrator "
                f"evaluations); see `minsub-orch status {self.run_id}` and resume after fixing "
                "the cause",
            )
            return
        # R by member rank: the pool jobs' models (novices, sb3 demonstrators: slot = rank),
        # and the demonstrators that came with their own episodes (no job).
        ranked = {j.slot: j.model_id for j in jobs if j.model_id is not None}
        ranked |= {d.rank: d.model_id for d in repo.demonstrators_of(session, self.run_id)}
        members = [Member(model_id, rank) for rank, model_id in sorted(ranked.items())]
        raw = self.features.raw(session, [m.model_id for m in members])
        space = self.features.space
        plan = plan_pool(self.config, features=space.features, members=members, raw=raw)
        run = repo.get_run(session, self.run_id)
        record_pool(session, run, self.config, plan, self.features)

    def _apply_update(self, session: Session, t: int) -> None:
        """ALGORITHM.md section 5, steps 3 to 6, and the next iteration: one transaction; or,
        while the learner contest needs more selection episodes (section 7.2), its next
        round's jobs."""
        failpoint("before_update")
        if (gathered := self._evidence(session, t, JobKind.CANDIDATE)) is None:
            return
        inputs, evidence = gathered
        plan = plan_update(inputs, self.config, self.params, evidence)
        if self.config.augmentation:
            failpoint("augmentation")  # inside the update's transaction: a kill rolls it back
        run, it = repo.get_run(session, self.run_id), repo.get_iteration(session, self.run_id, t)
        self._tell(record_reports(session, run, self.config, self.features, inputs.reference))
        record_update(session, run, it, self.config, plan)
        self.observer.iteration(summary_of(it, iterations=self.config.iterations))
        failpoint("iteration_reported")  # the trackers have it; the transaction is not committed
        if plan.stop:
            self.log.info("run %s: last iteration %s; best %s", run.id, t, plan.best)

    def _decide_final(self, session: Session, t: int) -> None:
        """The final retraining's learners (iteration T + 1) against the best-so-far model:
        the run's result model (ALGORITHM.md 7.2), or the next round of their contest."""
        if (gathered := self._evidence(session, t, JobKind.FINAL)) is None:
            return
        choice = plan_final(gathered[0], self.config, self.params, gathered[1])
        record_final(session, repo.get_run(session, self.run_id), self.config, choice)
        self.log.info("run %s: the result is %s model %s", self.run_id, choice.kind, choice.winner)

    def _evidence(
        self, session: Session, t: int, kind: JobKind
    ) -> tuple[UpdateInputs, Evidence] | None:
        """Iteration t's inputs and complete evidence (`_gathered`); None when the run failed
        for want of them, or when a selection round was added instead (section 7.2)."""
        try:
            inputs, evidence = _gathered(session, self, t, kind)
        except _Undecidable as err:
            self._fail(session, f"{err}; see `minsub-orch status {self.run_id}` and resume "
                       "after fixing the cause")  # fmt: skip
            return None
        if evidence.needed:
            self.log.info("run %s, %s: a selection round for %s", self.run_id, t, evidence.needed)
            return None
        return inputs, evidence

    def _finish_run(self, session: Session) -> None:
        """The last reports are in: the run's result, and the run is done."""
        run = repo.get_run(session, self.run_id)
        self._tell(record_result(session, run, self.config, self.features))
        self.log.info("run %s done; result %s", self.run_id, run.result)

    def _tell(self, reported: list[Iteration]) -> None:
        for it in reported:
            self.observer.reported(summary_of(it, iterations=self.config.iterations))


def next_stage(session: Session, run_id: int, config: ExperimentConfig) -> tuple[Stage, str] | None:
    """The novices, then one stage per iteration (its candidates, then each selection round;
    open report jobs run behind them), then the final retraining (when configured), then the
    reports still open; each with a label for people. None once the run is done or failed."""
    run = repo.get_run(session, run_id)
    if not run.state.is_active():
        return None

    def open_jobs(kind: JobKind | tuple[JobKind, ...], iteration: int) -> tuple[int, ...]:
        jobs = repo.jobs_of(session, run_id, kind=kind, iteration=iteration)
        return tuple(j.id for j in jobs if j.state.is_open())

    reports = tuple(j.id for j in repo.open_jobs(session, run_id, kind=HELD_OUT_KINDS))
    current = repo.last_iteration(session, run_id)
    if run.scales is None:
        pool = open_jobs(REFERENCE_POOL_KINDS, -1)
        return Stage(StageKind.POOL, -1, pool, ()), "pool initialisation"
    if current is not None and current.state == IterationState.TRAINING:
        t = current.index
        jobs = open_jobs(JobKind.CANDIDATE, t) + open_jobs(JobKind.SELECTION, t)
        return Stage(StageKind.ITERATION, t, jobs, reports), f"iteration {t}"
    if current is not None and config.final_retrain.seeds and not run.result_kind:
        after = current.index + 1
        jobs = open_jobs(JobKind.FINAL, after) + open_jobs(JobKind.SELECTION, after)
        return Stage(StageKind.FINAL, after, jobs, reports), "final retraining"
    return Stage(StageKind.HELD_OUT, -1, reports, ()), "held-out reports"


class _Undecidable(Exception):
    """An iteration's jobs did not store what its decision needs (the message says what)."""


def _gathered(
    session: Session, coordinator: Coordinator, t: int, kind: JobKind
) -> tuple[UpdateInputs, Evidence]:
    """Iteration t's inputs and evidence, from its `kind` jobs' models (candidates, or the final
    retraining's learners); when the evidence is not complete, the next round's jobs are added
    in the same transaction (`record_selection_round`)."""
    run_id, config = coordinator.run_id, coordinator.config
    jobs = repo.jobs_of(session, run_id, kind=kind, iteration=t)
    rounds = repo.jobs_of(session, run_id, kind=JobKind.SELECTION, iteration=t)
    done = [j for j in jobs if j.state == JobState.DONE and j.model_id is not None]
    # An iteration needs min_candidates of its candidates; the final retraining one learner.
    least = (config.min_candidates, "min_candidates=") if kind == JobKind.CANDIDATE else (1, "")
    if message := _cannot_decide(t, len(jobs), len(done), rounds, least):
        raise _Undecidable(message)
    inputs = read_update_inputs(session, run_id, t, done, coordinator.features, config)
    evidence = gather_evidence(inputs, config, coordinator.params)
    if evidence.needed:
        record_selection_round(
            session, config, run_id, t, needed=evidence.needed, first_slot=len(rounds)
        )
    return inputs, evidence


def _cannot_decide(
    t: int, candidates: int, done: int, rounds: Sequence[Job], least: tuple[int, str]
) -> str | None:
    """Why iteration t's update cannot be decided on what its jobs stored (at least `least`,
    a count and what sets it, of its `candidates` done; every selection round done), if it
    cannot."""
    count, setting = least
    if done < count:
        return f"iteration {t}: {done} of {candidates} candidates done, fewer than {setting}{count}"
    if failed := [j for j in rounds if j.state != JobState.DONE]:
        return f"iteration {t}: {len(failed)} selection round job(s) failed"
    return None
