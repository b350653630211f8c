"""Dependence models (versioned artefacts) and simulation studies (issue 18).

* ``dependence_models``: one row per fitted dependence function of a benchmark: its measure
  (a RoSAS factor on the 0..1 scale, e.g. ``warmth_norm``), a name and a version that counts
  up per benchmark, measure and name, the artefact JSON (``DependenceModel.to_json``), the
  training data's SHA-256 and a skill summary. Deleting the benchmark removes its models.
* ``studies.kind``: ``participants`` (every study so far) or ``simulation`` (robot runs only,
  no participants; its runs are condition trials without a visit).

Revision ID: 0013
Revises: 0012
Create Date: 2026-12-17 07:55:00.000000
"""

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

import app.models.base

revision: str = "0013"
down_revision: str | None = "0012"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    with op.batch_alter_table("studies", schema=None) as batch_op:
        batch_op.add_column(
            sa.Column("kind", sa.String(length=16), nullable=False, server_default="participants")
        )
    op.create_table(
        "dependence_models",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("benchmark_id", sa.Integer(), nullable=False),
        sa.Column("name", sa.String(length=200), nullable=False),
        sa.Column("version", sa.Integer(), nullable=False),
        sa.Column("measure", sa.String(length=64), nullable=False),
        sa.Column("created_at", app.models.base.UTCDateTime(timezone=True), nullable=False),
        sa.Column("created_by_id", sa.Integer(), nullable=True),
        sa.Column("artefact", sa.Text(), nullable=False),
        sa.Column("training_sha256", sa.String(length=64), nullable=False),
        sa.Column("skill", sa.JSON(), nullable=False),
        sa.ForeignKeyConstraint(
            ["benchmark_id"],
            ["benchmarks.id"],
            name=op.f("fk_dependence_models_benchmark_id_benchmarks"),
            ondelete="CASCADE",
        ),
        sa.ForeignKeyConstraint(
            ["created_by_id"],
            ["users.id"],
            name=op.f("fk_dependence_models_created_by_id_users"),
            ondelete="SET NULL",
        ),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_dependence_models")),
        sa.UniqueConstraint(
            "benchmark_id",
            "measure",
            "name",
            "version",
            name=op.f("uq_dependence_models_benchmark_id_measure_name_version"),
        ),
    )
    with op.batch_alter_table("dependence_models", schema=None) as batch_op:
        batch_op.create_index(
            batch_op.f("ix_dependence_models_benchmark_id"), ["benchmark_id"], unique=False
        )


def downgrade() -> None:
    with op.batch_alter_table("dependence_models", schema=None) as batch_op:
        batch_op.drop_index(batch_op.f("ix_dependence_models_benchmark_id"))
    op.drop_table("dependence_models")
    with op.batch_alter_table("studies", schema=None) as batch_op:
        batch_op.drop_column("kind")
