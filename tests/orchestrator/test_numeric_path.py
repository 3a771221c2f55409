"""A run records its numeric path (`workers.numerics`); a resume or a reused training on another
path says so in one line."""

from __future__ import annotations

from pathlib import Path

from db.engine import make_engine, session_scope
from db.models import Run
from db.schema import upgrade
from orchestrator.coordinator import Coordinator, create_run
from orchestrator.progress import NullObserver
from tests.support import InlineDispatcher, drive_inline, tiny_config
from workers import numerics


class Lines(NullObserver):
    """Keeps the lines the coordinator says to people."""

    def __init__(self) -> None:
        self.lines: list[str] = []

    def log(self, text: str) -> None:
        self.lines.append(text)


def _elsewhere(url: str, run_id: int, **path_changes: str) -> None:
    """Make run `run_id` look created on another numeric path."""
    with session_scope(make_engine(url)) as session:
        run = session.get(Run, run_id)
        assert run is not None
        path = dict(run.versions["numerics"]) | path_changes
        run.versions = dict(run.versions) | {"numerics": path}


def _drive(url: str, run_id: int, storage: Path) -> list[str]:
    lines = Lines()
    coordinator = Coordinator(
        make_engine(url),
        run_id,
        storage_root=storage,
        dispatcher=InlineDispatcher(),
        observer=lines,
        poll_interval=0.0,
    )
    assert coordinator.drive() == "done"
    return [line for line in lines.lines if line.startswith("warning:")]


def test_a_run_records_the_numeric_path_it_was_created_on(db_url: str, tmp_path: Path) -> None:
    run_id, _ = drive_inline(db_url, tiny_config(iterations=1), tmp_path / "runs")
    with session_scope(make_engine(db_url)) as session:
        recorded = session.get(Run, run_id).versions["numerics"]  # type: ignore[union-attr]
    assert recorded == numerics.path()
    assert recorded["pin"] == " ".join(f"{k}={v}" for k, v in numerics.PIN.items())


def test_a_resume_on_another_numeric_path_warns_in_one_line(db_url: str, tmp_path: Path) -> None:
    engine = make_engine(db_url)
    upgrade(engine)
    run_id = create_run(engine, tiny_config(iterations=1), storage_root=tmp_path / "runs")
    _elsewhere(db_url, run_id, pin="native", cpu_capability="AVX512")  # an unpinned older run
    warnings = _drive(db_url, run_id, tmp_path / "runs")
    here = numerics.path()
    assert warnings == [
        f"warning: run {run_id} was created on another numeric path (pin native -> "
        f"{here['pin']}; cpu_capability AVX512 -> {here['cpu_capability']}): what it trains from "
        "now on may differ from an uninterrupted run's"
    ]


def test_reusing_trainings_of_a_run_on_another_path_warns_once(db_url: str, tmp_path: Path) -> None:
    config = tiny_config(iterations=1)
    first, _ = drive_inline(db_url, config, tmp_path / "runs")
    # Its keys are this run's (the same pin), its CPU another: an ARM machine's.
    _elsewhere(db_url, first, cpu_capability="DEFAULT", machine="aarch64")
    upgrade(make_engine(db_url))
    second = create_run(make_engine(db_url), config, storage_root=tmp_path / "runs")
    warnings = _drive(db_url, second, tmp_path / "runs")
    assert len(warnings) == 1, warnings
    here = numerics.path()
    assert warnings[0] == (
        f"warning: run {second} reuses trainings of run {first}, which was created on another "
        f"numeric path (cpu_capability DEFAULT -> {here['cpu_capability']}; "
        f"machine aarch64 -> {here['machine']})"
    )
