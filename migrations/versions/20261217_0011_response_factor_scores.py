"""Responses keep their factor scores: the results page no longer scores every answer.

After each change the statistics scored all of a study's responses from their answers again
(18,000 at 2,000 participants). ``response_scores`` holds, per response, what its answers
alone determine: the factor means raw and normalised (``scores``, JSON), the number of answer
rows, the sum of the item times, and the newest answer correction included. Every writer of
answers stores it (:mod:`app.services.response_scores`); existing responses are scored here
with the same function. A response of an instrument this server does not ship gets no row,
and the loader scores it from its answers as before.

Revision ID: 0011
Revises: 0010
Create Date: 2026-12-17 07:00:00.000000
"""

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0011"
down_revision: str | None = "0010"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None

_BATCH_RESPONSES = 1_000


def upgrade() -> None:
    op.create_table(
        "response_scores",
        sa.Column(
            "response_id",
            sa.Integer(),
            sa.ForeignKey("responses.id", ondelete="CASCADE"),
            primary_key=True,
            autoincrement=False,
        ),
        sa.Column("n_items", sa.Integer(), nullable=False),
        sa.Column("item_time_s", sa.Float(), nullable=True),
        sa.Column("scores", sa.JSON(), nullable=False),
        sa.Column("corrections_through", sa.Integer(), nullable=False),
    )
    _fill_existing_rows()


def _fill_existing_rows() -> None:
    # The function every writer of answers uses: one home for these scores.
    from app.models import Response
    from app.services.response_scores import score_rows

    bind = op.get_bind()
    responses = sa.table("responses", sa.column("id", sa.Integer))
    scores = sa.table(
        "response_scores",
        sa.column("response_id", sa.Integer),
        sa.column("n_items", sa.Integer),
        sa.column("item_time_s", sa.Float),
        sa.column("scores", sa.JSON),
        sa.column("corrections_through", sa.Integer),
    )
    after = 0
    while True:
        ids = list(
            bind.execute(
                sa.select(responses.c.id)
                .where(responses.c.id > after)
                .order_by(responses.c.id)
                .limit(_BATCH_RESPONSES)
            ).scalars()
        )
        if not ids:
            return
        rows = list(score_rows(bind, Response.__table__.c.id.in_(ids)))
        if rows:  # one executemany per batch
            bind.execute(scores.insert(), rows)
        after = ids[-1]


def downgrade() -> None:
    op.drop_table("response_scores")
