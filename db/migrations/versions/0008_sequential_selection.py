"""Deciding on enough evidence (ALGORITHM.md section 7.2): the iteration columns
`confident_gamma`, `selection_episodes` and `chosen_episodes`; the final retraining's
`runs.result_kind` and `runs.final_choice`; the views `selection_decisions` and `run_results`

Revision ID: 0008
Revises: 0007
Create Date: 2026-12-21 20:00:00
"""

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

from db.views import SELECTION_DECISIONS_0008, SELECTION_VIEWS

revision: str = "0008"
down_revision: str | None = "0007"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    with op.batch_alter_table("iterations", schema=None) as batch_op:
        batch_op.add_column(sa.Column("confident_gamma", sa.Double(), nullable=True))
        batch_op.add_column(sa.Column("selection_episodes", sa.JSON(), nullable=True))
        batch_op.add_column(sa.Column("chosen_episodes", sa.Integer(), nullable=True))
    with op.batch_alter_table("runs", schema=None) as batch_op:
        batch_op.add_column(sa.Column("result_kind", sa.String(length=20), nullable=True))
        batch_op.add_column(sa.Column("final_choice", sa.JSON(), nullable=True))
    # Every result stored before this revision is the best-so-far model.
    op.execute("UPDATE runs SET result_kind = 'best_so_far' WHERE result IS NOT NULL")
    for name, body in {"selection_decisions": SELECTION_DECISIONS_0008, **SELECTION_VIEWS}.items():
        op.execute(f"CREATE VIEW {name} AS {body}")


def downgrade() -> None:
    for name in ("selection_decisions", *SELECTION_VIEWS):
        op.execute(f"DROP VIEW {name}")
    with op.batch_alter_table("runs", schema=None) as batch_op:
        batch_op.drop_column("final_choice")
        batch_op.drop_column("result_kind")
    with op.batch_alter_table("iterations", schema=None) as batch_op:
        batch_op.drop_column("chosen_episodes")
        batch_op.drop_column("selection_episodes")
        batch_op.drop_column("confident_gamma")
