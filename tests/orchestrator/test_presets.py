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
    config = build_config(preset="smoke")
    assert (config.report_episodes, config.final_report_episodes) == (3, 20)
    run_id, state = drive_inline(db_url, config, tmp_path / "runs")
    assert state == "done"
    with session_scope(make_engine(db_url)) as session:
        status = run_status(session, run_id)
    gammas = [it["gamma"] for it in status["iterations"]]
    assert len(gammas) == config.iterations and gammas[0] > 0, gammas
    assert status["result"]["report_gamma"] > 0  # on the held-out episodes too
