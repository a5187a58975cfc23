"""The ranking index at 10^4, 10^5 and 10^6 stored parts, on SQLite and Postgres.

Per size and database: a fresh migrated database is filled with synthetic parts (occupancy bits of
random superquadrics, each drawn from a pool of POOL solids with a few bits flipped so no two rows are
alike; bulk insert: executemany on SQLite, COPY on Postgres), then it prints
  cold load   the first PartIndex.table() of a new process (max-id probe + every row's bits)
  old loop    the same rows copied one np.frombuffer per row, as the loader did before (for scale)
  grow +100   the next table() after 100 more parts are stored
  probe       the per-request database overhead: table() with nothing new (one max-id probe)
  rank        per query part: the left-out mask and rank_parts over the whole table (median of --queries)
  table MB    memory of the in-memory table (bits + ids); RSS growth of the load beside it

    .venv/bin/python bench/bench_index.py --sizes 10000 100000 1000000 \
        --postgres postgresql+psycopg://postgres@127.0.0.1:5432/postgres
"""

from __future__ import annotations

import os
import resource
import statistics
import tempfile
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import _common  # noqa: F401  (first: it imports gtp before numpy)
import numpy as np
import sqlalchemy as sa
from _common import header, parser, table

from gtp.similarity import N_BYTES, occupancy_bits, rank_parts
from gtp.superquadric import Superquadric
from service.store.packing import pack_frame, pack_points

POOL = 4000
PARTS_PER_OBJECT = 4
CHUNK = 50_000
FLIPS = 16  # bits flipped per synthetic part
PART_COLUMNS = (
    "id", "object_id", "index", "e1", "e2", "a1", "a2", "a3", "frame",
    "n_faces", "n_grasps", "occupancy", "points", "shape_distribution",
)  # fmt: skip


def bit_pool(rng: np.random.Generator) -> np.ndarray:
    """(POOL, N_BYTES) uint8 occupancy bits of random superquadrics (exponents, proportions)."""
    rows = []
    for _ in range(POOL):
        shape = rng.uniform(0.1, 1.9, 2)
        scale = rng.uniform(0.005, 0.1, 3)
        rows.append(occupancy_bits(Superquadric(shape, scale, np.eye(3), np.zeros(3))))
    return np.stack(rows)


def synthetic_bits(pool: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    """(n, N_BYTES) uint8: pool rows with FLIPS random bits flipped each."""
    bits = pool[rng.integers(0, len(pool), n)]
    flat = np.unpackbits(bits, axis=1)
    rows = np.repeat(np.arange(n), FLIPS)
    flat[rows, rng.integers(0, N_BYTES * 8, n * FLIPS)] ^= 1
    return np.packbits(flat, axis=1)


def _rows(first_id: int, bits: np.ndarray) -> Iterator[tuple]:
    frame, points, d2 = pack_frame(np.eye(3), np.zeros(3)), pack_points(np.zeros((0, 3))), bytes(128)
    for i, b in enumerate(bits):
        part_id = first_id + i
        yield (part_id, (part_id - 1) // PARTS_PER_OBJECT + 1, (part_id - 1) % PARTS_PER_OBJECT,
               1.0, 1.0, 0.02, 0.03, 0.05, frame, 100, 0, b.tobytes(), points, d2)  # fmt: skip


def bulk_insert(engine: sa.Engine, first_id: int, bits: np.ndarray) -> None:
    """Objects and parts with ids from first_id, written through the driver in one transaction."""
    n = len(bits)
    objects = range((first_id - 1) // PARTS_PER_OBJECT + 1, (first_id + n - 2) // PARTS_PER_OBJECT + 2)
    object_rows = [(o, f"synthetic {o}", f"{o:064x}", "ply", 100, True) for o in objects]
    raw = engine.raw_connection()
    try:
        cursor = raw.cursor()
        if engine.dialect.name == "sqlite":
            cursor.executemany(
                "INSERT OR IGNORE INTO objects (id, name, sha256, format, n_faces, watertight) "
                "VALUES (?,?,?,?,?,?)",
                object_rows,
            )
            marks = ",".join("?" * len(PART_COLUMNS))
            columns = ",".join(f'"{c}"' for c in PART_COLUMNS)
            cursor.executemany(f"INSERT INTO parts ({columns}) VALUES ({marks})", _rows(first_id, bits))
        else:
            _copy(cursor, "objects (id, name, sha256, format, n_faces, watertight)", object_rows, first_id)
            _copy(
                cursor, "parts ({})".format(",".join(f'"{c}"' for c in PART_COLUMNS)), _rows(first_id, bits)
            )
            top = first_id + n - 1
            cursor.execute(f"SELECT setval('parts_id_seq', {top}), setval('objects_id_seq', {objects[-1]})")
        raw.commit()
    finally:
        raw.close()


def _copy(cursor, target: str, rows, first_id: int = 0) -> None:  # type: ignore[no-untyped-def]
    if target.startswith("objects") and first_id > 1:
        rows = [r for r in rows if (r[0] - 1) * PARTS_PER_OBJECT + 1 >= first_id]  # new objects only
    with cursor.copy(f"COPY {target} FROM STDIN") as copy:
        for row in rows:
            copy.write_row(row)


def populate(engine: sa.Engine, pool: np.ndarray, n: int, rng: np.random.Generator) -> float:
    """Seconds to store n synthetic parts, CHUNK at a time."""
    start = time.perf_counter()
    for first in range(0, n, CHUNK):
        bulk_insert(engine, first + 1, synthetic_bits(pool, min(CHUNK, n - first), rng))
    return time.perf_counter() - start


def old_loop_seconds(engine: sa.Engine) -> float:
    """The loader before this change: fetch every row, then one np.frombuffer copy per row."""
    from service.store.models import PartRow

    start = time.perf_counter()
    with engine.connect() as db:
        rows = db.execute(
            sa.select(PartRow.id, PartRow.object_id, PartRow.occupancy).order_by(PartRow.id)
        ).all()
    bits = np.zeros((len(rows), N_BYTES), dtype=np.uint8)
    for i, row in enumerate(rows):
        bits[i] = np.frombuffer(row.occupancy, dtype=np.uint8)
    np.array([r.id for r in rows]), np.array([r.object_id for r in rows])
    return time.perf_counter() - start


def _rss_mb() -> float:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 1e6


def measure(engine: sa.Engine, n: int, pool: np.ndarray, queries: int, rng: np.random.Generator) -> list[str]:
    from sqlalchemy.orm import Session

    from service.infra.part_index import PartIndex

    fill = populate(engine, pool, n, rng)
    old = old_loop_seconds(engine)
    index = PartIndex(N_BYTES)
    rss = _rss_mb()
    with Session(engine) as session:
        start = time.perf_counter()
        t = index.table(session)
        cold = time.perf_counter() - start
    rss = _rss_mb() - rss
    bulk_insert(engine, n + 1, synthetic_bits(pool, 100, rng))
    with Session(engine) as session:
        start = time.perf_counter()
        t = index.table(session)
        grow = time.perf_counter() - start
        probes = []
        for _ in range(50):
            start = time.perf_counter()
            index.table(session)
            probes.append(time.perf_counter() - start)
    assert len(t.part_ids) == n + 100
    ranks = []
    excluded = np.array([1, 2], dtype=np.int64)
    for q in synthetic_bits(pool, queries, rng):
        start = time.perf_counter()
        left_out = np.isin(t.object_ids, excluded)
        rank_parts(q, t.bits, 12, left_out)
        ranks.append(time.perf_counter() - start)
    table_mb = (t.bits.nbytes + t.part_ids.nbytes + t.object_ids.nbytes) / 1e6
    return [
        engine.dialect.name, f"{n:,}", f"{fill:.1f}", f"{cold:.2f}", f"{old:.2f}", f"{grow * 1e3:.1f}",
        f"{statistics.median(probes) * 1e3:.2f}", f"{statistics.median(ranks) * 1e3:.1f}",
        f"{max(ranks) * 1e3:.1f}", f"{table_mb:.0f}", f"{rss:.0f}",
    ]  # fmt: skip


@contextmanager
def fresh_database(kind: str, postgres: str | None, folder: Path, n: int) -> Iterator[sa.Engine]:
    """A migrated, empty database of the kind, dropped afterwards."""
    from service.store.migrate import upgrade

    if kind == "sqlite":
        url = f"sqlite:///{folder / f'index_{n}.db'}"
        admin, name = None, None
    else:
        assert postgres is not None
        name = f"gtp_bench_index_{os.getpid()}_{n}"
        admin = sa.create_engine(postgres, isolation_level="AUTOCOMMIT")
        with admin.connect() as db:
            db.execute(sa.text(f"CREATE DATABASE {name}"))
        url = sa.make_url(postgres).set(database=name).render_as_string(hide_password=False)
    upgrade(url)
    engine = sa.create_engine(url)
    try:
        yield engine
    finally:
        engine.dispose()
        if admin is not None:
            with admin.connect() as db:
                db.execute(sa.text(f"DROP DATABASE IF EXISTS {name} WITH (FORCE)"))
            admin.dispose()
        else:
            for suffix in ("", "-wal", "-shm"):
                Path(f"{folder / f'index_{n}.db'}{suffix}").unlink(missing_ok=True)


def main() -> None:
    p = parser(__doc__)
    p.add_argument("--sizes", type=int, nargs="+", default=[10_000, 100_000])
    p.add_argument("--postgres", default=None, help="SQLAlchemy URL of a Postgres server (any database)")
    p.add_argument("--no-sqlite", action="store_true", help="only Postgres")
    p.add_argument("--queries", type=int, default=20)
    args = p.parse_args()
    header("bench_index: the ranking index at scale")
    rng = np.random.default_rng(0)
    pool = bit_pool(rng)
    kinds = ([] if args.no_sqlite else ["sqlite"]) + (["postgresql"] if args.postgres else [])
    rows = []
    with tempfile.TemporaryDirectory() as folder:
        for kind in kinds:
            for n in args.sizes:
                with fresh_database(kind, args.postgres, Path(folder), n) as engine:
                    rows.append(measure(engine, n, pool, args.queries, rng))
                print("  ".join(rows[-1]), flush=True)
    table(
        rows,
        ["database", "parts", "fill s", "cold load s", "old loop s", "grow +100 ms", "probe ms",
         "rank ms p50", "rank ms max", "table MB", "RSS +MB"],
    )  # fmt: skip
    print(f"peak RSS {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e3:.0f} MB")


if __name__ == "__main__":
    main()
