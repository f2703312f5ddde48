"""An imported scan's source: the manifest's `source` block (a Bonn zip's file, what its images were), kept with
the scan so its manifest and exports carry it.

Revision ID: 0006
Revises: 0005
Create Date: 2026-12-18 05:30:00
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0006"
down_revision = "0005"
branch_labels = None
depends_on = None


def upgrade() -> None:
    with op.batch_alter_table("scans", schema=None) as batch_op:
        batch_op.add_column(sa.Column("source", sa.JSON(), nullable=True))


def downgrade() -> None:
    with op.batch_alter_table("scans", schema=None) as batch_op:
        batch_op.drop_column("source")
