"""Bytes per stored part, all-in (tables, indexes, TOAST), on SQLite and Postgres.

Loads the demo catalog (64 grasps per part, as `gtp demo`) into a fresh database, then copies its
rows (reflected, so the script runs on any schema revision) until about --parts parts are stored,
and prints table + index bytes per part. Postgres is used when --postgres names a server URL
(a database gtp_bench_storage_<pid> is created there and dropped afterwards).

    .venv/bin/python bench/bench_storage.py --parts 2000
    .venv/bin/python bench/bench_storage.py --parts 2000 --postgres postgresql+psycopg://postgres@127.0.0.1:5432/postgres

--shared stores every mesh in --meshes instead (real scans), then copies their rows the same way: what
a catalog of scans costs, where the kept meshes weigh most. --parts 0 keeps each scan once (a small
database, where each table's and index's first pages weigh on every part).
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import sqlalchemy as sa
from _common import header, meshes_present, parser, skip, table

TABLES = ("objects", "parts", "grasps")
# Where the grasps are: one row per grasp before revision 0007, one row per block of a part's grasps since.
GRASP_TABLES = {"grasps": "id", "grasp_blocks": "first_grasp_id"}


def load_demo_catalog(url: str) -> None:
    """Migrate url and store the demo catalog through the service, 64 grasps per part."""
    from service.app.usecases import Service, load_demo
    from service.settings import Settings
    from service.store.migrate import upgrade

    upgrade(url)
    service = Service.from_settings(Settings(database_url=url, grasps_per_part=64))
    try:
        load_demo(service)
    finally:
        service.close()


def replicate(engine: sa.Engine, n_parts: int) -> int:
    """Copy the stored objects (with parts and grasps) until at least n_parts parts; the count stored."""
    meta = sa.MetaData()
    meta.reflect(engine)
    grasp_table = grasp_table_of(meta)
    objects, parts, grasps = meta.tables["objects"], meta.tables["parts"], meta.tables[grasp_table]
    key = GRASP_TABLES[grasp_table]
    with engine.begin() as db:
        base_objects = [dict(r._mapping) for r in db.execute(sa.select(objects))]
        base_parts = [dict(r._mapping) for r in db.execute(sa.select(parts))]
        base_grasps = [dict(r._mapping) for r in db.execute(sa.select(grasps))]
    copies = max(0, -(-n_parts // max(len(base_parts), 1)) - 1)
    top = {"objects": _max_id(engine, objects), "parts": _max_id(engine, parts)}
    with engine.connect() as db:
        top["grasps"] = int(
            db.scalar(sa.select(sa.func.max(grasps.c[key] + (grasps.c.n_grasps - 1 if key != "id" else 0))))
            or 0
        )
    for copy in range(1, copies + 1):
        shift = {name: copy * value for name, value in top.items()}
        new_objects = [
            {**o, "id": o["id"] + shift["objects"], "sha256": f"{copy:08d}{o['sha256'][8:]}"}
            for o in base_objects
        ]
        new_parts = [
            {**p, "id": p["id"] + shift["parts"], "object_id": p["object_id"] + shift["objects"]}
            for p in base_parts
        ]
        new_grasps = [
            {**g, key: g[key] + shift["grasps"], "part_id": g["part_id"] + shift["parts"]}
            for g in base_grasps
        ]
        with engine.begin() as db:
            db.execute(objects.insert(), new_objects)
            db.execute(parts.insert(), new_parts)
            db.execute(grasps.insert(), new_grasps)
    with engine.connect() as db:
        return int(db.scalar(sa.select(sa.func.count()).select_from(parts)) or 0)


def grasp_table_of(meta: sa.MetaData) -> str:
    """The name of the table the reflected schema keeps grasps in."""
    return next(name for name in GRASP_TABLES if name in meta.tables)


def _max_id(engine: sa.Engine, t: sa.Table) -> int:
    with engine.connect() as db:
        return int(db.scalar(sa.select(sa.func.max(t.c.id))) or 0)


def table_bytes(engine: sa.Engine) -> dict[str, int]:
    """Bytes on disk of the objects, parts and grasps tables with their indexes (and TOAST on Postgres)."""
    meta = sa.MetaData()
    meta.reflect(engine)
    names = dict(zip(TABLES, ("objects", "parts", grasp_table_of(meta)), strict=True))
    with engine.connect() as db:
        if engine.dialect.name == "postgresql":
            size = sa.text("SELECT pg_total_relation_size(:t)")
            return {label: int(db.scalar(size, {"t": t}) or 0) for label, t in names.items()}
        rows = db.execute(
            sa.text("SELECT name, tbl_name FROM sqlite_master WHERE type IN ('table', 'index')")
        )
        label_of = {t: label for label, t in names.items()}
        owner = {name: label_of.get(tbl) for name, tbl in rows}
        sizes = dict.fromkeys(TABLES, 0)
        for name, size in db.execute(sa.text("SELECT name, SUM(pgsize) FROM dbstat GROUP BY name")):
            if owner.get(name) in sizes:
                sizes[str(owner[name])] += int(size)
        return sizes


def load_meshes(url: str, folder: Path) -> None:
    """Migrate url and store every mesh in the folder through the service, 64 grasps per part."""
    from service.app.usecases import Service, store_upload
    from service.settings import Settings
    from service.store.migrate import upgrade

    upgrade(url)
    service = Service.from_settings(Settings(database_url=url, grasps_per_part=64))
    try:
        for path in sorted(folder.glob("*.ply")):
            store_upload(service, path.read_bytes(), "ply", name=path.stem, category=None,
                         grasps_per_part=64, mu=0.5)  # fmt: skip
    finally:
        service.close()


def measure(url: str, n_parts: int, shared: Path | None = None) -> list[str]:
    if shared is None:
        load_demo_catalog(url)
    else:
        load_meshes(url, shared)
    engine = sa.create_engine(url)
    try:
        stored = replicate(engine, n_parts)
        if engine.dialect.name == "postgresql":
            with engine.connect().execution_options(isolation_level="AUTOCOMMIT") as db:
                db.execute(sa.text("VACUUM ANALYZE"))
        sizes = table_bytes(engine)
    finally:
        engine.dispose()
    per = {t: sizes[t] / stored for t in TABLES}
    return [
        engine.dialect.name,
        str(stored),
        *(f"{per[t] / 1000:.2f}" for t in TABLES),
        f"{(per['parts'] + per['grasps']) / 1000:.2f}",
        f"{sum(per.values()) / 1000:.2f}",
    ]


def _postgres_database(server_url: str) -> tuple[str, sa.Engine, str]:
    name = f"gtp_bench_storage_{os.getpid()}"
    admin = sa.create_engine(server_url, isolation_level="AUTOCOMMIT")
    with admin.connect() as db:
        db.execute(sa.text(f"CREATE DATABASE {name}"))
    return (
        sa.engine.make_url(server_url).set(database=name).render_as_string(hide_password=False),
        admin,
        name,
    )


def main() -> None:
    p = parser(__doc__)
    p.add_argument("--parts", type=int, default=2000, help="parts to store (copies of the demo catalog)")
    p.add_argument("--postgres", default=None, help="SQLAlchemy URL of a Postgres server (any database)")
    p.add_argument("--shared", action="store_true", help="store the meshes in --meshes, not the demo")
    args = p.parse_args()
    if args.shared and not meshes_present(args.meshes):
        skip("no meshes to store", args.meshes)
        return
    shared = args.meshes if args.shared else None
    what = f"the meshes in {args.meshes}" if shared else "copies of the demo catalog"
    header(f"bench_storage: bytes per part, {what}, 64 grasps per part, table + indexes (+ TOAST)")
    rows = []
    with tempfile.TemporaryDirectory() as folder:
        rows.append(measure(f"sqlite:///{Path(folder) / 'storage.db'}", args.parts, shared))
    if args.postgres:
        url, admin, name = _postgres_database(args.postgres)
        try:
            rows.append(measure(url, args.parts, shared))
        finally:
            with admin.connect() as db:
                db.execute(sa.text(f"DROP DATABASE IF EXISTS {name} WITH (FORCE)"))
            admin.dispose()
    table(rows, ["database", "parts", "objects KB", "parts KB", "grasps KB", "parts+grasps KB", "all-in KB"])


if __name__ == "__main__":
    main()
