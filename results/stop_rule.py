"""Would the committed campaign's runs still stop where they did under the stop rule of
ALGORITHM.md 7.2 (gamma counted 1 only where every margin holds at the stated confidence)?

Each updated iteration's chosen learner is scored again on its stored selection episodes (the M
it was chosen on) against R's, with `orchestrator.evidence.confident_dominance`; the stop rule
(`patience` iterations in a row at gamma 1) is then read off those gammas. What a run would have
done after a stop it no longer makes cannot be replayed here (its later trainings never ran):
the table says where each run stopped and where the stricter rule would first have let it.

    python -m results.stop_rule [--db results/results.db] [--confidence 0.9 0.95]
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass
from pathlib import Path

from rich.console import Console
from rich.table import Table
from sqlalchemy import select
from sqlalchemy.orm import Session

from db.engine import make_engine, session_scope
from db.models import Job, Run
from db.states import JobKind, JobState
from orchestrator.config import ExperimentConfig
from orchestrator.decisions import reference_rows
from orchestrator.evidence import confident_dominance
from orchestrator.features import FeatureStore
from orchestrator.recording import read_update_inputs

DEFAULT_DB = Path(__file__).resolve().parent / "results.db"


@dataclass(frozen=True)
class RunStops:
    """One run: its selection gammas and those at each confidence, per updated iteration."""

    name: str
    patience: int
    iterations: int
    gammas: tuple[float, ...]
    confident: dict[float, tuple[float, ...]]

    def stop(self, gammas: tuple[float, ...]) -> int | None:
        """The first iteration after which `patience` gammas in a row are 1 (None: never)."""
        for t in range(self.patience - 1, len(gammas)):
            if all(g == 1.0 for g in gammas[t - self.patience + 1 : t + 1]):
                return t
        return None


def campaign_stops(session: Session, confidences: tuple[float, ...]) -> list[RunStops]:
    """Every run of the database with an updated iteration, in id order."""
    found = []
    for run in session.scalars(select(Run).order_by(Run.id)):
        config = ExperimentConfig.model_validate(run.config)
        features = FeatureStore.of_run(run, config)
        gammas: list[float] = []
        confident: dict[float, list[float]] = {c: [] for c in confidences}
        for it in sorted(run.iterations, key=lambda i: i.index):
            if it.weights_next is None or it.gamma is None:
                continue
            query = select(Job).where(
                Job.run_id == run.id, Job.kind == JobKind.CANDIDATE, Job.iteration == it.index,
                Job.state == JobState.DONE,
            )  # fmt: skip
            done = [j for j in session.scalars(query.order_by(Job.slot)) if j.model_id]
            inputs = read_update_inputs(session, run.id, it.index, done, features, config)
            chosen = next(c for c in inputs.candidates if c.model_id == it.chosen_model_id)
            rows = reference_rows(inputs, mode=config.demonstrations)
            tol = config.minsub.dominance_tol
            gammas.append(it.gamma)
            for level in confidences:
                score = confident_dominance(chosen.episodes, rows, tol=tol, confidence=level)
                confident[level].append(score)
        if gammas:
            levels = {c: tuple(g) for c, g in confident.items()}
            name = run.name or f"run {run.id}"
            found.append(RunStops(name, config.patience, config.iterations, tuple(gammas), levels))
    return found


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--db", type=Path, default=DEFAULT_DB)
    parser.add_argument("--confidence", type=float, nargs="+", default=[0.9, 0.95])
    args = parser.parse_args()
    levels = tuple(args.confidence)
    with session_scope(make_engine(f"sqlite:///{args.db}")) as session:
        stops = campaign_stops(session, levels)
    table = Table(title="The stop rule on the campaign's stored selection episodes")
    table.add_column("run")
    table.add_column("selection gammas (M episodes)")
    table.add_column("stopped early after")
    for level in levels:
        table.add_column(f"gammas at {level:g}")
        table.add_column(f"would stop after ({level:g})")
    for run in stops:
        row = [run.name, " ".join(f"{g:.2f}" for g in run.gammas), _after(run.stop(run.gammas))]
        for level in levels:
            row += [" ".join(f"{g:.2f}" for g in run.confident[level])]
            row += [_after(run.stop(run.confident[level]))]
        table.add_row(*row)
    Console(width=160).print(table)


def _after(t: int | None) -> str:
    return "-" if t is None else str(t)


if __name__ == "__main__":
    main()
