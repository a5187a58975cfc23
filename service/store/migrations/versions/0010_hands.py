"""hands: users' hands from their URDF (POST /grippers)

Revision ID: 0010
Revises: 0009
Create Date: 2026-12-24

One row per named hand: the uploaded zip (URDF and meshes) and the JSON that names its base link, finger
joint, pad links and open / closed values. Every service process builds the hand model from the row when
a request first names it.
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0010"
down_revision = "0009"
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.create_table(
        "hands",
        sa.Column("name", sa.String(64), nullable=False),
        sa.Column("spec", sa.JSON(), nullable=False),
        sa.Column("archive", sa.LargeBinary(), nullable=False),
        sa.Column("sha256", sa.String(64), nullable=False),
        sa.Column("created_at", sa.DateTime(timezone=True), server_default=sa.func.now(), nullable=False),
        sa.PrimaryKeyConstraint("name", name="pk_hands"),
    )


def downgrade() -> None:
    op.drop_table("hands")
