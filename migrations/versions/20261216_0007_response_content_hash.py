"""Responses keep a SHA-256 of their content: a resend is a retry only when it is the same.

A tablet resends a submission with the same client id until it is acknowledged; two tablets
paired to one visit share the draft's client id. The hash of what was stored (instrument,
language, each item's value and answer time, total time) tells a true retry (200) from other
answers under the same id (409). Existing rows get their hash here, from their original
answers (corrections live beside them and do not change it), so every row that existed before
this revision compares the same way as a new one. The canonical form below is a frozen copy of
``app.services.questionnaires.content_sha256`` (a test checks they agree).

Revision ID: 0007
Revises: 0006
Create Date: 2026-12-16 17:40:00.000000
"""

import hashlib
import json
from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0007"
down_revision: str | None = "0006"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def content_sha256(
    instrument: str,
    language: str,
    answers: list[tuple[str, int, int | None]],
    total_time_s: float | None,
) -> str:
    canonical = json.dumps(
        {
            "instrument": instrument,
            "language": language,
            "answers": sorted([item, value, time_ms] for item, value, time_ms in answers),
            "total_time_s": None if total_time_s is None else float(total_time_s),
        },
        sort_keys=True,
        separators=(",", ":"),
    )
    return hashlib.sha256(canonical.encode()).hexdigest()


def upgrade() -> None:
    with op.batch_alter_table("responses", schema=None) as batch_op:
        batch_op.add_column(sa.Column("content_sha256", sa.String(length=64), nullable=True))
    bind = op.get_bind()
    responses = sa.table(
        "responses",
        sa.column("id", sa.Integer),
        sa.column("instrument", sa.String),
        sa.column("language", sa.String),
        sa.column("total_time_s", sa.Float),
        sa.column("content_sha256", sa.String),
    )
    answers = sa.table(
        "answers",
        sa.column("response_id", sa.Integer),
        sa.column("item", sa.String),
        sa.column("value", sa.Integer),
        sa.column("item_time_ms", sa.Integer),
    )
    by_response: dict[int, list[tuple[str, int, int | None]]] = {}
    for row in bind.execute(
        sa.select(answers.c.response_id, answers.c.item, answers.c.value, answers.c.item_time_ms)
    ):
        by_response.setdefault(row.response_id, []).append((row.item, row.value, row.item_time_ms))
    rows = bind.execute(
        sa.select(
            responses.c.id, responses.c.instrument, responses.c.language, responses.c.total_time_s
        )
    ).all()
    for row in rows:
        digest = content_sha256(
            row.instrument, row.language, by_response.get(row.id, []), row.total_time_s
        )
        bind.execute(
            responses.update().where(responses.c.id == row.id).values(content_sha256=digest)
        )


def downgrade() -> None:
    with op.batch_alter_table("responses", schema=None) as batch_op:
        batch_op.drop_column("content_sha256")
