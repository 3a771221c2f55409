"""What holds nothing is SQL's NULL: the nullable JSON columns' stored JSON nulls become NULL (a
Python None was written as the JSON value null, which `IS NULL` does not find); a run without a
result that is not done keeps no `result_kind` (0008 gave every run stored before it
`best_so_far`, those without a result too, by that very test); the view `selection_decisions`
gives the selection episodes a candidate's learner contest compared it on (its iteration's
`selection_episodes`), and beside them, as `stored_selection_episodes`, all those stored for
its model (0008's `selection_episodes`, which counted a chosen candidate's later re-tests as
the incumbent as if its contest had them)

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

NULLABLE_JSON = {
    "runs": ("scales", "result", "final_choice"),
    "iterations": (
        "learner_features",
        "weights_next",
        "alphas_next",
        "support_counts",
        "support_counts_next",
        "gamma_per_feature",
        "selection_episodes",
        "report_gamma_per_feature",
    ),
    "models": ("features",),
}
"""The JSON columns that may hold nothing, as `db.models` declares them at this revision."""


def upgrade() -> None:
    for table, columns in NULLABLE_JSON.items():
        for column in columns:
            op.execute(f"UPDATE {table} SET {column} = NULL WHERE CAST({column} AS TEXT) = 'null'")
    # A result_kind on a run that is not done, without a result or a final retraining's choice,
    # can only be 0008's (a done run without a result is `best_so_far` by `record_result`).
    op.execute(
        "UPDATE runs SET result_kind = NULL WHERE result_kind = 'best_so_far'"
        " AND state <> 'done' AND result IS NULL AND final_choice IS NULL"
    )
    op.execute("DROP VIEW selection_decisions")
    body = SELECTION_DECISIONS[op.get_bind().dialect.name]
    op.execute(f"CREATE VIEW selection_decisions AS {body}")


def downgrade() -> None:
    # The NULLs stay (code of 0009 reads NULL and the JSON null alike, as None), and so do the
    # cleared result kinds (0009's readers show a run without a result the same either way).
    op.execute("DROP VIEW selection_decisions")
    op.execute(f"CREATE VIEW selection_decisions AS {SELECTION_DECISIONS_0008}")
