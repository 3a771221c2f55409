"""What the coordinator tells whoever watches a run (the `Observer` protocol: the CLI renders it
with rich, the trackers of `orchestrator.tracking` log it), and the run's log file."""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

from db.states import IterationState, RunState

if TYPE_CHECKING:
    from collections.abc import Mapping, Sequence

    from db.models import Iteration


@dataclass(frozen=True)
class IterationSummary:
    """One updated iteration as its stored row has it (all per-feature values keyed by name):
    what the CLI prints after each iteration and what the trackers log (`orchestrator.tracking`).
    The `report_*` fields are None until the iteration's held-out report is written."""

    run_id: int
    index: int
    iterations: int
    weights: dict[str, float]
    alphas: dict[str, float]
    support_counts: dict[str, int]
    subdominance: float
    """J at alpha_t (the mixture's under `combine = mean`)"""
    gamma: float
    gamma_per_feature: dict[str, float]
    chosen_return: float
    return_mean: float
    """over the iteration's candidates (their selection episodes), like `return_iqm`"""
    return_iqm: float
    weights_next: dict[str, float]
    report_episodes: int | None = None
    report_gamma: float | None = None
    report_gamma_per_feature: dict[str, float] | None = None
    report_return_mean: float | None = None


def summary_of(it: Iteration, *, iterations: int) -> IterationSummary:
    """The summary of iteration `it`, whose update is written (in the caller's session, or
    committed); `iterations` is the run's T. Read from the row as `status --json` reads it
    (`summaries.iteration_status`), so the two cannot differ."""
    from orchestrator.summaries import iteration_status

    status = iteration_status(it)
    if status["state"] != IterationState.UPDATED:
        raise ValueError(f"iteration {it.index} of run {it.run_id} has no update yet")
    return IterationSummary(
        run_id=it.run_id,
        index=status["index"],
        iterations=iterations,
        weights=dict(status["weights"]),
        alphas=dict(status["alphas"]),
        support_counts=dict(status["support_counts"] or {}),
        subdominance=_stored(status["subdominance"]),
        gamma=_stored(status["gamma"]),
        gamma_per_feature=dict(status["gamma_per_feature"] or {}),
        chosen_return=_stored(status["chosen_return"]),
        return_mean=_stored(status["return_mean"]),
        return_iqm=_stored(status["return_iqm"]),
        weights_next=dict(status["weights_next"] or {}),
        report_episodes=status["report_episodes"],
        report_gamma=status["report_gamma"],
        report_gamma_per_feature=status["report_gamma_per_feature"],
        report_return_mean=status["report_return_mean"],
    )


def _stored(value: float | None) -> float:
    """A column that every updated iteration has (`record_update` writes it)."""
    if value is None:
        raise ValueError("an updated iteration lacks one of its update's columns")
    return float(value)


def open_run_log(storage: Path, log: logging.Logger) -> logging.Handler:
    """Send `log` (one run's logger, INFO and above) to `<storage>/run.log`; the caller removes
    and closes the returned handler when the run's coordinator stops."""
    storage.mkdir(parents=True, exist_ok=True)
    handler = logging.FileHandler(storage / "run.log")
    handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(message)s"))
    log.addHandler(handler)
    log.setLevel(logging.INFO)
    return handler


class Observer(Protocol):
    """What the coordinator tells whoever watches a run: the CLI's progress bars
    (`cli.console.RichProgress`), the trackers (`orchestrator.tracking`: TensorBoard, MLflow),
    a sweep's trial. Every method is called from the coordinator's thread; none may change what
    the run decides (nothing it returns is read)."""

    def started(self, past: Sequence[IterationSummary]) -> None:
        """The coordinator starts driving the run; `past` are its iterations already updated
        (with their held-out reports where written), oldest first: empty for a new run, what
        was done before on a resume."""

    def stage(self, text: str, *, jobs: int) -> None:
        """A stage (pool initialisation, iteration t) starts with `jobs` jobs to run."""

    def job_progress(self, key: int, label: str, done: int, total: int) -> None:
        """Timesteps done by a running job."""

    def job_finished(self, key: int, label: str, *, ok: bool, message: str = "") -> None:
        """A job's result was stored (ok) or its attempt failed."""

    def iteration(self, summary: IterationSummary) -> None:
        """An iteration's update was written (in the transaction that commits it: a
        coordinator killed before the commit recomputes it, equal, on resume)."""

    def reported(self, summary: IterationSummary) -> None:
        """An earlier iteration's held-out report was written (its `report_*` fields are set);
        like `iteration`, it may come again after a resume if the kill beat the commit."""

    def finished(self, state: RunState, result: Mapping[str, Any] | None) -> None:
        """The drive ended with the run `done` (with `runs.result`, or None when it could not be
        computed) or `failed`; not called on Ctrl-C or SIGTERM, which raise."""

    def log(self, text: str) -> None:
        """A line for people."""


class NullObserver:
    """Reports nothing (library use, tests; the trackers take their no-ops from it)."""

    def started(self, past: Sequence[IterationSummary]) -> None:
        pass

    def stage(self, text: str, *, jobs: int) -> None:
        pass

    def job_progress(self, key: int, label: str, done: int, total: int) -> None:
        pass

    def job_finished(self, key: int, label: str, *, ok: bool, message: str = "") -> None:
        pass

    def iteration(self, summary: IterationSummary) -> None:
        pass

    def reported(self, summary: IterationSummary) -> None:
        pass

    def finished(self, state: RunState, result: Mapping[str, Any] | None) -> None:
        pass

    def log(self, text: str) -> None:
        pass
