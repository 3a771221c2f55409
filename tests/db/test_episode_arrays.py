"""`episode_arrays`: the episodes as columns, written with the episode rows and read by every
decision (`episodes_of`); migration 0007 fills it from the episodes of an older database.
Run against every backend (the `url` fixture, conftest.py)."""

from __future__ import annotations

import json
import math
from typing import Any

import numpy as np
import pytest
from sqlalchemy import JSON, column, insert, select, table, text

from db.engine import make_engine, session_scope
from db.models import Episode, EpisodeArrays
from db.repository import add_episodes, add_model_episodes, episodes_of
from db.schema import check_schema, head_revision, upgrade
from db.states import EpisodePurpose
from minsub_core import episode_features
from orchestrator.features import FeatureSpace, FeatureStore

ENV, OTHER_ENV = "minsub/Test-v0", "minsub/Other-v0"
SPACE = FeatureSpace(
    components=("time", "effort", "precision", "out"),
    features=("time", "effort", "precision"),
    rate_components=frozenset({"effort"}),
    pad=True,
    scales=(2.0, 0.5, 4.0),
)


def _episode(
    model_id: int, seed_index: int, purpose: str = "selection", env_id: str = ENV, **over: Any
) -> dict[str, Any]:
    row = {
        "model_id": model_id,
        "env_id": env_id,
        "seed": 100 + seed_index,
        "seed_index": seed_index,
        "purpose": purpose,
        "length": 50,
        "horizon": 50,
        "env_return": -float(seed_index),
        "outcome": "time_limit",
        "costs": {"time": 1.0 + seed_index, "effort": 0.25 * seed_index, "precision": 3.0},
    }
    return {**row, **over}


# Model 1: a trained model (every component, out of seed order, a failed episode that the
# padding extends, report episodes, an extra evaluation env); model 2: a `features`
# demonstrator (F's components only, one with a null and an extra one); model 3: none.
EPISODES = [
    _episode(1, 2, costs={"time": 9.0, "effort": 1.5, "precision": 0.5, "out": 0.0}),
    _episode(1, 0, costs={"time": 3.0, "effort": 0.5, "precision": 2.0, "out": 1.0}),
    _episode(
        1,
        1,
        length=20,
        outcome="failure",
        env_return=-7.5,
        costs={"time": 2.0, "effort": 0.75, "precision": 1.0, "out": 4.0},
    ),
    _episode(1, 1, "report", costs={"time": 5.0, "effort": 2.0, "precision": 0.1, "out": 0.0}),
    _episode(1, 0, "report", costs={"time": 4.0, "effort": 1.0, "precision": 0.2, "out": 0.0}),
    _episode(1, 0, env_id=OTHER_ENV),
    _episode(2, 1, costs={"time": 6.0, "effort": 0.5, "precision": 1.5, "out": None}),
    _episode(2, 0, costs={"precision": 7.0, "time": 1.0, "effort": 0.125, "extra": 2.0}),
]

# What the update read before `episode_arrays` (the JSON rows by model, then seed index).
BEFORE = """
    SELECT model_id, seed_index, length, horizon, outcome, env_return, costs FROM episodes
    WHERE env_id = :env AND purpose = :purpose ORDER BY model_id, seed_index
"""


def _as_read_before(url: str, purpose: str) -> dict[int, dict[str, np.ndarray]]:
    """Per model, its episodes as the JSON rows gave them, and their features computed as
    `FeatureSpace.raw` did then (costs `row.get(f, nan)`)."""
    with make_engine(url).connect() as conn:
        rows = conn.execute(text(BEFORE), {"env": ENV, "purpose": purpose}).all()
    out: dict[int, dict[str, np.ndarray]] = {}
    for model_id in sorted({r[0] for r in rows}):
        mine = [r for r in rows if r[0] == model_id]
        costs = [r[6] if isinstance(r[6], dict) else json.loads(r[6]) for r in mine]
        lengths = np.array([r[2] for r in mine])
        failed = np.array([r[4] == "failure" for r in mine])
        raw = episode_features(
            np.array([[c.get(f, np.nan) for f in SPACE.features] for c in costs], dtype=float),
            lengths,
            failed,
            np.array([r[3] for r in mine]),
            np.array([f in SPACE.rate_components for f in SPACE.features]),
            pad=True,
        )
        out[model_id] = {
            "seed_index": np.array([r[1] for r in mine]),
            "lengths": lengths,
            "failed": failed,
            "returns": np.array([r[5] for r in mine]),
            "raw": raw,
        }
    return out


def _models(url: str, count: int) -> None:
    """Model rows written as schema 0001 to 0007 all have them (no ORM: it knows the head)."""
    models = table(
        "models",
        *(column(c) for c in ("id", "origin", "algo", "env_id", "seed", "timesteps")),
        *(column(c) for c in ("artifact_hash", "artifact_path", "created_at")),
        column("weights", JSON),
    )
    with make_engine(url).begin() as conn:
        conn.execute(
            insert(models),
            [
                {
                    "id": i,
                    "origin": "pool_init",
                    "algo": "ppo",
                    "env_id": ENV,
                    "weights": {},
                    "seed": i,
                    "timesteps": 1,
                    "artifact_hash": "x",
                    "artifact_path": "x",
                    "created_at": "2026-12-21 12:00:00",
                }
                for i in range(1, count + 1)
            ],
        )


def _check_reads_as_before(url: str) -> None:
    engine = make_engine(url)
    for purpose in EpisodePurpose:
        expected = _as_read_before(url, purpose)
        with session_scope(engine) as session:
            tables = episodes_of(session, [1, 2, 3], ENV, purpose=purpose).by_model()
            store = FeatureStore(SPACE, ENV, "trajectories")
            if purpose == EpisodePurpose.SELECTION:
                raw = store.raw(session, [1, 2])
                normalised = store.normalised(session, [1, 2])
            else:
                reports = store.report(session, [1, 2, 3])
                raw = {m: SPACE.raw(t) for m, (_, t) in reports.items()}
                normalised = {m: f for m, (f, _) in reports.items()}
        assert sorted(tables) == sorted(expected)
        for model_id, want in expected.items():
            got = tables[model_id]
            for name in ("seed_index", "lengths", "failed", "returns"):
                assert np.array_equal(getattr(got, name), want[name]), (model_id, name)
            assert np.array_equal(raw[model_id], want["raw"])
            assert np.array_equal(normalised[model_id], want["raw"] / np.array(SPACE.scales))


def test_a_database_at_0006_with_episodes_upgrades_and_reads_as_before(url: str) -> None:
    engine = make_engine(url)
    upgrade(engine, revision="0006")
    _models(url, 3)
    episodes = table(
        "episodes",
        *(column(c) for c in ("model_id", "env_id", "seed", "seed_index", "purpose")),
        *(column(c) for c in ("length", "horizon", "env_return", "outcome")),
        column("costs", JSON),
    )
    with engine.begin() as conn:  # as 0006 wrote them: one row per episode, nothing else
        conn.execute(insert(episodes), EPISODES)
    upgrade(engine)
    assert check_schema(engine) == head_revision()
    with session_scope(engine) as session:
        keys = session.execute(
            select(EpisodeArrays.model_id, EpisodeArrays.env_id, EpisodeArrays.purpose)
        ).all()
    assert sorted(keys) == [
        (1, OTHER_ENV, "selection"),
        (1, ENV, "report"),
        (1, ENV, "selection"),
        (2, ENV, "selection"),
    ]
    _check_reads_as_before(url)


def test_added_episodes_are_read_from_their_arrays_as_the_rows_say(url: str) -> None:
    engine = make_engine(url)
    upgrade(engine)
    _models(url, 3)
    with session_scope(engine) as session:
        add_episodes(session, EPISODES[:1] + EPISODES[3:])
    with session_scope(engine) as session:  # a later job adds to the same model and purpose
        add_episodes(session, EPISODES[1:3])
    with session_scope(engine) as session:
        counts = dict(
            session.execute(
                select(EpisodeArrays.purpose, EpisodeArrays.count).where(
                    EpisodeArrays.model_id == 1, EpisodeArrays.env_id == ENV
                )
            ).all()
        )
        one = episodes_of(session, [1], ENV)
    assert counts == {"selection": 3, "report": 2}
    assert one.seed_index.tolist() == [0, 1, 2]
    assert one.components == ("time", "effort", "precision", "out")
    assert one.failed.tolist() == [False, True, False]
    _check_reads_as_before(url)


def test_no_episodes_read_as_an_empty_table(url: str) -> None:
    engine = make_engine(url)
    upgrade(engine)
    _models(url, 1)
    with session_scope(engine) as session:
        add_episodes(session, [])
        empty = episodes_of(session, [1], ENV)
    assert len(empty) == 0 and empty.by_model() == {}


@pytest.mark.parametrize("ids", [[2, 1], [1]])
def test_episodes_are_by_model_then_seed_index(url: str, ids: list[int]) -> None:
    engine = make_engine(url)
    upgrade(engine)
    _models(url, 2)
    with session_scope(engine) as session:
        add_episodes(session, EPISODES)
        read = episodes_of(session, ids, ENV)
    stored = ((1, 0), (1, 1), (1, 2), (2, 0), (2, 1))
    assert read.model_ids.tolist() == [m for m, _ in stored if m in ids]
    assert read.seed_index.tolist() == [s for m, s in stored if m in ids]


def test_a_new_models_arrays_made_from_its_rows_are_those_read_back(url: str) -> None:
    # Ties of seed index (by row order), several envs and purposes, a null, a missing component,
    # non-finite costs (JSON stores them as nulls) and returns of -0.0 (`_episode`'s seed 0;
    # SQLite reads them back as 0.0).
    rows = [
        *EPISODES[:3],
        _episode(1, 1, costs={"time": float("inf"), "effort": float("nan"), "precision": None}),
        *EPISODES[3:6],
        _episode(1, 0, "report", costs={"time": -float("inf"), "effort": 2.0, "precision": 1.0}),
    ]
    engine = make_engine(url)
    upgrade(engine)
    _models(url, 2)
    with session_scope(engine) as session:
        add_episodes(session, rows)  # model 1: read back from its rows
        made = add_model_episodes(session, [{**r, "model_id": 2} for r in rows])
    with session_scope(engine) as session:
        arrays = {
            (a.model_id, a.env_id, a.purpose): [getattr(a, c.name) for c in COLUMNS]
            for a in session.scalars(select(EpisodeArrays))
        }
        assert {(m, e, p): v for (m, e, p), v in arrays.items() if m == 2} == {
            (2, e, p): v for (m, e, p), v in arrays.items() if m == 1
        }
        assert sorted(made) == sorted(k for k in arrays if k[0] == 2)
        for (model_id, env_id, purpose), episodes in made.items():
            read = episodes_of(session, [model_id], env_id, purpose=EpisodePurpose(purpose))
            for name in ("model_ids", "seed_index", "lengths", "horizons", "failed", "returns"):
                assert np.array_equal(getattr(episodes, name), getattr(read, name)), name
            assert episodes.components == read.components
            assert np.array_equal(episodes.costs, read.costs, equal_nan=True)


COLUMNS = [c for c in EpisodeArrays.__table__.columns if c.name not in ("id", "model_id")]


@pytest.mark.parametrize("add", [add_episodes, add_model_episodes])
def test_the_rows_and_the_arrays_hold_the_same_values_on_every_backend(url: str, add: Any) -> None:
    """A return of -0.0 is stored as 0.0 and a non-finite cost as a null, in the `episodes` row
    and in the arrays alike, whichever backend (PostgreSQL would keep the -0.0 SQLite cannot)."""
    engine = make_engine(url)
    upgrade(engine)
    _models(url, 1)
    odd = _episode(1, 0, env_return=-0.0, costs={"time": float("inf"), "effort": float("nan")})
    with session_scope(engine) as session:
        add(session, [odd])
    with session_scope(engine) as session:
        row = session.execute(select(Episode.env_return, Episode.costs)).one()
        arrays = episodes_of(session, [1], ENV)
    assert math.copysign(1.0, row.env_return) == 1.0
    assert math.copysign(1.0, float(arrays.returns[0])) == 1.0
    assert row.costs == {"time": None, "effort": None}
    assert np.isnan(arrays.cost_columns(["time", "effort"])).all()
