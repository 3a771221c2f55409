"""The view `selection_decisions` gives the selection episodes a candidate's learner contest
compared it on (its iteration's `selection_episodes`), and beside them, as
`stored_selection_episodes`, all those stored for its model (0008's `selection_episodes`, which
counted a chosen candidate's later re-tests as the incumbent as if its contest had them); and
a run without a result keeps no `result_kind` (0008 gave every run stored before it
`best_so_far`, those without a result too: their `result` was the JSON value null, which is not
SQL's NULL)

Revision ID: 0010
Revises: 0009
Create Date: 2026-12-24 12:30:00
"""

from collections.abc import Sequence

from alembic import op

from db.views import SELECTION_DECISIONS, SELECTION_DECISIONS_0008

revision: str = "0010"
down_revision: str | None = "0009"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    # A result_kind without a result or a final retraining's choice can only be 0008's.
    op.execute(
        "UPDATE runs SET result_kind = NULL WHERE result_kind = 'best_so_far'"
        " AND (result IS NULL OR CAST(result AS TEXT) = 'null')"
        " AND (final_choice IS NULL OR CAST(final_choice AS TEXT) = 'null')"
    )
    op.execute("DROP VIEW selection_decisions")
    body = SELECTION_DECISIONS[op.get_bind().dialect.name]
    op.execute(f"CREATE VIEW selection_decisions AS {body}")


def downgrade() -> None:
    op.execute("DROP VIEW selection_decisions")
    op.execute(f"CREATE VIEW selection_decisions AS {SELECTION_DECISIONS_0008}")
