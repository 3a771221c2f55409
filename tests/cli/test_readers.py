"""`status --json` and `sql` while a run writes its SQLite database: every invocation answers, and
none says "database is locked" (docs/BENCHMARKS.md, "Readers under load", measures the same with
8 readers on a synthetic job stream)."""

from __future__ import annotations

import time
from pathlib import Path

import pytest
from sqlalchemy import Engine

from bench.readers import JOBS_QUERY, Readers, Reading
from db.engine import make_engine
from db.schema import upgrade
from db.states import RunState
from orchestrator.coordinator import Coordinator, create_run
from tests.orchestrator.scripted import ScriptedDispatcher
from tests.support import tiny_config
from workers.training import TaskOutcome

pytestmark = pytest.mark.slow

READERS = 2


def costs(kind: str, iteration: int, slot: int, seeds: tuple[int, ...]) -> list[dict[str, float]]:
    """Apart on every feature; candidates better at every iteration."""
    scale = 0.8 ** (iteration + 1) if kind == "candidate" else 1.0
    return [{"time": scale * (2 + slot), "effort": 2 - 0.4 * slot + 0.1 * s} for s in seeds]


class Interleaved(ScriptedDispatcher):
    """Hands the coordinator one outcome per reading that one of `readers` finishes, until every
    reader and both commands have answered since `began` (`answered`); then all of them. So the
    run's commits and the readers' reads alternate however slow either side is, and the run
    cannot end before the readers have answered while it was writing."""

    def __init__(self, engine: Engine, readers: Readers, began: float) -> None:
        super().__init__(engine, costs)
        self.readers, self.began = readers, began
        self.held: list[TaskOutcome] = []
        self.seen = 0

    @property
    def in_flight(self) -> int:
        return super().in_flight + len(self.held)

    def wait(self, timeout: float) -> list[TaskOutcome]:
        self.held += super().wait(timeout)
        readings = self.readers.readings()
        if answered(readings, self.began, until=time.time()):
            ready, self.held = self.held, []
            return ready
        if not self.held or len(readings) == self.seen:
            time.sleep(0.05)
            return []
        self.seen = len(readings)
        return [self.held.pop(0)]


def answered(readings: list[Reading], began: float, until: float) -> bool:
    """Whether every reader, and each of the two commands, answered between `began` and
    `until`."""
    during = [r for r in readings if not r.failed and began <= r.started and r.finished <= until]
    readers, commands = {r.reader for r in during}, {r.command for r in during}
    return readers == set(range(READERS)) and commands == {"status", "sql"}


def test_readers_get_answers_while_a_run_writes(tmp_path: Path) -> None:
    url = f"sqlite:///{tmp_path / 'minsub.db'}"
    engine = make_engine(url)
    upgrade(engine)
    run_id = create_run(engine, tiny_config(), storage_root=tmp_path / "runs")
    with Readers(url, run_id, JOBS_QUERY, count=READERS, folder=tmp_path / "readers") as readers:
        deadline = time.monotonic() + 120
        while {r.reader for r in readers.readings()} != set(range(READERS)):
            assert time.monotonic() < deadline, "a reader never answered"
            time.sleep(0.1)  # until each runs (its first answer, before the run writes)
        began = time.time()
        dispatcher = Interleaved(engine, readers, began)
        coordinator = Coordinator(
            engine, run_id, storage_root=tmp_path / "runs", dispatcher=dispatcher
        )
        assert coordinator.drive() == RunState.DONE
        ended = time.time()
    readings = readers.readings()
    assert [r for r in readings if r.failed] == []
    assert answered(readings, began, until=ended)
