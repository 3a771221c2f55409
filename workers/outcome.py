"""What a job sends back from its task: `JobResult` inside `TaskOutcome`, plain data.

Apart from `workers.training` (which re-exports both) so that the types that cross the Ray
boundary, like `workers.specs.JobSpec` going the other way, unpickle without the training stack:
a task process that does not train (the progress board, the synthetic jobs of `bench/`) never
loads torch or stable-baselines3.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from workers.rollout import EpisodeRecord


@dataclass(frozen=True)
class JobResult:
    """A job's outcome: the trained model (None for an evaluation-only job) and its episodes."""

    model: bytes | None = field(repr=False)
    model_hash: str | None
    timesteps: int
    episodes: tuple[EpisodeRecord, ...]
    train_seconds: float
    eval_seconds: float
    resumed_from: int = 0
    """timesteps of the checkpoint the training continued from (0: it started from step 0)"""


@dataclass(frozen=True)
class TaskOutcome:
    """What a dispatched job sends back: the result, or the error with its traceback; plain
    data, never a database handle. Times are the worker's own clock (epoch seconds)."""

    key: int
    result: JobResult | None
    error: str | None
    traceback: str | None
    host: str
    node_id: str | None
    started_at: float
    finished_at: float
    log_tail: str | None = None
    """a failed task's last printed, logged or warned lines"""
