"""What the coordinator tells people while it runs; the CLI renders it with rich."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Protocol


@dataclass(frozen=True)
class IterationSummary:
    """The short table printed after each iteration (all per-feature values keyed by name)."""

    run_id: int
    index: int
    iterations: int
    weights: dict[str, float]
    alphas: dict[str, float]
    support_counts: dict[str, int]
    gamma: float
    gamma_per_feature: dict[str, float]
    chosen_return: float
    weights_next: dict[str, float]
    extra: dict[str, Any] = field(default_factory=dict)


class Reporter(Protocol):
    def stage(self, text: str, *, jobs: int) -> None:
        """A stage (pool initialisation, iteration t) starts with `jobs` jobs to run."""

    def job_progress(self, key: int, label: str, done: int, total: int) -> None:
        """Timesteps done by a running job."""

    def job_finished(self, key: int, label: str, *, ok: bool, message: str = "") -> None:
        """A job's result was stored (ok) or its attempt failed."""

    def iteration(self, summary: IterationSummary) -> None:
        """An iteration's update was written."""

    def log(self, text: str) -> None:
        """A line for people."""


class NullReporter:
    """Reports nothing (library use, tests)."""

    def stage(self, text: str, *, jobs: int) -> None:
        pass

    def job_progress(self, key: int, label: str, done: int, total: int) -> None:
        pass

    def job_finished(self, key: int, label: str, *, ok: bool, message: str = "") -> None:
        pass

    def iteration(self, summary: IterationSummary) -> None:
        pass

    def log(self, text: str) -> None:
        pass
