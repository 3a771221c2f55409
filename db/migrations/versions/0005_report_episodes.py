"""Held-out report episodes: episodes.purpose, the per-iteration report columns, runs.result,
and the chosen model's own J and the mixture's gamma (combine = mean)

Revision ID: 0005
Revises: 0004
Create Date: 2026-12-13 18:00:00
"""

from collections.abc import Sequence
from typing import Any

import sqlalchemy as sa
from alembic import op

from db.views import REPORT_VIEWS

revision: str = "0005"
down_revision: str | None = "0004"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None

_ITERATION_COLUMNS: tuple[tuple[str, sa.types.TypeEngine[Any]], ...] = (
    ("chosen_subdominance", sa.Double()),
    ("mixture_gamma", sa.Double()),
    ("report_episodes", sa.Integer()),
    ("report_gamma", sa.Double()),
    ("report_gamma_exact", sa.Double()),
    ("report_gamma_strict", sa.Double()),
    ("report_gamma_per_feature", sa.JSON()),
    ("report_return_mean", sa.Double()),
)


def upgrade() -> None:
    # Every episode stored before this revision ran on the selection seeds.
    with op.batch_alter_table("episodes", schema=None) as batch_op:
        batch_op.add_column(
            sa.Column("purpose", sa.String(length=20), nullable=False, server_default="selection")
        )
    with op.batch_alter_table("iterations", schema=None) as batch_op:
        for name, type_ in _ITERATION_COLUMNS:
            batch_op.add_column(sa.Column(name, type_, nullable=True))
    with op.batch_alter_table("runs", schema=None) as batch_op:
        batch_op.add_column(sa.Column("result", sa.JSON(), nullable=True))
    # Before this revision best-so-far compared `subdominance`: the same value.
    op.execute("UPDATE iterations SET chosen_subdominance = subdominance")
    for name, body in REPORT_VIEWS.items():
        op.execute(f"CREATE VIEW {name} AS {body}")


def downgrade() -> None:
    for name in REPORT_VIEWS:
        op.execute(f"DROP VIEW {name}")
    with op.batch_alter_table("runs", schema=None) as batch_op:
        batch_op.drop_column("result")
    with op.batch_alter_table("iterations", schema=None) as batch_op:
        for name, _ in reversed(_ITERATION_COLUMNS):
            batch_op.drop_column(name)
    with op.batch_alter_table("episodes", schema=None) as batch_op:
        batch_op.drop_column("purpose")
