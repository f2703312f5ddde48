"""Stop when good enough: a job's quality target (`until`) and a scan's estimates of its sphere score.

Revision ID: 0005
Revises: 0004
Create Date: 2026-12-17 17:00:00
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0005"
down_revision = "0004"
branch_labels = None
depends_on = None


def upgrade() -> None:
    with op.batch_alter_table("jobs", schema=None) as batch_op:
        batch_op.add_column(sa.Column("until", sa.Float(), nullable=True))
    with op.batch_alter_table("scans", schema=None) as batch_op:
        batch_op.add_column(sa.Column("until", sa.Float(), nullable=True))
        batch_op.add_column(sa.Column("estimates", sa.JSON(), nullable=True))


def downgrade() -> None:
    with op.batch_alter_table("scans", schema=None) as batch_op:
        batch_op.drop_column("estimates")
        batch_op.drop_column("until")
    with op.batch_alter_table("jobs", schema=None) as batch_op:
        batch_op.drop_column("until")
