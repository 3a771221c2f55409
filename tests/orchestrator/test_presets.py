"""The smoke preset, a newcomer's first run, shows the method working and not only the loop: the
learner beats part of its novice pool on every feature (issue 13: it ended with gamma 0 in every
iteration). Driven in-process; a Ray run of the same config makes the same trainings."""

from __future__ import annotations

from pathlib import Path

import pytest

from db.engine import make_engine, session_scope
from orchestrator.loading import build_config
from orchestrator.summaries import run_status
from tests.support import drive_inline


@pytest.mark.slow
def test_the_smoke_preset_reaches_gamma_above_zero(db_url: str, tmp_path: Path) -> None:
    """On the held-out episodes (what to report): iteration 0's learner and the result. The
    preset decides sequentially (ALGORITHM.md 7.2): its selection episodes per candidate are
    more than the 5 of `eval_episodes` where a choice is close."""
    config = build_config(preset="smoke")
    assert (config.report_episodes, config.final_report_episodes) == (3, 20)
    assert config.selection_rule().sequential
    run_id, state = drive_inline(db_url, config, tmp_path / "runs")
    assert state == "done"
    with session_scope(make_engine(db_url)) as session:
        status = run_status(session, run_id)
    iterations = status["iterations"]
    assert len(iterations) == config.iterations
    assert iterations[0]["report_gamma"] > 0, [it["report_gamma"] for it in iterations]
    assert status["result"]["report_gamma"] > 0
    spent = [n for it in iterations for n in it["selection_episodes"].values()]
    assert min(spent) >= 5 and max(spent) > 5 and max(spent) <= 20, spent
