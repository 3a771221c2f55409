"""`plot --pareto` and the extra evaluation envs in `status` and `plot`, on scripted runs.

Each run is driven by the real coordinator with the `ScriptedDispatcher` (no training: a run
takes a fraction of a second); every episode succeeds on the run's env, so a model's normalised
features are its costs over the run's scales. What the commands show is compared with values
computed here from the `episodes` table itself (sqlite3 and json, none of the code under test).
"""

from __future__ import annotations

import dataclasses
import json
import sqlite3
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import matplotlib.pyplot as plt
import numpy as np
import pytest
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.patches import Rectangle
from typer.testing import CliRunner

from cli.app import app
from cli.console import console
from cli.plots import (
    BEATS_R_LABEL,
    COST_AXIS,
    LEARNER_LABEL,
    REFERENCE_LABEL,
    pareto_figure,
    run_figure,
)
from db.engine import make_engine, session_scope
from db.schema import upgrade
from db.states import RunState
from orchestrator.coordinator import Coordinator, create_run
from orchestrator.summaries import (
    IterationStatus,
    RunStatus,
    candidate_features,
    pareto_points,
    pool_at,
    run_status,
)
from tests.extra_env import WIDE_CURSOR, register_wide_cursor
from tests.orchestrator.scripted import Costs, ScriptedDispatcher
from tests.support import tiny_config
from workers.training import TaskOutcome

runner = CliRunner()
FEATURES = ["time", "effort", "precision"]
CURSOR = "minsub/CursorPointing-v0"


def selection_costs(kind: str, t: int, slot: int, seeds: tuple[int, ...]) -> list[Costs]:
    """Costs that differ by model and by seed (so that which episodes are read matters)."""
    return [
        {
            "time": 1.0 + 0.4 * slot + 0.2 * (t + 1) + 0.1 * (seed % 5),
            "effort": 2.0 + 0.3 * ((seed * 7 + slot) % 11) + 0.5 * (slot == 1),
            "precision": 1.0 + 0.3 * ((seed * 3 + t + 2 * slot) % 7),
        }
        for seed in seeds
    ]


def report_costs(kind: str, t: int, slot: int, seeds: tuple[int, ...]) -> list[Costs]:
    """A report job's costs: unlike its model's selection episodes."""
    return [
        {c: v * (1.5 + 0.1 * (seed % 3)) for c, v in costs.items()}
        for seed, costs in zip(seeds, selection_costs(kind, t, slot + 3, seeds), strict=True)
    ]


class HarderOnTheWideEnv(ScriptedDispatcher):
    """On the extra env, a lower return than on the run's env, and a failure on every odd seed:
    the extra env's figures are then told apart from the run's env's, and the fall rate is
    neither 0 nor 1."""

    def wait(self, timeout: float) -> list[TaskOutcome]:
        return [self._harder(outcome) for outcome in super().wait(timeout)]

    @staticmethod
    def _harder(outcome: TaskOutcome) -> TaskOutcome:
        if outcome.result is None:
            return outcome
        episodes = tuple(
            dataclasses.replace(
                e,
                env_return=e.env_return - 1.0 - e.seed % 3,
                outcome="failure" if e.seed % 2 else e.outcome,
            )
            if e.env_id == WIDE_CURSOR
            else e
            for e in outcome.result.episodes
        )
        return dataclasses.replace(
            outcome, result=dataclasses.replace(outcome.result, episodes=episodes)
        )


def scripted_run(folder: Path, **overrides: Any) -> str:
    """The database path of one finished scripted run of the tiny config with `overrides`."""
    engine = make_engine(f"sqlite:///{folder / 'minsub.db'}")
    upgrade(engine)
    run_id = create_run(engine, tiny_config(**overrides))
    dispatcher = HarderOnTheWideEnv(engine, selection_costs, report=report_costs)
    coordinator = Coordinator(
        engine, run_id, storage_root=folder / "runs", dispatcher=dispatcher, poll_interval=0
    )
    assert coordinator.drive() == RunState.DONE
    return str(folder / "minsub.db")


@pytest.fixture(scope="module")
def plain_run(tmp_path_factory: pytest.TempPathFactory) -> str:
    """No extra env; report episodes for every learner."""
    return scripted_run(tmp_path_factory.mktemp("plain"))


@pytest.fixture(scope="module")
def wide_run(tmp_path_factory: pytest.TempPathFactory) -> str:
    register_wide_cursor()
    return scripted_run(tmp_path_factory.mktemp("wide"), extra_eval_envs=[WIDE_CURSOR])


@pytest.fixture(autouse=True)
def wide_console() -> None:
    console.width = 250


@pytest.fixture(autouse=True)
def no_figure_left_open() -> Iterator[None]:
    yield
    plt.close("all")


def invoke(*args: str) -> tuple[int, str]:
    result = runner.invoke(app, list(args))
    return result.exit_code, result.output + (result.stderr if result.stderr_bytes else "")


# What the episodes table holds, read without the code under test -------------------------------


def episodes(db: str, model: int, env_id: str, purpose: str) -> list[tuple[int, float, str, dict]]:
    """(seed index, return, outcome, costs) of a model's episodes, by seed index."""
    with sqlite3.connect(db) as conn:
        rows = conn.execute(
            "SELECT seed_index, env_return, outcome, costs FROM episodes "
            "WHERE model_id = ? AND env_id = ? AND purpose = ? ORDER BY seed_index",
            (model, env_id, purpose),
        ).fetchall()
    return [(i, r, o, json.loads(c)) for i, r, o, c in rows]


def mean_features(db: str, model: int, purpose: str, first: int) -> dict[str, float]:
    """A model's mean normalised costs on the run's env over its first `first` episodes."""
    with sqlite3.connect(db) as conn:
        scales = json.loads(conn.execute("SELECT scales FROM runs WHERE id = 1").fetchone()[0])
    rows = [costs for i, _, _, costs in episodes(db, model, CURSOR, purpose) if i < first]
    assert len(rows) == first
    return {
        f: float(np.mean([c[f] for c in rows])) / s for f, s in zip(FEATURES, scales, strict=True)
    }


def figures_on(db: str, model: int, env_id: str, purpose: str) -> dict[str, Any]:
    rows = episodes(db, model, env_id, purpose)
    return {
        "purpose": purpose,
        "episodes": len(rows),
        "return_mean": pytest.approx(float(np.mean([r for _, r, _, _ in rows]))),
        "fall_rate": pytest.approx(float(np.mean([o == "failure" for _, _, o, _ in rows]))),
    }


def stored(db: str, query: str) -> list[tuple[Any, ...]]:
    with sqlite3.connect(db) as conn:
        return conn.execute(query).fetchall()


def reference_models(db: str) -> list[int]:
    """R's models in member order."""
    query = (
        "SELECT model_id FROM pool_events WHERE run_id = 1 AND iteration = -1 "
        "AND event = 'join' ORDER BY member_rank"
    )
    return [m for (m,) in stored(db, query)]


def chosen_models(db: str) -> list[int]:
    query = 'SELECT chosen_model_id FROM iterations WHERE run_id = 1 ORDER BY "index"'
    return [m for (m,) in stored(db, query)]


def pareto_of(db: str) -> tuple[dict[str, Any], Figure]:
    with session_scope(make_engine(f"sqlite:///{db}")) as session:
        points = pareto_points(session, 1)
    return points, pareto_figure(points)


def scatter(ax: Axes, label: str) -> np.ndarray:
    """The points of the scatter labelled `label` in `ax`."""
    (collection,) = [c for c in ax.collections if c.get_label() == label]
    return np.asarray(collection.get_offsets())


# --pareto ---------------------------------------------------------------------------------------

PAIRS = [("time", "effort"), ("time", "precision"), ("effort", "precision")]


def test_pareto_has_a_panel_per_pair_with_R_and_the_learners_on_held_out_means(
    plain_run: str,
) -> None:
    points, fig = pareto_of(plain_run)
    config = tiny_config()
    # Every learner has `report_episodes` report episodes, R and the result more: all are
    # compared over the first `report_episodes`, the seeds they share.
    assert points["episodes"] == "report"
    assert points["episode_count"] == config.report_episodes
    assert f"mean over {config.report_episodes} held-out report episodes" in fig.get_suptitle()
    n = config.report_episodes
    r_means = [mean_features(plain_run, m, "report", n) for m in reference_models(plain_run)]
    learner_means = [mean_features(plain_run, m, "report", n) for m in chosen_models(plain_run)]
    # Not vacuous: these means are neither the stored selection ones nor those over all of R's
    # report episodes.
    first = points["reference"][0]["model"]
    ((selection,),) = stored(plain_run, f"SELECT features FROM models WHERE id = {first}")
    assert json.loads(selection)["time"] != pytest.approx(r_means[0]["time"])
    every = mean_features(plain_run, first, "report", config.final_report_episodes)
    assert every["time"] != pytest.approx(r_means[0]["time"])
    assert len(fig.axes) == len(PAIRS)
    for ax, (x, y) in zip(fig.axes, PAIRS, strict=True):
        assert ax.get_xlabel() == f"{x}: {COST_AXIS}" and ax.get_ylabel() == f"{y}: {COST_AXIS}"
        assert "lower is better" in ax.get_xlabel()
        expected_r = [[m[x], m[y]] for m in r_means]
        np.testing.assert_allclose(scatter(ax, REFERENCE_LABEL), expected_r, rtol=1e-12)
        np.testing.assert_allclose(
            scatter(ax, LEARNER_LABEL), [[m[x], m[y]] for m in learner_means], rtol=1e-12
        )
        # The shading: where a learner beats every member of R on both, gamma's slack included.
        (shade,) = [p for p in ax.patches if p.get_label() == BEATS_R_LABEL]
        assert isinstance(shade, Rectangle)
        corner = np.array(expected_r).min(axis=0) + config.minsub.dominance_tol
        np.testing.assert_allclose(
            [shade.get_x() + shade.get_width(), shade.get_y() + shade.get_height()], corner
        )
        assert [t.get_text() for t in ax.texts if t.get_text().startswith("t=")] == [
            "t=0",
            "t=1",
            "t=2",
        ]


def test_pareto_without_learner_reports_shows_the_stored_selection_features(
    tmp_path: Path,
) -> None:
    db = scripted_run(tmp_path, report_episodes=0)
    points, fig = pareto_of(db)
    assert points["episodes"] == "selection"
    assert "selection episodes" in fig.get_suptitle()
    stored_features = [
        json.loads(f)
        for (f,) in stored(
            db,
            "SELECT m.features FROM pool_events e JOIN models m ON m.id = e.model_id "
            "WHERE e.iteration = -1 ORDER BY e.member_rank",
        )
    ]
    for ax, (x, y) in zip(fig.axes, PAIRS, strict=True):
        np.testing.assert_allclose(
            scatter(ax, REFERENCE_LABEL), [[f[x], f[y]] for f in stored_features], rtol=1e-12
        )


def test_plot_pareto_writes_the_figure(plain_run: str, tmp_path: Path) -> None:
    out = tmp_path / "pareto.png"
    code, text = invoke("plot", "1", "--pareto", "-o", str(out), "--db", plain_run)
    assert code == 0, text
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_pareto_of_a_run_with_one_feature_exits_2(tmp_path: Path) -> None:
    db = scripted_run(tmp_path, features=["time"])
    out = tmp_path / "pareto.png"
    code, text = invoke("plot", "1", "--pareto", "-o", str(out), "--db", db)
    assert code == 2, text
    assert "--pareto plots pairs of features: run 1 has one (time)" in text
    assert not out.exists()


# Extra evaluation envs --------------------------------------------------------------------------


def test_status_json_has_each_models_figures_on_the_extra_env(wide_run: str) -> None:
    code, out = invoke("status", "1", "--json", "--db", wide_run)
    assert code == 0, out
    data = json.loads(out)
    assert data["extra_eval_envs"] == [WIDE_CURSOR]
    # the chosen learners on their selection episodes
    chosen = chosen_models(wide_run)
    assert [it["chosen_model"] for it in data["iterations"]] == chosen
    for it, model in zip(data["iterations"], chosen, strict=True):
        assert it["extra_envs"] == {
            WIDE_CURSOR: figures_on(wide_run, model, WIDE_CURSOR, "selection")
        }
    # R and the result on their held-out report episodes
    assert [m["model"] for m in data["pool"]] == reference_models(wide_run)
    for member in data["pool"]:
        expected = figures_on(wide_run, member["model"], WIDE_CURSOR, "report")
        assert member["extra_envs"] == {WIDE_CURSOR: expected}
    result = data["result"]
    expected = figures_on(wide_run, result["model"], WIDE_CURSOR, "report")
    assert result["extra_envs"] == {WIDE_CURSOR: expected}
    assert result["extra_envs"][WIDE_CURSOR]["episodes"] == tiny_config().final_report_episodes
    # Not vacuous: falls happen on the extra env only, and its return differs from the env's.
    rates = {it["extra_envs"][WIDE_CURSOR]["fall_rate"] for it in data["iterations"]}
    assert rates - {0.0, 1.0}
    assert result["extra_envs"][WIDE_CURSOR]["return_mean"] < result["report_return_mean"]


def test_status_shows_a_table_per_extra_env(wide_run: str) -> None:
    code, out = invoke("status", "1", "--db", wide_run)
    assert code == 0, out
    section = out.split(f"on extra evaluation env {WIDE_CURSOR}\n", 1)[1].splitlines()
    assert section[0].split() == ["model", "of", "model", "episodes", "return", "fall", "rate"]
    rows = [line.split() for line in section[1:8]]
    chosen, members = chosen_models(wide_run), reference_models(wide_run)
    assert [r[:3] for r in rows[:3]] == [
        ["iteration", str(t), str(m)] for t, m in enumerate(chosen)
    ]
    assert [r[3:5] for r in rows[:3]] == [["3", "sel."]] * 3
    assert [r[0] for r in rows[3:6]] == ["R:"] * 3 and [r[2] for r in rows[3:6]] == [
        str(m) for m in members
    ]
    assert rows[6][0] == "result" and rows[6][2:4] == ["4", "held-out"]
    outcomes = [o for _, _, o, _ in episodes(wide_run, chosen[0], WIDE_CURSOR, "selection")]
    assert float(rows[0][-1]) == pytest.approx(outcomes.count("failure") / 3, abs=5e-4)


def test_plot_has_a_return_panel_per_extra_env(wide_run: str, tmp_path: Path) -> None:
    with session_scope(make_engine(f"sqlite:///{wide_run}")) as session:
        status = run_status(session, 1)
        fig = run_figure(status, candidate_features(session, 1), reference=pool_at(session, 1, -1))
    titles = [ax.get_title() for ax in fig.axes]
    assert titles == [
        *(f"{f} (cost / s)" for f in FEATURES),
        "return",
        f"return on {WIDE_CURSOR}",
        "gamma",
    ]
    panel = fig.axes[4]
    (learner,) = [line for line in panel.lines if line.get_label() == "chosen learner"]
    expected = [
        figures_on(wide_run, m, WIDE_CURSOR, "selection")["return_mean"]
        for m in chosen_models(wide_run)
    ]
    assert list(np.asarray(learner.get_ydata())) == expected
    dotted = [line for line in panel.lines if line.get_linestyle() == ":"]
    assert [np.asarray(line.get_ydata())[0] for line in dotted] == [
        figures_on(wide_run, m, WIDE_CURSOR, "report")["return_mean"]
        for m in reference_models(wide_run)
    ]
    assert dotted[0].get_label() == f"{REFERENCE_LABEL} (held-out)"
    out = tmp_path / "run.png"
    code, text = invoke("plot", "1", "-o", str(out), "--db", wide_run)
    assert code == 0 and out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", text


def test_a_run_without_extra_envs_shows_none(plain_run: str) -> None:
    code, out = invoke("status", "1", "--json", "--db", plain_run)
    assert code == 0, out
    data = json.loads(out)
    assert "extra_eval_envs" not in data and "extra_envs" not in out
    assert all("extra_envs" not in it for it in data["iterations"])
    assert all("extra_envs" not in m for m in data["pool"]) and "extra_envs" not in data["result"]
    code, table = invoke("status", "1", "--db", plain_run)
    assert code == 0 and "extra evaluation env" not in table
    code, csv = invoke("status", "1", "--format", "csv", "--db", plain_run)
    assert code == 0 and "extra_envs" not in csv.splitlines()[0]
    with session_scope(make_engine(f"sqlite:///{plain_run}")) as session:
        fig = run_figure(
            run_status(session, 1),
            candidate_features(session, 1),
            reference=pool_at(session, 1, -1),
        )
    assert [ax.get_title() for ax in fig.axes] == [
        *(f"{f} (cost / s)" for f in FEATURES),
        "return",
        "gamma",
    ]


def test_the_status_object_has_the_keys_its_types_name(wide_run: str) -> None:
    """`summaries.RunStatus` and `IterationStatus` (what mypy checks the readers against) name
    exactly the keys `run_status` gives, the extra envs' included in a run that has them."""
    with session_scope(make_engine(f"sqlite:///{wide_run}")) as session:
        status = run_status(session, 1)
    every = RunStatus.__required_keys__ | RunStatus.__optional_keys__
    assert RunStatus.__required_keys__ <= set(status) <= every and "extra_eval_envs" in status
    for it in status["iterations"]:
        keys = IterationStatus.__required_keys__ | IterationStatus.__optional_keys__
        assert set(it) == keys
