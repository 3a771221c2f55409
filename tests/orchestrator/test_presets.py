"""The smoke preset, a newcomer's first run, shows the method working and not only the loop: the
learner beats part of its novice pool on every feature (issue 13: it ended with gamma 0 in every
iteration).

The run itself is the README's first walkthrough command, which `tests/test_readme.py` runs on Ray
and checks with `check_the_smoke_run` below: one smoke run for both (ALGORITHM.md section 8: a
Ray run makes the same trainings as one driven in-process)."""

from __future__ import annotations

from typing import Any

from db.engine import make_engine, session_scope
from orchestrator.loading import build_config
from orchestrator.summaries import run_status


def test_the_smoke_preset_reports_on_held_out_episodes_and_decides_sequentially() -> None:
    config = build_config(preset="smoke")
    assert (config.report_episodes, config.final_report_episodes) == (3, 20)
    rule = config.selection_rule()
    assert rule.sequential and (rule.first, rule.max_episodes) == (5, 20)


def check_the_smoke_run(db_url: str, run_id: int) -> None:
    """The smoke run `run_id` reached gamma > 0 on the held-out episodes (what to report), in
    iteration 0's learner and in the result; its sequential selection (ALGORITHM.md 7.2) spent more
    than the 5 episodes of `eval_episodes` on some candidate where a choice was close, never more
    than 20."""
    config = build_config(preset="smoke")
    with session_scope(make_engine(db_url)) as session:
        status: dict[str, Any] = run_status(session, run_id)
    assert status["state"] == "done"
    iterations = status["iterations"]
    assert len(iterations) == config.iterations
    assert iterations[0]["report_gamma"] > 0, [it["report_gamma"] for it in iterations]
    assert status["result"]["report_gamma"] > 0
    spent = [n for it in iterations for n in it["selection_episodes"].values()]
    assert min(spent) >= 5 and max(spent) > 5 and max(spent) <= 20, spent
