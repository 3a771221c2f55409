"""One meaning per job kind: `demonstrator` (an imported demonstrator of R evaluated as it is),
which was `pool_init` with an evaluation-only spec, and `pool_report` (R's held-out report jobs),
which was `report` at iteration -1

Revision ID: 0009
Revises: 0008
Create Date: 2026-12-24 00:40:00
"""

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0009"
down_revision: str | None = "0008"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None

_jobs = sa.table(
    "jobs",
    sa.column("id", sa.Integer),
    sa.column("kind", sa.String),
    sa.column("iteration", sa.Integer),
    sa.column("spec", sa.JSON),
)


def upgrade() -> None:
    bind = op.get_bind()
    pool = bind.execute(sa.select(_jobs.c.id, _jobs.c.spec).where(_jobs.c.kind == "pool_init"))
    # The stored spec says whether a job trains (`workers.specs.JobSpec.to_json`).
    evaluated = [job_id for job_id, spec in pool if spec.get("evaluate_only")]
    if evaluated:
        bind.execute(sa.update(_jobs).where(_jobs.c.id.in_(evaluated)).values(kind="demonstrator"))
    bind.execute(
        sa.update(_jobs)
        .where(_jobs.c.kind == "report", _jobs.c.iteration == -1)
        .values(kind="pool_report")
    )


def downgrade() -> None:
    bind = op.get_bind()
    bind.execute(sa.update(_jobs).where(_jobs.c.kind == "demonstrator").values(kind="pool_init"))
    bind.execute(sa.update(_jobs).where(_jobs.c.kind == "pool_report").values(kind="report"))
