"""Repository functions: every query and write the coordinator and the CLI make.

Writes take the caller's session (opened with `db.engine.session_scope`), so one logical change,
however many rows it touches, commits or rolls back as one transaction.
"""

from __future__ import annotations

import functools
import itertools
import math
import os
import socket
from collections.abc import Collection, Iterable, Mapping, Sequence
from dataclasses import dataclass
from datetime import timedelta
from typing import TYPE_CHECKING, Any

from sqlalchemy import (
    ColumnElement,
    Connection,
    CursorResult,
    Insert,
    bindparam,
    delete,
    func,
    insert,
    select,
    tuple_,
    update,
)
from sqlalchemy import exc as sa_exc
from sqlalchemy.orm import InstrumentedAttribute, Session, defer

from db.models import (
    Demonstrator,
    Episode,
    EpisodeArrays,
    Iteration,
    Job,
    Model,
    PoolEvent,
    Run,
    RunLock,
    SupportSet,
    utcnow,
)
from db.states import EpisodePurpose, JobKind, JobState, PoolEventKind
from db.values import Member

# numpy is imported where the episode tables are made: `status` and `pool` read no episodes and
# need not load it (about 0.1 s of their start).
if TYPE_CHECKING:
    import numpy as np
    from numpy.typing import NDArray


class RunNotFoundError(LookupError):
    pass


class IterationNotFoundError(LookupError):
    """A user asked for an iteration the run does not have (`pool --iteration`)."""


class RunLockedError(RuntimeError):
    pass


class StoredStateError(RuntimeError):
    """The database breaks an invariant the coordinator relies on (a row that must exist does
    not): a damaged or hand-edited database, never a user's typo."""


def get_run(session: Session, run_id: int) -> Run:
    run = session.get(Run, run_id)
    if run is None:
        raise RunNotFoundError(f"run {run_id} does not exist in this database")
    return run


def get_job(session: Session, job_id: int) -> Job:
    job = session.get(Job, job_id)
    if job is None:
        raise StoredStateError(f"job {job_id} does not exist in this database")
    return job


def get_model(session: Session, model_id: int) -> Model:
    model = session.get(Model, model_id)
    if model is None:
        raise LookupError(f"model {model_id} does not exist in this database")
    return model


def get_iteration(session: Session, run_id: int, index: int) -> Iteration:
    """Iteration `index` of run `run_id`, which must exist."""
    it = iteration_row(session, run_id, index)
    if it is None:
        raise StoredStateError(f"run {run_id} has no iteration {index} in this database")
    return it


def list_runs(session: Session) -> list[Run]:
    return list(session.scalars(select(Run).order_by(Run.id)))


def jobs_of(
    session: Session, run_id: int, *, kind: JobKind | Collection[JobKind], iteration: int
) -> list[Job]:
    """The jobs of one stage (of `kind`, or of any of several kinds), in slot order (what they
    are, not when they ran)."""
    query = (
        select(Job)
        .where(Job.run_id == run_id, Job.kind.in_(_kinds(kind)), Job.iteration == iteration)
        .order_by(Job.slot)
    )
    return list(session.scalars(query))


def open_jobs(session: Session, run_id: int, *, kind: JobKind | Collection[JobKind]) -> list[Job]:
    """The run's jobs of `kind` (or of any of several kinds) not yet settled, by iteration then
    slot."""
    query = (
        select(Job)
        .where(Job.run_id == run_id, Job.kind.in_(_kinds(kind)), Job.state.in_(_OPEN))
        .order_by(Job.iteration, Job.slot)
    )
    return list(session.scalars(query))


def _kinds(kind: JobKind | Collection[JobKind]) -> list[JobKind]:
    return [kind] if isinstance(kind, JobKind) else list(kind)


_OPEN = (JobState.PENDING, JobState.RUNNING)


def jobs_in_state(session: Session, run_id: int, state: JobState) -> list[Job]:
    return list(session.scalars(select(Job).where(Job.run_id == run_id, Job.state == state)))


def job_state_counts(session: Session, run_id: int) -> dict[str, int]:
    rows = session.execute(
        select(Job.state, func.count()).where(Job.run_id == run_id).group_by(Job.state)
    )
    return {state: count for state, count in rows}


def reused_job_count(session: Session, run_id: int) -> int:
    """How many of the run's jobs took an earlier training instead of training."""
    query = select(func.count()).where(Job.run_id == run_id, Job.reused_job_id.is_not(None))
    return int(session.scalar(query) or 0)


def trained_steps(session: Session, run_id: int) -> int:
    """The env steps of the models the run's training jobs made (novices, candidates, the final
    retraining; a reused training counts its model's steps, as the run's budget does)."""
    query = (
        select(func.coalesce(func.sum(Model.timesteps), 0))
        .join(Job, Job.model_id == Model.id)
        .where(Job.run_id == run_id, Model.run_id == run_id, Model.job_id == Job.id)
    )
    return int(session.scalar(query) or 0)


def jobs_by_id(session: Session, job_ids: Collection[int], *, specs: bool = True) -> list[Job]:
    """The jobs `job_ids`, in one query; each must exist. `specs=False` leaves their specs
    unread until used (a state change needs none; a stage's specs are most of its rows)."""
    jobs = list(session.scalars(_JOBS if specs else _JOBS_NO_SPEC, {"ids": list(job_ids)}))
    if missing := set(job_ids) - {job.id for job in jobs}:
        raise StoredStateError(f"jobs {sorted(missing)} do not exist in this database")
    return jobs


_JOBS = select(Job).where(Job.id.in_(bindparam("ids", expanding=True)))
_JOBS_NO_SPEC = _JOBS.options(defer(Job.spec))  # built once: building costs more than running


def episode_copies(
    session: Session,
    model_id: int,
    new_model_id: int,
    *,
    purpose: EpisodePurpose,
    seeds: Sequence[int] | None = None,
) -> list[dict[str, Any]]:
    """Rows of `model_id`'s episodes of `purpose` (on `seeds` only, when given), as
    `add_episodes` takes them, for `new_model_id`."""
    columns = [c for c in Episode.__table__.columns if c.name not in ("id", "model_id")]
    query = select(*columns).where(Episode.model_id == model_id, Episode.purpose == purpose)
    if seeds is not None:
        query = query.where(Episode.seed.in_(list(seeds)))
    rows = session.execute(query.order_by(Episode.id))
    return [{"model_id": new_model_id, **row._asdict()} for row in rows]


def iteration_row(session: Session, run_id: int, index: int) -> Iteration | None:
    return session.scalar(
        select(Iteration).where(Iteration.run_id == run_id, Iteration.index == index)
    )


def iterations_between(
    session: Session, run_id: int, first: int, last: int
) -> dict[int, Iteration]:
    """The run's iterations `first` to `last` (both included) that exist, by index, in one
    query."""
    query = select(Iteration).where(
        Iteration.run_id == run_id, Iteration.index >= first, Iteration.index <= last
    )
    return {it.index: it for it in session.scalars(query)}


def last_iteration(session: Session, run_id: int) -> Iteration | None:
    query = select(Iteration).where(Iteration.run_id == run_id).order_by(Iteration.index.desc())
    return session.scalars(query).first()


def models_by_id(session: Session, model_ids: Iterable[int]) -> dict[int, Model]:
    ids = list(model_ids)
    return {m.id: m for m in session.scalars(select(Model).where(Model.id.in_(ids)))}


@dataclass(frozen=True)
class EpisodeTable:
    """Evaluation episodes as columns (the hot read of an update over a large pool: no ORM
    objects, no object per row). Ordered by model, then by seed index."""

    model_ids: NDArray[np.int64]
    seed_index: NDArray[np.int64]
    lengths: NDArray[np.int64]
    horizons: NDArray[np.int64]
    failed: NDArray[np.bool_]
    returns: NDArray[np.float64]
    components: tuple[str, ...]
    """the names of the columns of `costs`"""
    costs: NDArray[np.float64]
    """raw component costs `(E, len(components))`; NaN where an episode has none"""

    def __len__(self) -> int:
        return len(self.model_ids)

    def cost_columns(self, names: Sequence[str]) -> NDArray[np.float64]:
        """The costs of the components `names`, `(E, len(names))`: NaN for one not stored."""
        import numpy as np

        out = np.full((len(self), len(names)), np.nan)
        for k, name in enumerate(names):
            if name in self.components:
                out[:, k] = self.costs[:, self.components.index(name)]
        return out

    def select(self, rows: slice) -> EpisodeTable:
        return EpisodeTable(
            self.model_ids[rows],
            self.seed_index[rows],
            self.lengths[rows],
            self.horizons[rows],
            self.failed[rows],
            self.returns[rows],
            self.components,
            self.costs[rows],
        )

    def by_model(self) -> dict[int, EpisodeTable]:
        """One table per model (the rows of a model are contiguous)."""
        import numpy as np

        ids, starts = np.unique(self.model_ids, return_index=True)
        ends = [*starts[1:], len(self)] if len(self) else []
        return {int(m): self.select(slice(a, b)) for m, a, b in zip(ids, starts, ends, strict=True)}

    @staticmethod
    def concatenate(parts: Sequence[EpisodeTable]) -> EpisodeTable:
        """The episodes of `parts` in turn; the components are all of theirs, in the order
        first met (NaN costs where a part has not one of them)."""
        import numpy as np

        components = tuple(dict.fromkeys(c for part in parts for c in part.components))

        def joined(column: str, dtype: type[np.generic]) -> Any:
            arrays = [getattr(part, column) for part in parts]
            return (
                np.concatenate(arrays).astype(dtype, copy=False) if arrays else np.zeros(0, dtype)
            )

        return EpisodeTable(
            model_ids=joined("model_ids", np.int64),
            seed_index=joined("seed_index", np.int64),
            lengths=joined("lengths", np.int64),
            horizons=joined("horizons", np.int64),
            failed=joined("failed", np.bool_),
            returns=joined("returns", np.float64),
            components=components,
            costs=np.concatenate([p.cost_columns(components) for p in parts])
            if parts
            else np.zeros((0, 0)),
        )


def cost_matrix(costs: Sequence[Mapping[str, Any]]) -> tuple[tuple[str, ...], NDArray[np.float64]]:
    """Per-episode costs (the JSON objects of `episodes.costs`) as the components, in the order
    first met, and a matrix `(E, C)`: NaN where an episode has no such component, or a null."""
    import numpy as np

    components = tuple(dict.fromkeys(name for row in costs for name in row))
    matrix = np.array([[row.get(c) for c in components] for row in costs], dtype=np.float64)
    return components, matrix.reshape(len(costs), len(components))


# `episode_arrays`: the dtype of each array column (little-endian, whatever the host's order).
_STORED: dict[str, str] = {
    "seed_index": "<i8",
    "lengths": "<i8",
    "horizons": "<i8",
    "failed": "u1",
    "returns": "<f8",
    "costs": "<f8",
}

EpisodeKey = tuple[int, str, str]
"""(model id, env id, purpose): what one `episode_arrays` row holds the episodes of."""


def store_episode_arrays(connection: Connection, keys: Collection[EpisodeKey]) -> None:
    """Write the `episode_arrays` rows of `keys` from their `episodes` rows (replacing any),
    on the caller's connection and in its transaction: `add_episodes`, and migration 0007's
    backfill of the episodes stored before it."""
    if not keys:
        return
    group = (Episode.model_id, Episode.env_id, Episode.purpose)
    stored = (EpisodeArrays.model_id, EpisodeArrays.env_id, EpisodeArrays.purpose)
    query = (
        select(*(Episode.__table__.c[name] for name in _ARRAY_SOURCE))
        .where(*_among(group, keys))
        .order_by(*group, Episode.seed_index, Episode.id)
    )
    rows = connection.execute(query).all()
    connection.execute(delete(EpisodeArrays).where(*_among(stored, keys)))
    _insert_arrays(connection, rows)


_ARRAY_SOURCE = (
    "model_id",
    "env_id",
    "purpose",
    "seed_index",
    "length",
    "horizon",
    "outcome",
    "env_return",
    "costs",
)
"""The `episodes` columns an `episode_arrays` row is made from, in the order `_array_row` takes
them (the key first)."""


def _insert_arrays(connection: Connection, episodes: Sequence[Any]) -> list[dict[str, Any]]:
    """Insert the `episode_arrays` rows of `episodes` (tuples as `store_episode_arrays` selects
    them, by key then seed index); returns them."""
    arrays = [
        _array_row(key, list(group))
        for key, group in itertools.groupby(episodes, key=lambda e: tuple(e[:3]))
    ]
    if arrays:
        connection.execute(_insert(EpisodeArrays.__table__), arrays)
    return arrays


def _among(
    columns: Sequence[InstrumentedAttribute[Any]], keys: Collection[EpisodeKey]
) -> tuple[ColumnElement[bool], ColumnElement[bool]]:
    """`columns` (model, env, purpose) are one of `keys`; the model ids named again on their
    own, so that SQLite searches its index on the model instead of scanning the table."""
    return columns[0].in_({model for model, _, _ in keys}), tuple_(*columns).in_(list(keys))


def _array_row(key: tuple[Any, ...], episodes: list[Any]) -> dict[str, Any]:
    """The `episode_arrays` row of one key's episode rows (in seed-index order)."""
    model_id, env_id, purpose = key
    _, _, _, seed_index, lengths, horizons, outcomes, returns, costs = zip(*episodes, strict=True)
    import numpy as np

    components, matrix = cost_matrix(costs)
    columns = {
        "seed_index": seed_index,
        "lengths": lengths,
        "horizons": horizons,
        "failed": [outcome == "failure" for outcome in outcomes],
        "returns": returns,
        "costs": matrix,
    }
    arrays = {name: np.asarray(values, dtype=_STORED[name]) for name, values in columns.items()}
    return {
        "model_id": model_id,
        "env_id": env_id,
        "purpose": purpose,
        "count": len(episodes),
        "components": list(components),
        **{name: array.tobytes() for name, array in arrays.items()},
    }


def episodes_of(
    session: Session,
    model_ids: Sequence[int],
    env_id: str,
    *,
    purpose: EpisodePurpose = EpisodePurpose.SELECTION,
) -> EpisodeTable:
    """Evaluation episodes of `model_ids` on `env_id`, by model then by seed index: the
    selection episodes (every decision's input), or the held-out report episodes. Read from
    `episode_arrays` (one row per model)."""
    query = (
        select(EpisodeArrays.__table__)
        .where(
            EpisodeArrays.model_id.in_(list(model_ids)),
            EpisodeArrays.env_id == env_id,
            EpisodeArrays.purpose == purpose,
        )
        .order_by(EpisodeArrays.model_id)
    )
    return EpisodeTable.concatenate([_table(row) for row in session.execute(query).mappings()])


def _table(row: Mapping[Any, Any]) -> EpisodeTable:
    """One `episode_arrays` row as a table."""
    import numpy as np

    column = {name: np.frombuffer(row[name], dtype=dtype) for name, dtype in _STORED.items()}
    components = tuple(row["components"])
    return EpisodeTable(
        model_ids=np.full(row["count"], row["model_id"], dtype=np.int64),
        seed_index=column["seed_index"],
        lengths=column["lengths"],
        horizons=column["horizons"],
        failed=column["failed"].astype(bool),
        returns=column["returns"],
        components=components,
        costs=column["costs"].reshape(row["count"], len(components)),
    )


def pool_members(
    session: Session, run_id: int, *, after_iteration: int | None = None
) -> list[Member]:
    """The working set D after `after_iteration` (None: now), in member order."""
    query = select(PoolEvent).where(PoolEvent.run_id == run_id)
    if after_iteration is not None:
        query = query.where(PoolEvent.iteration <= after_iteration)
    return _replayed(session.scalars(query.order_by(PoolEvent.iteration, PoolEvent.id)))[0]


def reference_members(session: Session, run_id: int) -> list[Member]:
    """R: the initial pool, frozen at run start."""
    return pool_members(session, run_id, after_iteration=-1)


def pool_and_reference(
    session: Session, run_id: int, *, after_iteration: int | None = None
) -> tuple[list[Member], list[Member]]:
    """D after `after_iteration` (None: now) and R (D after iteration -1), in member order,
    from one replay of the events."""
    query = select(PoolEvent).where(PoolEvent.run_id == run_id)
    if after_iteration is not None:
        query = query.where(PoolEvent.iteration <= after_iteration)
    return _replayed(session.scalars(query.order_by(PoolEvent.iteration, PoolEvent.id)))


def _replayed(events: Iterable[PoolEvent]) -> tuple[list[Member], list[Member]]:
    """The members after `events` (in order), and after those of iteration -1 (R)."""
    members: dict[int, Member] = {}
    reference: list[Member] | None = None

    def ranked() -> list[Member]:
        return sorted(members.values(), key=lambda m: m.member_rank)

    for event in events:
        if reference is None and event.iteration > -1:
            reference = ranked()
        if event.event == PoolEventKind.JOIN:
            members[event.model_id] = Member(event.model_id, event.member_rank)
        else:
            members.pop(event.model_id, None)
    return ranked(), ranked() if reference is None else reference


def demonstrators_of(session: Session, run_id: int) -> list[Demonstrator]:
    """The demonstrators the user brought into run `run_id`'s pool, by rank."""
    query = select(Demonstrator).where(Demonstrator.run_id == run_id).order_by(Demonstrator.rank)
    return list(session.scalars(query))


def add_pool_event(
    session: Session, *, run_id: int, iteration: int, member: Member, event: str, reason: str
) -> None:
    session.add(
        PoolEvent(
            run_id=run_id,
            iteration=iteration,
            model_id=member.model_id,
            member_rank=member.member_rank,
            event=event,
            reason=reason,
        )
    )


def _bulk_insert(session: Session, table: Any, rows: list[dict[str, Any]]) -> None:
    """Core executemany on the session's connection (same transaction), skipping the ORM's
    per-row bookkeeping: an iteration over a large pool writes hundreds of thousands of rows."""
    if rows:
        session.connection().execute(_insert(table), rows)


@functools.cache
def _insert(table: Any) -> Insert:
    """`insert(table)`, built once per table (the hot path of a stage)."""
    return insert(table)


def add_support_sets(session: Session, rows: list[dict[str, Any]]) -> None:
    _bulk_insert(session, SupportSet.__table__, rows)


def storable_episode(row: Mapping[str, Any]) -> dict[str, Any]:
    """An episode row with its values as every backend gives them back: a return of -0.0 as
    0.0 (SQLite stores a real -0.0 as the integer 0; x + 0.0 is x for any other x) and a
    non-finite cost as a null (JSON has no NaN or infinity). Applied once, before the row and
    its `episode_arrays` are written, so that the two hold the same values on any backend."""
    costs = row["costs"]
    return {
        **row,
        "env_return": row["env_return"] + 0.0,
        "costs": {c: v if v is None or math.isfinite(v) else None for c, v in costs.items()},
    }


def add_episodes(session: Session, rows: Sequence[Mapping[str, Any]]) -> None:
    """Store episode rows (each with its `purpose`; `storable_episode` applied), and rewrite the
    `episode_arrays` of every (model, env, purpose) they add to from its stored rows, in the
    same transaction."""
    stored = [storable_episode(r) for r in rows]
    _bulk_insert(session, Episode.__table__, stored)
    store_episode_arrays(session.connection(), {_key(r) for r in stored})


def add_model_episodes(
    session: Session, rows: Sequence[Mapping[str, Any]]
) -> dict[EpisodeKey, EpisodeTable]:
    """Store the episodes of a model made in this transaction (it has none stored before), as
    `add_episodes` does; its `episode_arrays` are made from the stored values of `rows` instead
    of read back (nothing to merge; docs/BENCHMARKS.md has the cost it saves). Returns them as
    `episodes_of` reads them back."""
    stored = [storable_episode(r) for r in rows]
    _bulk_insert(session, Episode.__table__, stored)
    # Ordered as `store_episode_arrays` orders its query: ties of seed index by id, i.e. in row
    # order (a stable sort).
    episodes = sorted(
        (tuple(_key(r)) + tuple(r[name] for name in _ARRAY_SOURCE[3:]) for r in stored),
        key=lambda e: e[:4],
    )
    arrays = _insert_arrays(session.connection(), episodes)
    return {(a["model_id"], a["env_id"], a["purpose"]): _table(a) for a in arrays}


def _key(row: Mapping[str, Any]) -> EpisodeKey:
    return row["model_id"], row["env_id"], str(EpisodePurpose(row["purpose"]))


# The run lock ------------------------------------------------------------------------------------

STALE_AFTER = timedelta(seconds=60)


def lock_owner() -> str:
    return f"{socket.gethostname()}:{os.getpid()}"


def _owner_is_dead_here(owner: str) -> bool:
    """A lock held by a process of this host that no longer exists (a `kill -9`ed coordinator)."""
    host, _, pid = owner.rpartition(":")
    if host != socket.gethostname() or not pid.isdigit():
        return False
    try:
        os.kill(int(pid), 0)
    except ProcessLookupError:
        return True
    except PermissionError:
        return False
    return int(pid) == os.getpid()


def acquire_lock(session: Session, run_id: int, owner: str) -> None:
    """Take the run's lock, or raise `RunLockedError` while another coordinator's heartbeat is
    fresh. A lock whose owner process is gone from this host is taken over at once. The take is
    conditional on the lock being as it was read: SQLite has no `FOR UPDATE`, and two
    coordinators that both found it stale must not both take it."""
    lock = session.get(RunLock, run_id, with_for_update=True)
    now = utcnow()
    taken = f"run {run_id} was just taken by another coordinator"
    if lock is None:
        try:
            with session.begin_nested():
                session.add(RunLock(run_id=run_id, owner=owner, acquired_at=now, heartbeat_at=now))
        except sa_exc.IntegrityError:
            raise RunLockedError(taken) from None
        return
    fresh = now - lock.heartbeat_at < STALE_AFTER
    if fresh and lock.owner != owner and not _owner_is_dead_here(lock.owner):
        age = (now - lock.heartbeat_at).total_seconds()
        raise RunLockedError(
            f"run {run_id} is being driven by another coordinator ({lock.owner}, heartbeat "
            f"{age:.0f} s ago); it is taken over once the heartbeat is older than "
            f"{STALE_AFTER.total_seconds():.0f} s"
        )
    seen = RunLock.owner == lock.owner, RunLock.heartbeat_at == lock.heartbeat_at
    change = update(RunLock).where(RunLock.run_id == run_id, *seen)
    if _changed(session, change.values(owner=owner, acquired_at=now, heartbeat_at=now)) != 1:
        raise RunLockedError(taken)


def heartbeat(session: Session, run_id: int, owner: str) -> None:
    """`owner` still drives the run: its lock's heartbeat is now. Raises `RunLockedError` when
    another coordinator holds the lock (it took it over once the heartbeat was stale, while
    this one was frozen or cut off): this one must stop writing."""
    change = update(RunLock).where(RunLock.run_id == run_id, RunLock.owner == owner)
    if _changed(session, change.values(heartbeat_at=utcnow())) == 1:
        return
    holder = session.scalar(select(RunLock.owner).where(RunLock.run_id == run_id))
    if holder is not None:
        raise RunLockedError(f"run {run_id}: {owner} no longer holds its lock; {holder} took it")


def _changed(session: Session, statement: Any) -> int:
    """The rows an UPDATE changed."""
    result: CursorResult[Any] = session.execute(statement)  # type: ignore[assignment]
    return result.rowcount


def release_lock(session: Session, run_id: int, owner: str) -> None:
    lock = session.get(RunLock, run_id)
    if lock is not None and lock.owner == owner:
        session.delete(lock)


# Read side ---------------------------------------------------------------------------------------


def run_id_by_name(session: Session, name: str) -> int | None:
    """The id of the newest run named `name` (a sweep point's run: `sweep --force` gives a
    changed point a new run of the same name), or None when there is none."""
    return session.scalar(select(Run.id).where(Run.name == name).order_by(Run.id.desc()).limit(1))


def join_reasons(session: Session, run_id: int) -> dict[int, str]:
    """Why each model joined the run's working set (its `join` event's reason), by model id."""
    query = (
        select(PoolEvent.model_id, PoolEvent.reason)
        .where(PoolEvent.run_id == run_id, PoolEvent.event == PoolEventKind.JOIN)
        .order_by(PoolEvent.id)
    )
    return {model_id: reason for model_id, reason in session.execute(query)}


@dataclass(frozen=True)
class DoneCandidate:
    """A done candidate job of a run, with its model's features and return."""

    iteration: int
    slot: int
    features: dict[str, Any] | None
    return_mean: float | None
    chosen: bool
    """its model is its iteration's chosen learner"""


def done_candidates(session: Session, run_id: int) -> list[DoneCandidate]:
    """The run's done candidates, by iteration then slot."""
    query = (
        select(
            Job.iteration,
            Job.slot,
            Model.features,
            Model.return_mean,
            Iteration.chosen_model_id == Model.id,
        )
        .join(Model, Model.id == Job.model_id)
        .join(Iteration, (Iteration.run_id == Job.run_id) & (Iteration.index == Job.iteration))
        .where(Job.run_id == run_id, Job.kind == JobKind.CANDIDATE, Job.state == JobState.DONE)
        .order_by(Job.iteration, Job.slot)
    )
    return [
        DoneCandidate(iteration, slot, features, ret, bool(chosen))
        for iteration, slot, features, ret, chosen in session.execute(query)
    ]


def artifact_paths(session: Session, artifact_hash: str) -> list[str]:
    """Every path the database records for the artifact of this content hash, one per model
    stored with it in any run (the same training reused, or remade), oldest model first."""
    stored = session.scalars(
        select(Model.artifact_path).where(Model.artifact_hash == artifact_hash).order_by(Model.id)
    )
    return list(dict.fromkeys(stored))
