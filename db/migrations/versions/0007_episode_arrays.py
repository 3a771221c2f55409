"""Episodes as arrays: the `episode_arrays` table (one row per model, env and purpose, what the
coordinator reads), filled from the episodes stored before it

Revision ID: 0007
Revises: 0006
Create Date: 2026-12-21 12:00:00
"""

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

from db.repository import store_episode_arrays

revision: str = "0007"
down_revision: str | None = "0006"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None

_BACKFILL_KEYS = 200
"""(model, env, purpose) groups written per batch: a few hundred thousand episode rows held at
once at most, whatever the database's size"""


def upgrade() -> None:
    op.create_table(
        "episode_arrays",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("model_id", sa.Integer(), nullable=False),
        sa.Column("env_id", sa.String(length=200), nullable=False),
        sa.Column("purpose", sa.String(length=20), nullable=False),
        sa.Column("count", sa.Integer(), nullable=False),
        sa.Column("components", sa.JSON(), nullable=False),
        *(
            sa.Column(name, sa.LargeBinary(), nullable=False)
            for name in ("seed_index", "lengths", "horizons", "failed", "returns", "costs")
        ),
        sa.ForeignKeyConstraint(["model_id"], ["models.id"], ondelete="CASCADE"),
        sa.PrimaryKeyConstraint("id"),
        sa.UniqueConstraint("model_id", "env_id", "purpose"),
    )
    connection = op.get_bind()
    keys = connection.execute(
        sa.text("SELECT DISTINCT model_id, env_id, purpose FROM episodes ORDER BY 1, 2, 3")
    ).all()
    for start in range(0, len(keys), _BACKFILL_KEYS):
        batch = keys[start : start + _BACKFILL_KEYS]
        store_episode_arrays(connection, [(m, env, purpose) for m, env, purpose in batch])


def downgrade() -> None:
    op.drop_table("episode_arrays")
