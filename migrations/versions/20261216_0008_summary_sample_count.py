"""Robot summaries keep how many near-person speed samples they have: listings never load them.

``GET /api/robot-summaries`` shows the count of ``near_speed_samples_mps``; reading the JSON
list of every summary to count it cost hundreds of megabytes for a few hundred long runs. The
count is stored beside the list (the model keeps it on every ORM write) and existing rows are
counted here, in SQL: ``json_array_length`` exists on SQLite (JSON1, built in) and PostgreSQL
(on ``json``; the column is ``json`` there).

Revision ID: 0008
Revises: 0007
Create Date: 2026-12-16 19:10:00.000000
"""

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0008"
down_revision: str | None = "0007"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    with op.batch_alter_table("robot_summaries", schema=None) as batch_op:
        batch_op.add_column(
            sa.Column("near_speed_sample_count", sa.Integer(), server_default="0", nullable=False)
        )
    summaries = sa.table(
        "robot_summaries",
        sa.column("near_speed_samples_mps", sa.JSON),
        sa.column("near_speed_sample_count", sa.Integer),
    )
    # A JSON null (or anything but an array) counts as no samples, as the server reads it.
    samples = summaries.c.near_speed_samples_mps
    is_array = sa.func.json_type(samples) == "array"
    if op.get_bind().dialect.name == "postgresql":
        is_array = sa.func.json_typeof(samples) == "array"
    op.execute(
        summaries.update()
        .where(is_array)
        .values(near_speed_sample_count=sa.func.json_array_length(samples))
    )


def downgrade() -> None:
    with op.batch_alter_table("robot_summaries", schema=None) as batch_op:
        batch_op.drop_column("near_speed_sample_count")
