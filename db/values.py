"""Plain values read from the database that the pure decisions take (`orchestrator.decisions`,
`orchestrator.held_out`): no SQLAlchemy, so that those modules load none."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Member:
    """A model of the pool (D, or R) and its member rank: the order of its rows in every matrix
    a decision builds (ALGORITHM.md section 6)."""

    model_id: int
    member_rank: int
