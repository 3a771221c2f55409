"""The committed results: `results/figures.py` runs on the committed database
(`results/results.db`, a `db export` of the campaign's) and gives exactly the committed numbers
of docs/data/results.json, which docs/RESULTS.md quotes."""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path
from types import ModuleType

import pytest
from sqlalchemy import select, text
from sqlalchemy.orm import Session

from db.engine import make_readonly_engine
from db.models import Job, Run
from orchestrator.features import FeatureStore
from orchestrator.recording import held_out_result

REPO = Path(__file__).resolve().parent.parent
DB = REPO / "results" / "results.db"
SECOND_DB = REPO / "results" / "second.db"


def _figures() -> ModuleType:
    spec = importlib.util.spec_from_file_location("figures", REPO / "results" / "figures.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules["figures"] = module  # dataclasses look their module up there
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def numbers() -> dict:
    """The committed numbers (docs/data/results.json): the slow test below proves them equal to
    what `figures.campaign_numbers` recomputes from the database (10 s of bootstraps)."""
    committed: dict = json.loads((REPO / "docs" / "data" / "results.json").read_text())
    return committed


@pytest.mark.slow  # recomputes every figure of the campaign (bootstraps)
def test_the_committed_numbers_are_the_committed_databases(numbers: dict) -> None:
    recomputed = _figures().campaign_numbers(make_readonly_engine(str(DB)))
    assert json.loads(json.dumps(recomputed, default=str)) == numbers
    assert "minsub/seed=0" in numbers["runs"]


def test_each_result_recomputed_from_the_episodes_is_the_stored_one(numbers: dict) -> None:
    figures = _figures()
    with Session(make_readonly_engine(str(DB))) as session:
        for name, stored in figures.done_runs(session).items():
            run: Run = stored.run
            best = next(it for it in run.iterations if it.chosen_model_id == run.best_model_id)
            again = held_out_result(
                session,
                run.best_model_id,
                run_id=run.id,
                config=stored.config,
                features=FeatureStore.of_run(run, stored.config),
                iteration=best.index,
                selection_gamma=best.gamma,
            )
            assert again == run.result == numbers["runs"][name]["result"], name


def test_the_figures_are_drawn(numbers: dict, tmp_path: Path) -> None:
    written = _figures().plot_all(numbers, tmp_path)
    assert [p.name for p in written] == [
        "results_curves.png",
        "results_per_seed.png",
        "results_variance.png",
    ]
    assert all(p.stat().st_size > 10_000 for p in written)


SINGLE_RUNS = {
    # database: (preset, learner, result iteration, held-out gamma, return, round jobs)
    "quick-sequential.db": ("quick", "ppo", 4, 0.75, 291.0, 63),
    "td3.db": ("td3", "td3", 2, 0.75, 289.1, 6),
}
"""The single runs docs/RESULTS.md and the README quote, each a `db export` of its own database."""


@pytest.mark.parametrize("name", SINGLE_RUNS)
def test_a_committed_single_run_holds_what_the_docs_quote(name: str) -> None:
    from orchestrator.summaries import run_status

    preset, algo, iteration, gamma, ret, rounds = SINGLE_RUNS[name]
    engine = make_readonly_engine(str(REPO / "results" / name))
    with Session(engine) as session:
        status = run_status(session, 1)
        jobs = list(session.scalars(select(Job).where(Job.run_id == 1)))
    assert (status["name"], status["state"]) == (preset, "done")
    assert {j.spec["algo"] for j in jobs if j.kind == "candidate"} == {algo}
    result = status["result"]
    assert result["iteration"] == iteration and result["report_episodes"] == 100
    assert (round(result["report_gamma"], 2), round(result["report_return_mean"], 1)) == (
        gamma,
        ret,
    )
    assert sum(j.kind == "selection" for j in jobs) == rounds


def test_the_audits_three_wordings_as_corrected(numbers: dict) -> None:
    """The three wordings an audit of the campaign found wrong, as docs/RESULTS.md and the README
    now say them."""
    runs = numbers["runs"]
    walker = {n: r["result"]["report_return_mean"] for n, r in runs.items() if r["result"]}
    # "every novice-pool MinSub result with S = 2 is below 284; with S = 4 seed 0's reaches 286.5"
    assert max(v for n, v in walker.items() if n.startswith("minsub/")) < 284
    assert round(walker["minsub-s4/seed=0"], 1) == 286.5
    # Seed 1's strict gamma of 0.75 is an exact tie on falls with a novice (9 falls in 100 each).
    seed1 = runs["minsub/seed=1"]["result"]
    assert (seed1["report_gamma"], seed1["report_gamma_strict"]) == (1.0, 0.75)
    assert seed1["margins"]["fall"] == 0.0 and seed1["report_fall_rate"] == 0.09
    # Hardcore: every mean return negative; single episodes reach +58.1; none reaches the end.
    assert all(r["hardcore"]["report_return_mean"] < 0 for r in runs.values() if r.get("hardcore"))
    with make_readonly_engine(str(DB)).connect() as c:
        best, n, ends = c.execute(
            text(
                "SELECT max(env_return), count(*), sum(outcome = 'success') FROM episodes "
                "WHERE env_id = 'BipedalWalkerHardcore-v3' AND purpose = 'report'"
            )
        ).one()
    assert (round(best, 1), n, ends) == (58.1, 14_140, 0)


@pytest.fixture(scope="module")
def second() -> dict:
    """The second campaign's committed numbers (docs/data/second_campaign.json)."""
    committed: dict = json.loads((REPO / "docs" / "data" / "second_campaign.json").read_text())
    return committed


@pytest.mark.slow  # the held-out summaries and bootstraps of every arm
def test_the_second_campaigns_numbers_are_its_committed_database(second: dict) -> None:
    from results import second_campaign

    recomputed = second_campaign.second_campaign_numbers(make_readonly_engine(str(SECOND_DB)))
    assert json.loads(json.dumps(recomputed, default=str)) == second


def _paired(c: dict) -> str:
    return f"{c['mean']:+.1f} [{c['ci95'][0]:+.1f}, {c['ci95'][1]:+.1f}]"


def test_the_docs_quote_the_second_campaigns_paired_figures(second: dict) -> None:
    """docs/RESULTS.md's table and the README's headline say what the committed numbers say:
    MinSub against plain PPO at equal steps, its last checkpoint and the iteration-0 learner."""
    results = (REPO / "docs" / "RESULTS.md").read_text()
    readme = (REPO / "README.md").read_text()
    walker = second["against_minsub"]["comparisons"]["BipedalWalker-v3"]
    for arm in ("ppo", "ppo-last", "ppo-best-return", "iteration-0"):
        c = walker[arm]
        assert c["n"] == 5
        per_seed = " ".join(f"{x:+.0f}" for x in c["differences"])
        assert f"| BipedalWalker-v3 | {arm} | 5 | {_paired(c)} | {per_seed} |" in results
    ppo = walker["ppo"]
    assert f"+{ppo['mean']:.1f} return on average" in readme
    assert f"{ppo['ci95'][0]:.1f} to +{ppo['ci95'][1]:.1f}" in readme
    assert f"Wilcoxon p {ppo['wilcoxon_p']:.2f}" in readme and ppo["wilcoxon_p"] > 0.05
    assert ppo["seeds_needed"] == 23 and "about 23 seeds" in readme
    for arm in ("ppo-last", "iteration-0"):  # higher on every seed: the smallest p of 5 seeds
        assert min(walker[arm]["differences"]) > 0 and walker[arm]["wilcoxon_p"] == 0.0625


def test_the_docs_hold_every_row_of_the_second_campaigns_tables(second: dict) -> None:
    """Every paired comparison (both envs, every arm done so far) and every arm's IQM and budget
    row, as `second_campaign.markdown_rows` renders the committed numbers, is in RESULTS.md; and
    the README quotes the final-weights control as the numbers have it."""
    from results import second_campaign

    results = (REPO / "docs" / "RESULTS.md").read_text()
    rows = second_campaign.markdown_rows(second)
    walker = second["against_minsub"]["comparisons"]["BipedalWalker-v3"]
    assert len(rows["paired"]) == 2 * len(walker)
    for row in [*rows["paired"], *rows["arms"], *rows["per_seed"]]:
        assert row in results, row
    section = results.split("### First figures", 1)[1].split("\n## ", 1)[0]
    quoted_pairs = [
        line
        for line in section.splitlines()
        if line.startswith(("| BipedalWalker-v3 | ", "| Hardcore, zero-shot | "))
    ]
    assert quoted_pairs == rows["paired"]  # no row left over from an earlier state
    final = second["arms"]["final-weights"]["per_seed"]
    minsub = second["arms"]["minsub"]["per_seed"]
    readme = " ".join((REPO / "README.md").read_text().split())
    quoted = (
        f"{final['0']['return']:.1f} and {final['1']['return']:.1f} against "
        f"{minsub['0']['return']:.1f} and {minsub['1']['return']:.1f}"
    )
    assert quoted in readme and f"(return {final['2']['return']:.1f})" in readme


def test_the_docs_quote_plain_td3_against_the_td3_preset(second: dict) -> None:
    """One seed each: the difference, its three forms of plain TD3 (the rule's pick, the last
    checkpoint, the best by selection return), each on its 100 report episodes, as the docs say."""
    results = " ".join((REPO / "docs" / "RESULTS.md").read_text().split())
    readme = " ".join((REPO / "README.md").read_text().split())
    pairs = second["td3_against_plain_td3"]
    for pair in pairs.values():
        for env in ("BipedalWalker-v3", "BipedalWalkerHardcore-v3"):
            assert pair[env]["n"] == 1 and pair[env]["seeds"] == [0]
    pick = pairs["td3-plain"]
    walker, hardcore = pick["BipedalWalker-v3"]["mean"], pick["BipedalWalkerHardcore-v3"]["mean"]
    assert f"+{walker:.1f}** on BipedalWalker-v3 and +{hardcore:.1f}" in results
    assert f"+{walker:.1f} for MinSub" in readme
    last = pairs["td3-plain-last"]
    assert f"+{last['BipedalWalker-v3']['mean']:.1f} and +" in results
    arms = second["arms"]
    for arm in ("td3-plain", "td3-plain-last", "td3-plain-best-return"):
        assert arms[arm]["per_seed"]["0"]["report_episodes"] == 100
    plain, stands = arms["td3-plain"]["per_seed"]["0"], arms["td3-plain-last"]["per_seed"]["0"]
    assert plain["model_id"] == arms["td3-plain-best-return"]["per_seed"]["0"]["model_id"]
    assert f"returns {plain['return']:.1f}" in readme and f"({stands['return']:.1f})" in readme
    assert f"return {plain['return']:.1f} ({plain['return_ci95'][0]:.1f} to" in results
