"""grasp blocks: the grasps stored together for a part in one packed value, ids from a counter

Revision ID: 0007
Revises: 0006
Create Date: 2024-08-20

grasps (one row and one 144-byte record per grasp) becomes grasp_blocks: one row per run of grasps of
a part with consecutive ids and one gripper, holding their records packed together
(service.store.packing.pack_block: byte planes, each pose the planner's roll search reproduces kept as
its roll index, one LZMA2 stream; lossless). A grasp keeps its id: the block's first_grasp_id plus its
place in the block. New ids come from the counters row 'grasps', set here to the largest id the grasps
table ever handed out (its sequence), so deleted ids are never reused.

outcomes and grasp_tags keep their grasp_id values; their foreign keys to grasps go (a grasp is no
longer a row), and the store deletes them with their object. On SQLite the two tables are copied and
renamed (batch mode) before grasps is dropped: with foreign keys on, dropping grasps while they still
referenced it would cascade into them. Downgrade expands the blocks back into rows with the same ids
and records, and the foreign keys come back. Neither database returns the dropped table's bytes to the
file system by itself: VACUUM (SQLite) or VACUUM FULL (Postgres) does, once.
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import sqlalchemy as sa
from alembic import op

# The store's codec reads every format version it has written (the header's version byte).
from gtp import tol
from service.app.grippers import gripper_of_label
from service.store.packing import GRASP_RECORD, pack_block, unpack_block

revision = "0007"
down_revision = "0006"
branch_labels = None
depends_on = None

PART_CHUNK = 500  # parts at a time: their grasps are held in memory unpacked

grasps = sa.table(
    "grasps",
    sa.column("id", sa.Integer),
    sa.column("part_id", sa.Integer),
    sa.column("data", sa.LargeBinary),
    sa.column("gripper", sa.Text),
)
blocks = sa.table(
    "grasp_blocks",
    sa.column("first_grasp_id", sa.Integer),
    sa.column("part_id", sa.Integer),
    sa.column("n_grasps", sa.Integer),
    sa.column("gripper", sa.Text),
    sa.column("data", sa.LargeBinary),
)
parts = sa.table("parts", sa.column("id", sa.Integer), sa.column("gripper", sa.Text))
counters = sa.table("counters", sa.column("name", sa.String), sa.column("value", sa.BigInteger))
FOREIGN_KEYS = {"outcomes": "fk_outcomes_grasp_id_grasps", "grasp_tags": "fk_grasp_tags_grasp_id_grasps"}


def _part_chunks(connection: sa.Connection) -> Iterator[dict[int, str | None]]:
    """{part id: gripper label} of every part, PART_CHUNK at a time, in id order (keyset)."""
    last = 0
    while True:
        query = sa.select(parts.c.id, parts.c.gripper).where(parts.c.id > last).order_by(parts.c.id)
        rows = connection.execute(query.limit(PART_CHUNK)).all()
        if not rows:
            return
        yield {int(r.id): r.gripper for r in rows}
        last = rows[-1].id


def _runs(rows: list[sa.Row]) -> Iterator[list[sa.Row]]:
    """The grasp rows (of one part, in id order) cut into runs of consecutive ids and one gripper."""
    run: list[sa.Row] = []
    for row in rows:
        if run and (row.id != run[-1].id + 1 or row.gripper != run[-1].gripper):
            yield run
            run = []
        run.append(row)
    if run:
        yield run


def _block(part_id: int, part_gripper: str | None, run: list[sa.Row]) -> dict:
    gripper = gripper_of_label(run[0].gripper if run[0].gripper is not None else part_gripper)
    records = np.frombuffer(b"".join(r.data for r in run), dtype=GRASP_RECORD)
    depth = None if gripper is None else gripper.centre_depth
    return {
        "first_grasp_id": run[0].id,
        "part_id": part_id,
        "n_grasps": len(run),
        "gripper": run[0].gripper,
        "data": pack_block(records, depth, tol.ROLLS),
    }


def _last_grasp_id(connection: sa.Connection) -> int:
    """The largest grasp id ever handed out: the table's sequence, or its largest id."""
    largest = int(connection.execute(sa.select(sa.func.max(grasps.c.id))).scalar() or 0)
    if connection.dialect.name == "postgresql":
        seq = connection.execute(sa.text("SELECT pg_get_serial_sequence('grasps', 'id')")).scalar()
        if seq:
            value, called = connection.execute(sa.text(f"SELECT last_value, is_called FROM {seq}")).one()
            largest = max(largest, int(value) if called else 0)
    else:
        seq = connection.execute(sa.text("SELECT seq FROM sqlite_sequence WHERE name = 'grasps'")).scalar()
        largest = max(largest, int(seq or 0))
    return largest


def upgrade() -> None:
    op.create_table(
        "counters",
        sa.Column("name", sa.String(32), nullable=False),
        sa.Column("value", sa.BigInteger(), nullable=False),
        sa.PrimaryKeyConstraint("name", name="pk_counters"),
    )
    op.create_table(
        "grasp_blocks",
        sa.Column("first_grasp_id", sa.Integer(), autoincrement=False, nullable=False),
        sa.Column("part_id", sa.Integer(), nullable=False),
        sa.Column("n_grasps", sa.Integer(), nullable=False),
        sa.Column("gripper", sa.Text(), nullable=True),
        sa.Column("data", sa.LargeBinary(), nullable=False),
        sa.ForeignKeyConstraint(
            ["part_id"], ["parts.id"], name="fk_grasp_blocks_part_id_parts", ondelete="CASCADE"
        ),
        sa.PrimaryKeyConstraint("first_grasp_id", name="pk_grasp_blocks"),
    )
    op.create_index("ix_grasp_blocks_part_id", "grasp_blocks", ["part_id"])
    connection = op.get_bind()
    for chunk in _part_chunks(connection):
        query = (
            sa.select(grasps.c.id, grasps.c.part_id, grasps.c.data, grasps.c.gripper)
            .where(grasps.c.part_id.in_(list(chunk)))
            .order_by(grasps.c.part_id, grasps.c.id)
        )
        by_part: dict[int, list[sa.Row]] = {}
        for row in connection.execute(query):
            by_part.setdefault(int(row.part_id), []).append(row)
        new = [_block(p, chunk[p], run) for p, rows in by_part.items() for run in _runs(rows)]
        if new:
            connection.execute(blocks.insert(), new)
    connection.execute(counters.insert(), [{"name": "grasps", "value": _last_grasp_id(connection)}])
    for table, name in FOREIGN_KEYS.items():
        with op.batch_alter_table(table) as batch:
            batch.drop_constraint(name, type_="foreignkey")
    op.drop_index("ix_grasps_part_id", table_name="grasps")
    op.drop_table("grasps")


def downgrade() -> None:
    op.create_table(
        "grasps",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("part_id", sa.Integer(), nullable=False),
        sa.Column("gripper", sa.Text(), nullable=True),
        sa.Column("data", sa.LargeBinary(), nullable=False),
        sa.ForeignKeyConstraint(
            ["part_id"], ["parts.id"], name="fk_grasps_part_id_parts", ondelete="CASCADE"
        ),
        sa.PrimaryKeyConstraint("id", name="pk_grasps"),
        sqlite_autoincrement=True,
    )
    op.create_index("ix_grasps_part_id", "grasps", ["part_id"])
    connection = op.get_bind()
    for chunk in _part_chunks(connection):
        query = sa.select(blocks).where(blocks.c.part_id.in_(list(chunk))).order_by(blocks.c.first_grasp_id)
        rows = []
        for block in connection.execute(query):
            for i, record in enumerate(unpack_block(block.data)):
                rows.append(
                    {
                        "id": block.first_grasp_id + i,
                        "part_id": block.part_id,
                        "data": record.tobytes(),
                        "gripper": block.gripper,
                    }
                )
        if rows:
            connection.execute(grasps.insert(), rows)
    last = int(
        connection.execute(sa.select(counters.c.value).where(counters.c.name == "grasps")).scalar() or 0
    )
    if last:
        if connection.dialect.name == "postgresql":
            connection.execute(
                sa.text("SELECT setval(pg_get_serial_sequence('grasps', 'id'), :v)"), {"v": last}
            )
        else:
            connection.execute(sa.text("DELETE FROM sqlite_sequence WHERE name = 'grasps'"))
            connection.execute(
                sa.text("INSERT INTO sqlite_sequence (name, seq) VALUES ('grasps', :v)"), {"v": last}
            )
    for table, name in FOREIGN_KEYS.items():
        # Knowledge of a grasp no longer stored cannot keep a foreign key to it.
        connection.execute(sa.text(f"DELETE FROM {table} WHERE grasp_id NOT IN (SELECT id FROM grasps)"))
        with op.batch_alter_table(table) as batch:
            batch.create_foreign_key(name, "grasps", ["grasp_id"], ["id"], ondelete="CASCADE")
    op.drop_index("ix_grasp_blocks_part_id", table_name="grasp_blocks")
    op.drop_table("grasp_blocks")
    op.drop_table("counters")
