"""Sequential selection through the coordinator (ALGORITHM.md 7.2), with the scripted dispatcher:
rounds stored as jobs, the episodes each decision used, a run interrupted inside a round and
resumed, the fixed setting deciding as before, and the committed campaign decided again."""

from __future__ import annotations

import shutil
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from sqlalchemy import select, text

from db.engine import make_engine, session_scope
from db.models import Iteration, Job, Model, Run
from db.schema import upgrade
from db.states import JobKind, JobState, RunState
from minsub_core import subdominance
from orchestrator.config import ExperimentConfig
from orchestrator.coordinator import Coordinator, create_run
from orchestrator.decisions import gather_evidence, plan_update
from orchestrator.evidence import Reference, confident_dominance
from orchestrator.features import FeatureStore
from orchestrator.recording import read_update_inputs
from orchestrator.seeding import eval_seeds
from orchestrator.summaries import run_status
from results.stop_rule import campaign_stops
from tests.orchestrator.scripted import Costs, Script, ScriptedDispatcher
from tests.support import final_state, tiny_config

ROOT = Path(__file__).resolve().parents[2]
FEATURES = ("time", "effort", "precision")
M, ROUND, CAP = 3, 3, 12
POOL = ((1.0, 0.5, 2.0), (2.0, 1.5, 1.0), (3.0, 1.0, 0.5))
CANDIDATES = {0: (0.8, 0.45, 0.6), 1: (0.8, 0.45, 0.6), 2: (5.0, 5.0, 5.0)}
"""raw costs by candidate slot: two alike and good, one far worse"""
NOISE = {0: 0.3, 1: 0.3, 2: 0.05}
SEQUENTIAL = {"round_episodes": ROUND, "max_episodes": CAP, "confidence": 0.9}


def scripted(
    candidates: dict[int, dict[int, tuple[float, ...]]], noise: dict[int, dict[int, float]]
) -> Script:
    """Costs by iteration and slot; each episode's a function of the model's job and the seed
    alone, so that a model's episode on a seed is the same whichever job evaluates it."""

    def script(kind: str, t: int, slot: int, seeds: tuple[int, ...]) -> list[Costs]:
        if kind == JobKind.POOL:
            return [dict(zip(FEATURES, POOL[slot], strict=True)) for _ in seeds]
        rows = []
        for seed in seeds:
            rng = np.random.default_rng([t, slot, seed])
            noisy = np.asarray(candidates[t][slot]) + rng.normal(0.0, noise[t][slot], size=3)
            rows.append(dict(zip(FEATURES, np.abs(noisy).tolist(), strict=True)))
        return rows

    return script


script = scripted({0: CANDIDATES, 1: CANDIDATES}, {0: NOISE, 1: NOISE})
CLEAR = {0: (0.3, 0.2, 0.3), 1: (5.0, 5.0, 5.0), 2: (5.0, 5.0, 5.0)}
"""slot 0 beats every novice on every feature on the means, the others lose to all"""


class Killed(BaseException):
    """The coordinator's process dies (as kill -9 would: nothing after it runs)."""


class DyingDispatcher(ScriptedDispatcher):
    """Dies on the wait after its `after`-th selection-round job was submitted."""

    def __init__(self, *args: Any, after: int, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.after = after

    def wait(self, timeout: float) -> Any:
        rounds = [s for s in self.submissions if s.kind == JobKind.SELECTION]
        if len(rounds) >= self.after:
            raise Killed
        return super().wait(timeout)


def _drive(url: str, run_id: int, storage: Path, dispatcher: ScriptedDispatcher) -> RunState:
    coordinator = Coordinator(
        make_engine(url), run_id, storage_root=storage, dispatcher=dispatcher, poll_interval=0
    )
    return coordinator.drive()


def _run(tmp_path: Path, name: str, costs: Script = script, **overrides: Any) -> tuple[str, int]:
    url = f"sqlite:///{tmp_path / f'{name}.db'}"
    engine = make_engine(url)
    upgrade(engine)
    config = tiny_config(candidates=3, iterations=2, eval_episodes=M, **overrides)
    run_id = create_run(engine, config, storage_root=tmp_path / name)
    dispatcher = ScriptedDispatcher(engine, costs, evaluations=costs)
    assert _drive(url, run_id, tmp_path / name, dispatcher) == RunState.DONE
    return url, run_id


def _iterations(url: str, run_id: int) -> list[Iteration]:
    with session_scope(make_engine(url)) as s:
        rows = s.scalars(select(Iteration).where(Iteration.run_id == run_id))
        return sorted(rows, key=lambda it: it.index)


def test_rounds_run_for_the_contenders_and_the_worse_one_leaves_at_once(tmp_path: Path) -> None:
    url, run_id = _run(tmp_path, "seq", selection=SEQUENTIAL)
    first = _iterations(url, run_id)[0]
    assert first.selection_episodes == {"0": CAP, "1": CAP, "2": M}
    engine = make_engine(url)
    with session_scope(engine) as s:
        rounds = list(
            s.scalars(
                select(Job).where(Job.kind == JobKind.SELECTION, Job.iteration == 0)
                .order_by(Job.slot)
            )
        )  # fmt: skip
        run = s.get(Run, run_id)
        assert run is not None
        scales = np.asarray(run.scales)
        decided = {
            row.candidate: (row.selection_episodes, row.rounds, row.chosen)
            for row in s.execute(
                text("SELECT * FROM selection_decisions WHERE run_id = :r AND iteration = 0"),
                {"r": run_id},
            )
        }
    # Rounds of 3 for the two alike (to 6, 9, 12), each on the seeds it lacked, in order.
    seeds = eval_seeds(0, CAP)
    assert [(r.state, tuple(r.spec["eval_seeds"])) for r in rounds] == [
        (JobState.DONE, seeds[n : n + ROUND]) for n in (3, 3, 6, 6, 9, 9)
    ]
    chosen = first.chosen_candidate
    assert decided[chosen][2] == 1 and {k: v[:2] for k, v in decided.items()} == {
        0: (CAP, 3),
        1: (CAP, 3),
        2: (M, 0),
    }
    # The chosen one is the lower J on all 12 paired episodes (R: the novices, every episode
    # alike; alpha_0 = 1, lambda 0.01).
    reference = np.asarray(POOL) / scales
    js = {
        slot: subdominance(
            np.mean([list(c.values()) for c in script("candidate", 0, slot, seeds)], axis=0)
            / scales,
            reference,
            np.ones(3),
            lam=0.01,
        )
        for slot in (0, 1)
    }
    assert abs(js[0] - js[1]) > 1e-6, "scenario: no tie"
    assert chosen == min(js, key=js.__getitem__)
    assert first.confident_gamma is not None and first.gamma is not None
    assert first.confident_gamma <= first.gamma


def test_a_gamma_of_one_on_the_means_gets_rounds_until_its_margins_hold(tmp_path: Path) -> None:
    """Iteration 0: slot 0 alone in contention after the first look, gamma 1 on its means, so
    it gets rounds until every margin holds at 90 %; iteration 1's two alike candidates run to
    the cap, and the incumbent (iteration 0's) is topped up to as many episodes to be compared
    with them on the same seeds."""
    costs = scripted({0: CLEAR, 1: CANDIDATES}, {0: {0: 0.08, 1: 0.01, 2: 0.01}, 1: NOISE})
    url, run_id = _run(tmp_path, "stop", costs, selection=SEQUENTIAL)
    first, second = _iterations(url, run_id)
    assert first.selection_episodes == {"0": M, "1": M, "2": M}
    assert first.gamma == 1.0 and first.chosen_candidate == 0
    judged = first.chosen_episodes
    assert judged is not None and M < judged <= CAP
    # What the rounds were for: at `judged` every margin holds, one look earlier not all did.
    engine = make_engine(url)
    with session_scope(engine) as s:
        run = s.get(Run, run_id)
        assert run is not None
        scales = np.asarray(run.scales)
        rounds = [
            (j.iteration, j.model_id, len(j.spec["eval_seeds"]))
            for j in s.scalars(select(Job).where(Job.kind == JobKind.SELECTION).order_by(Job.id))
        ]
    seeds = eval_seeds(0, CAP)
    own = np.array([list(c.values()) for c in costs("candidate", 0, 0, seeds)]) / scales
    rows = [Reference(np.tile(np.asarray(p) / scales, (M, 1))) for p in POOL]
    before, at = (
        confident_dominance(own[:n], rows, tol=0.01, confidence=0.9)
        for n in (judged - ROUND, judged)
    )
    assert before < 1.0 and at == 1.0
    assert first.confident_gamma == 1.0
    # Iteration 1 ran to the cap; the incumbent got the seeds it lacked, in that iteration.
    assert second.chosen_episodes == CAP
    incumbent = first.chosen_model_id
    topped = [n for t, model, n in rounds if t == 1 and model == incumbent]
    assert sum(topped) == CAP - judged


def test_a_run_killed_inside_a_round_resumes_to_the_same_decisions(tmp_path: Path) -> None:
    whole_url, whole_id = _run(tmp_path, "whole", selection=SEQUENTIAL)
    url = f"sqlite:///{tmp_path / 'killed.db'}"
    engine = make_engine(url)
    upgrade(engine)
    config = tiny_config(candidates=3, iterations=2, eval_episodes=M, selection=SEQUENTIAL)
    run_id = create_run(engine, config, storage_root=tmp_path / "killed")
    dying = DyingDispatcher(engine, script, evaluations=script, after=3, workers=1)
    with pytest.raises(Killed):
        _drive(url, run_id, tmp_path / "killed", dying)
    with session_scope(engine) as s:
        states = [j.state for j in s.scalars(select(Job).where(Job.kind == JobKind.SELECTION))]
    assert JobState.DONE in states and JobState.RUNNING in states, "killed inside a round"
    resumed = ScriptedDispatcher(engine, script, evaluations=script)
    assert _drive(url, run_id, tmp_path / "killed", resumed) == RunState.DONE
    assert final_state(url, run_id) == final_state(whole_url, whole_id)
    assert [it.selection_episodes for it in _iterations(url, run_id)] == [
        it.selection_episodes for it in _iterations(whole_url, whole_id)
    ]


def test_max_episodes_at_eval_episodes_decides_as_the_fixed_rule(tmp_path: Path) -> None:
    fixed_url, fixed_id = _run(tmp_path, "fixed")
    same_url, same_id = _run(tmp_path, "same", selection={"max_episodes": M, "round_episodes": 1})
    assert final_state(same_url, same_id) == final_state(fixed_url, fixed_id)
    for it in _iterations(same_url, same_id):
        assert it.confident_gamma is None
        assert it.selection_episodes == {"0": M, "1": M, "2": M}
    with session_scope(make_engine(same_url)) as s:
        assert not list(s.scalars(select(Job).where(Job.kind == JobKind.SELECTION)))


def test_the_committed_campaign_decides_again_as_it_did(tmp_path: Path) -> None:
    """Every updated iteration of results/results.db (stored under the fixed rule, before the
    contest existed) chooses the same learner, weights, alphas, gamma and best-so-far when its
    stored inputs go through today's `learner_contest` and `plan_update`. Two weights were
    stored with numpy's exp and log on an AVX-512 machine, one ulp from the C library's that
    the update uses on every CPU now (ALGORITHM.md section 8; test_core_weights.py)."""
    copy = tmp_path / "results.db"
    shutil.copy(ROOT / "results" / "results.db", copy)
    engine = make_engine(f"sqlite:///{copy}")
    checked = 0
    one_ulp_apart = []
    with session_scope(engine) as s:
        for run in s.scalars(select(Run).order_by(Run.id)):
            config = ExperimentConfig.model_validate(run.config)
            features = FeatureStore.of_run(run, config)
            for it in sorted(run.iterations, key=lambda i: i.index):
                if it.weights_next is None:
                    continue
                jobs = s.scalars(
                    select(Job).where(
                        Job.run_id == run.id, Job.kind == JobKind.CANDIDATE,
                        Job.iteration == it.index, Job.state == JobState.DONE,
                    ).order_by(Job.slot)
                )  # fmt: skip
                done = [j for j in jobs if j.model_id is not None]
                inputs = read_update_inputs(s, run.id, it.index, done, features, config)
                params = config.minsub.to_params()
                plan = plan_update(inputs, config, params, gather_evidence(inputs, config, params))
                assert plan.chosen.model_id == it.chosen_model_id, (run.name, it.index)
                w_next = plan.by_feature(plan.update.w_next)
                if w_next != it.weights_next:
                    one_ulp_apart.append((run.id, it.index))
                    np.testing.assert_array_max_ulp(
                        np.array(list(w_next.values())),
                        np.array([it.weights_next[name] for name in w_next]),
                        maxulp=1,
                    )
                assert plan.by_feature(plan.update.alpha_next) == it.alphas_next
                assert plan.chosen_dominance.gamma == it.gamma
                assert plan.best.model_id == it.best_model_id
                checked += 1
    assert checked >= 100, checked
    assert one_ulp_apart == [(5, 2), (24, 3)]


@pytest.mark.parametrize("final_wins", [True, False])
def test_the_final_retraining_result_is_the_better_of_its_learner_and_best_so_far(
    tmp_path: Path, final_wins: bool
) -> None:
    """After the last iteration (T = 1), two learners trained from scratch under the final
    weights (iteration 2); the better of them and the best-so-far model by gamma then J."""
    final = {0: (0.2, 0.1, 0.2) if final_wins else (6.0, 6.0, 6.0), 1: (7.0, 7.0, 7.0)}
    costs = scripted(
        {0: CANDIDATES, 1: CANDIDATES, 2: final}, {0: NOISE, 1: NOISE, 2: {0: 0.01, 1: 0.01}}
    )
    retrain = {"seeds": 2, "timesteps": 128}
    url, run_id = _run(tmp_path, "final", costs, final_retrain=retrain)
    last = _iterations(url, run_id)[-1]
    with session_scope(make_engine(url)) as s:
        run = s.get(Run, run_id)
        assert run is not None and run.result is not None and run.final_choice is not None
        jobs = list(s.scalars(select(Job).where(Job.run_id == run_id).order_by(Job.id)))
        learners = [j for j in jobs if j.kind == JobKind.FINAL]
        result_reports = [j for j in jobs if j.kind == JobKind.REPORT and j.iteration == 2]
        row = s.execute(
            text("SELECT result_kind, result_model_id FROM run_results WHERE run_id = :r"),
            {"r": run_id},
        ).one()
        trained = list(s.scalars(select(Model).where(Model.run_id == run_id)))
        steps = sum(m.timesteps for m in trained if m.origin == "final_retrain")
        status = run_status(s, run_id)
    # The run's steps: its novices', its candidates' and its final learners'.
    assert status["env_steps"] == sum(m.timesteps for m in trained) > steps
    assert status["result"]["kind"] == status["result_kind"]
    assert [(j.iteration, j.slot, j.state) for j in learners] == [
        (2, 0, JobState.DONE),
        (2, 1, JobState.DONE),
    ]
    # From scratch, under the last update's weights, at the configured budget.
    assert all(j.spec["parent_model_id"] is None for j in learners)
    assert all(j.spec["timesteps"] == 128 for j in learners) and steps == 256
    assert {k: learners[0].spec["weights"][k] for k in FEATURES} == last.weights_next
    winner = learners[0].model_id if final_wins else last.best_model_id
    kind = "final_retrain" if final_wins else "best_so_far"
    assert (run.best_model_id, run.result_kind, run.result["kind"]) == (winner, kind, kind)
    assert tuple(row) == (kind, winner)
    assert run.final_choice["learner"] == learners[0].model_id
    assert run.result["iteration"] == (2 if final_wins else last.best_iteration)
    # The result's report: every final report seed for a new learner, the rest for the
    # best-so-far model (its iteration's report has the first ones).
    seeds = sum(len(j.spec["eval_seeds"]) for j in result_reports)
    assert seeds == (4 if final_wins else 4 - 2)
    assert all(j.spec["parent_model_id"] == winner for j in result_reports)
    assert run.result["report_episodes"] == 4


def test_no_early_stop_of_the_committed_campaign_holds_at_the_confidence(tmp_path: Path) -> None:
    """docs/DESIGN-NOTES.md: six runs of results/results.db stopped early on gamma 1 for
    `patience` iterations; counted at 0.9 or 0.95 on the same stored episodes, none would."""
    copy = tmp_path / "results.db"
    shutil.copy(ROOT / "results" / "results.db", copy)
    with session_scope(make_engine(f"sqlite:///{copy}")) as s:
        stops = campaign_stops(s, (0.9, 0.95))
    early = {
        r.name: r.stop(r.gammas)
        for r in stops
        if (t := r.stop(r.gammas)) is not None and t < r.iterations - 1
    }
    assert early == {
        "minsub/seed=4": 3,
        "frozen/seed=1": 1,
        "frozen/seed=2": 3,
        "experts/seed=1": 1,
        "minsub-s4/seed=1": 1,
        "minsub-s4/seed=2": 2,
    }
    for run in stops:
        assert all(run.stop(g) is None for g in run.confident.values()), run.name
        for level in (0.9, 0.95):
            assert all(c <= g for c, g in zip(run.confident[level], run.gammas, strict=True))
