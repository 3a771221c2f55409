"""The second campaign's numbers (`results/second_campaign.py`) on the first campaign's committed
database, whose runs carry the same step names: the paired comparison is the runs' own results
seed by seed, and it gives the audit's figures."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
from sqlalchemy import select
from sqlalchemy.orm import Session

from db.engine import make_readonly_engine
from db.models import Iteration, Run
from results import second_campaign

DB = Path(__file__).resolve().parent.parent / "results" / "results.db"


@pytest.fixture(scope="module")
def numbers() -> dict[str, Any]:
    return second_campaign.second_campaign_numbers(make_readonly_engine(str(DB)))


@pytest.mark.slow  # 6 s of held-out summaries and bootstraps
def test_minsub_against_ppo_is_paired_on_the_runs_own_results(numbers: dict[str, Any]) -> None:
    engine = make_readonly_engine(str(DB))
    with Session(engine) as session:
        result = {r.name: r.result for r in session.scalars(select(Run)) if r.result}
    walker = numbers["against_minsub"]["comparisons"]["BipedalWalker-v3"]
    expected = [
        result[f"minsub/seed={s}"]["report_return_mean"]
        - result[f"ppo/seed={s}"]["report_return_mean"]
        for s in range(5)
    ]
    assert walker["ppo"]["seeds"] == [0, 1, 2, 3, 4]
    assert walker["ppo"]["differences"] == pytest.approx(expected)
    # The audit's figures: differences (56, 7, -40, 63, 9), Wilcoxon p 0.31.
    assert [round(d) for d in expected] == [56, 7, -40, 63, 9]
    assert walker["ppo"]["wilcoxon_p"] == pytest.approx(10 / 32)
    for comparison in walker.values():
        assert comparison["wilcoxon_p_holm"] >= comparison["wilcoxon_p"]
    assert numbers["against_minsub"]["family_size"]["BipedalWalker-v3"] == len(walker)


@pytest.mark.slow
def test_a_chains_last_checkpoint_and_the_budgets(numbers: dict[str, Any]) -> None:
    engine = make_readonly_engine(str(DB))
    arms = numbers["arms"]
    with Session(engine) as session:
        for seed, outcome in arms["ppo-last"]["per_seed"].items():
            run = session.scalars(select(Run).where(Run.name == f"ppo/seed={seed}")).one()
            last = session.scalars(
                select(Iteration.chosen_model_id)
                .where(Iteration.run_id == run.id)
                .order_by(Iteration.index.desc())
                .limit(1)
            ).one()
            assert outcome["model_id"] == last
            # Here 20 report episodes per checkpoint; the second campaign's chains have 100.
            expected = 100 if last == run.best_model_id else run.config["report_episodes"]
            assert outcome["report_episodes"] == expected
    ppo, minsub = arms["ppo"]["budget_per_seed"], arms["minsub"]["budget_per_seed"]
    for seed in ppo:
        # Plain PPO's learner trained what MinSub's pool and learners did, in whole rollouts.
        spent = minsub[seed]["pool_training_steps"] + minsub[seed]["learner_training_steps"]
        assert spent <= ppo[seed]["learner_training_steps"] < spent + 10 * 2048
        assert ppo[seed]["pool_training_steps"] == minsub[seed]["pool_training_steps"]
        assert ppo[seed]["report_episode_steps"] > 0 and ppo[seed]["worker_hours"] > 0
    # Control (b)'s weights were bought by the MinSub run of its seed: its source budget.
    final = arms["final-weights"]
    assert final["source_budget_per_seed"] == {s: minsub[s] for s in final["seeds"]}
    strength = numbers["pool_strength"]
    assert sorted(strength) == [0, 1, 2, 3, 4]
    assert [m["name"] for m in strength[0]] == [
        "default",
        "inverted-motor",
        "no-fall-penalty",
        "low-progress",
    ]


@pytest.mark.slow
def test_the_paired_figure_is_drawn(numbers: dict[str, Any], tmp_path: Path) -> None:
    path = second_campaign.plot_paired(numbers, tmp_path / "paired.png")
    assert path.stat().st_size > 10_000


@pytest.mark.slow  # three tiny runs and a clone
def test_the_clone_arm_is_the_clone_against_its_source_runs_r(tmp_path: Path) -> None:
    from db.engine import make_engine
    from orchestrator.loading import build_config
    from orchestrator.standalone import clone_reference
    from results.campaign import CLONE
    from tests.support import drive_inline, tiny_config

    url = f"sqlite:///{tmp_path / 'campaign.db'}"
    source, state = drive_inline(url, tiny_config(iterations=1, name="minsub/seed=0"), tmp_path)
    assert state == "done"
    done, _, _ = clone_reference(make_engine(url), source, tmp_path / "clone", episodes=3)
    base = tiny_config(iterations=1).model_dump(mode="json")
    demonstrator = {"name": CLONE, "kind": "sb3", "path": str(done.model)}
    demonstrator["vecnormalize"] = str(done.vecnormalize)
    vehicle = build_config(
        preset="smoke",
        overrides={**base, "name": "bc/seed=0", "pool": {"demonstrators": [demonstrator]}},
    )
    _, state = drive_inline(url, vehicle, tmp_path)
    assert state == "done"
    numbers = second_campaign.second_campaign_numbers(make_engine(url))
    clone, minsub = numbers["arms"]["bc"]["per_seed"][0], numbers["arms"]["minsub"]["per_seed"][0]
    assert clone["run"] == "bc/seed=0" and clone["model_id"] != minsub["model_id"]
    assert clone["report_episodes"] == minsub["report_episodes"]
    walker = numbers["against_minsub"]["comparisons"]["BipedalWalker-v3"]["bc"]
    assert walker["differences"] == pytest.approx([minsub["return"] - clone["return"]])
