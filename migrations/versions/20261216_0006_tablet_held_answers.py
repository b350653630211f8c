"""What a tablet keeps undelivered: a report on its device row, shown on the console.

An unpaired tablet (or one paired to another visit) keeps the answers it could not deliver
and says so; the server stores only what it said (which questionnaires, how many answers),
never the answers, until they arrive from a tablet paired to their visit. Existing devices
hold nothing (NULL).

Revision ID: 0006
Revises: 0005
Create Date: 2026-12-16 10:12:00.000000
"""

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

import app.models.base

revision: str = "0006"
down_revision: str | None = "0005"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    with op.batch_alter_table("tablet_devices", schema=None) as batch_op:
        batch_op.add_column(sa.Column("held", sa.JSON(), nullable=True))
        batch_op.add_column(
            sa.Column("held_reported_at", app.models.base.UTCDateTime(timezone=True), nullable=True)
        )


def downgrade() -> None:
    with op.batch_alter_table("tablet_devices", schema=None) as batch_op:
        batch_op.drop_column("held_reported_at")
        batch_op.drop_column("held")
