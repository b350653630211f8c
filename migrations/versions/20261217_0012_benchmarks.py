"""Benchmarks: studies grouped to compare the same methods across studies and labs (issue 18).

* ``benchmarks``: a slug, a name, a description and the condition labels it compares.
* ``benchmark_studies``: one row per member study, with the map of its condition codes onto
  the benchmark's labels and, for a replication, the member study it replicates. A study is a
  member of a benchmark at most once; deleting the study or the benchmark removes the row.

Revision ID: 0012
Revises: 0011
Create Date: 2026-12-17 07:10:00.000000
"""

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

import app.models.base

revision: str = "0012"
down_revision: str | None = "0011"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    op.create_table(
        "benchmarks",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("slug", sa.String(length=64), nullable=False),
        sa.Column("name", sa.String(length=200), nullable=False),
        sa.Column("description", sa.Text(), nullable=False),
        sa.Column("conditions", sa.JSON(), nullable=False),
        sa.Column("created_at", app.models.base.UTCDateTime(timezone=True), nullable=False),
        sa.Column("created_by_id", sa.Integer(), nullable=True),
        sa.ForeignKeyConstraint(
            ["created_by_id"],
            ["users.id"],
            name=op.f("fk_benchmarks_created_by_id_users"),
            ondelete="SET NULL",
        ),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_benchmarks")),
    )
    with op.batch_alter_table("benchmarks", schema=None) as batch_op:
        batch_op.create_index(batch_op.f("ix_benchmarks_slug"), ["slug"], unique=True)
    op.create_table(
        "benchmark_studies",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("benchmark_id", sa.Integer(), nullable=False),
        sa.Column("study_id", sa.Integer(), nullable=False),
        sa.Column("condition_map", sa.JSON(), nullable=False),
        sa.Column("replication_of_study_id", sa.Integer(), nullable=True),
        sa.Column("added_at", app.models.base.UTCDateTime(timezone=True), nullable=False),
        sa.ForeignKeyConstraint(
            ["benchmark_id"],
            ["benchmarks.id"],
            name=op.f("fk_benchmark_studies_benchmark_id_benchmarks"),
            ondelete="CASCADE",
        ),
        sa.ForeignKeyConstraint(
            ["study_id"],
            ["studies.id"],
            name=op.f("fk_benchmark_studies_study_id_studies"),
            ondelete="CASCADE",
        ),
        sa.ForeignKeyConstraint(
            ["replication_of_study_id"],
            ["studies.id"],
            name=op.f("fk_benchmark_studies_replication_of_study_id_studies"),
            ondelete="SET NULL",
        ),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_benchmark_studies")),
        sa.UniqueConstraint(
            "benchmark_id", "study_id", name=op.f("uq_benchmark_studies_benchmark_id_study_id")
        ),
    )
    with op.batch_alter_table("benchmark_studies", schema=None) as batch_op:
        batch_op.create_index(
            batch_op.f("ix_benchmark_studies_benchmark_id"), ["benchmark_id"], unique=False
        )
        batch_op.create_index(
            batch_op.f("ix_benchmark_studies_study_id"), ["study_id"], unique=False
        )


def downgrade() -> None:
    with op.batch_alter_table("benchmark_studies", schema=None) as batch_op:
        batch_op.drop_index(batch_op.f("ix_benchmark_studies_study_id"))
        batch_op.drop_index(batch_op.f("ix_benchmark_studies_benchmark_id"))
    op.drop_table("benchmark_studies")
    with op.batch_alter_table("benchmarks", schema=None) as batch_op:
        batch_op.drop_index(batch_op.f("ix_benchmarks_slug"))
    op.drop_table("benchmarks")
