"""The `gtp` command line: serve, db upgrade, demo, ingest DIR, recut, transfer|segment|grasps FILE,
eval, eval-compare.

Each subcommand is a function that adds its parser to the group; `SUBCOMMANDS` lists them. Adding one
(say `eval` from service/evaluation/) is: import its `add_*_command(subparsers)` function and append it
to `SUBCOMMANDS`. Its parser sets `func=handler(args) -> int` with `set_defaults`.

A failure the user can fix (a missing file, a bad setting, a database that is not there or not migrated,
a refused mesh, an unreachable server) is one line on stderr, `error: ...` with the fix, and exit code 2.

The geometry, the web app and the database are imported inside the commands that use them, not here:
measured on this machine, `gtp --help` takes 0.2 s this way, and importing them costs another 1.8 s.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import signal
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

from pydantic import ValidationError

from gtp.defaults import DEFAULT_METHOD, DEFAULT_MU, METHODS
from service.settings import Settings

log = logging.getLogger("gtp.cli")

Subparsers = Any  # argparse._SubParsersAction, private in typeshed


class CliError(Exception):
    """A failure the user can fix: printed as one line, exit code 2."""


def _settings() -> Settings:
    try:
        return Settings()
    except ValidationError as error:
        raise CliError(_settings_problem(error)) from None


def _settings_problem(error: ValidationError) -> str:
    import os

    first = error.errors()[0]
    name = "GTP_" + "_".join(str(x) for x in first.get("loc", ())).upper()
    value = os.environ.get(name, first.get("input"))
    return f"the setting {name}={value!r} is not valid: {first.get('msg', 'invalid')}; fix or unset it"


def _service(settings: Settings):  # -> service.app.usecases.Service
    from service.app.usecases import Service

    return Service.from_settings(settings)


def _migrate(settings: Settings) -> None:
    from service.store.migrate import upgrade

    upgrade(settings.database_url)


def _sqlite_file(url: str) -> Path | None:
    """The file of a SQLite URL (None for Postgres or an in-memory SQLite)."""
    from sqlalchemy.engine import make_url

    parsed = make_url(url)
    if parsed.get_backend_name() != "sqlite" or parsed.database in (None, "", ":memory:"):
        return None
    return Path(parsed.database).resolve()


def _pending_migrations(url: str) -> bool:
    """True when the database at the URL lacks tables or migrations of this version of gtp."""
    import sqlalchemy as sa
    from alembic.runtime.migration import MigrationContext
    from alembic.script import ScriptDirectory

    from service.store.migrate import alembic_config

    heads = set(ScriptDirectory.from_config(alembic_config(url)).get_heads())
    engine = sa.create_engine(url)
    # A look at the revision is no news: Alembic's INFO lines on configuring a context would land in
    # the output of every command that reads the database (the upgrades themselves still say so).
    migration_log = logging.getLogger("alembic.runtime.migration")
    level = migration_log.level
    migration_log.setLevel(logging.WARNING)
    try:
        with engine.connect() as connection:
            current = set(MigrationContext.configure(connection).get_current_heads())
    except sa.exc.OperationalError as error:
        raise CliError(
            f"cannot open the database at {_redacted(url)} (GTP_DATABASE_URL): {error.orig}; "
            "check the URL and that the server is running"
        ) from None
    finally:
        migration_log.setLevel(level)
        engine.dispose()
    return current != heads


def _ready_database(settings: Settings, *, create: bool) -> None:
    """Make sure the database exists and is migrated: create and migrate it when `create` (commands that
    store), else say how to get one. Never leaves an empty SQLite file behind."""
    url = settings.database_url
    path = _sqlite_file(url)
    if path is not None and not path.exists():
        if not create:
            raise CliError(
                f"there is no database at {path} (GTP_DATABASE_URL={url}, relative to this folder); run "
                "this in the folder that holds gtp.db, set GTP_DATABASE_URL, pass --url to ask a running "
                "server, or make one here with `gtp demo`"
            )
        _migrate(settings)
        print(f"created and migrated a new database at {path}", file=sys.stderr)
        return
    if _pending_migrations(url):
        if not create:
            raise CliError(
                f"the database at {_redacted(url)} is not migrated to this version of gtp; "
                "run `gtp db upgrade` first"
            )
        _migrate(settings)
        print(f"applied pending migrations to {_redacted(url)}", file=sys.stderr)


def _mesh_file(name: str) -> Path:
    path = Path(name)
    if not path.is_file():
        raise CliError(f"there is no file {path}; give the path of a .stl .obj .ply .off or .glb mesh")
    return path


_GRIPPER_HELP = "gripper preset (franka, robotiq-2f85; default robotiq-2f85) or a JSON object"
_WIDTH_HELP = "largest jaw opening, metres; overrides the gripper's"


# ---- serve --------------------------------------------------------------------------------------
def _serve(args: argparse.Namespace) -> int:
    import uvicorn

    from service.api.application import create_app

    settings = _settings()
    if not settings.api_key:
        banner = "!" * 78
        print(
            f"{banner}\n"
            "WARNING: GTP_API_KEY is not set: anyone who can reach this server can store and\n"
            "         delete objects. Set GTP_API_KEY=<a long random secret> to require\n"
            "         'Authorization: Bearer <key>' on writes.\n"
            f"{banner}",
            file=sys.stderr,
            flush=True,
        )
    if settings.auto_migrate and not args.no_migrate:
        _migrate(settings)
    level = settings.log_level.lower()
    banner = f"gtp serving at http://{args.host}:{args.port} (API docs at /docs, viewer at /view)"
    if args.workers > 1:
        _share_cores(args.workers)
        print(banner, file=sys.stderr, flush=True)
        # Each process builds its own app from the environment (the factory), with its own pool and index.
        factory = "service.api.application:create_app"
        uvicorn.run(
            factory, factory=True, workers=args.workers, host=args.host, port=args.port, log_level=level
        )
        return 0
    app = create_app(settings)
    print(banner, file=sys.stderr, flush=True)
    uvicorn.run(app, host=args.host, port=args.port, log_level=level)
    return 0


def _share_cores(processes: int) -> None:
    """GTP_WORKERS counts per process: unless set, the cores are split between the processes, so N
    processes compute as many heavy requests at once (and hold as much memory) as one did."""
    import os

    os.environ.setdefault("GTP_WORKERS", str(max(1, (os.cpu_count() or 1) // processes)))


def add_serve_command(subparsers: Subparsers) -> None:
    parser = subparsers.add_parser("serve", help="run the HTTP server (migrates the database first)")
    parser.add_argument("--host", default="127.0.0.1", help="interface to listen on")
    parser.add_argument("--port", type=int, default=8000, help="port to listen on")
    parser.add_argument("--no-migrate", action="store_true", help="do not apply pending migrations first")
    parser.add_argument(
        "--workers",
        type=int,
        default=_cores(),
        help="server processes (by default one per core); each holds its own memory",
    )
    parser.set_defaults(func=_serve)


def _cores() -> int:
    import os

    return os.cpu_count() or 1


# ---- db -----------------------------------------------------------------------------------------
def _db_upgrade(_args: argparse.Namespace) -> int:
    settings = _settings()
    _migrate(settings)
    print(f"database at {_redacted(settings.database_url)} is up to date", file=sys.stderr)
    return 0


def add_db_command(subparsers: Subparsers) -> None:
    parser = subparsers.add_parser("db", help="database maintenance")
    db = parser.add_subparsers(dest="db_command", required=True, metavar="COMMAND")
    upgrade = db.add_parser("upgrade", help="apply every pending migration (GTP_DATABASE_URL)")
    upgrade.set_defaults(func=_db_upgrade)


# ---- demo ---------------------------------------------------------------------------------------
def _demo(args: argparse.Namespace) -> int:
    from service.app.usecases import load_demo

    settings = _settings()
    _ready_database(settings, create=True)
    service = _service(settings)
    try:
        stored = load_demo(service, args.gripper)
    finally:
        service.close()
    for item in stored:
        state = "stored" if item.created else "already stored"
        print(f"{state:>15}: object {item.row.id} {item.row.name} ({len(item.row.parts)} parts)")
    return 0


def add_demo_command(subparsers: Subparsers) -> None:
    parser = subparsers.add_parser(
        "demo", help="store the demo catalog (seven objects; migrates first); re-running stores nothing"
    )
    parser.add_argument("--gripper", default=None, help=_GRIPPER_HELP)
    parser.set_defaults(func=_demo)


# ---- recut --------------------------------------------------------------------------------------
def _recut(args: argparse.Namespace) -> int:
    from service.app.recut import recut_stored

    settings = _settings()
    _ready_database(settings, create=False)
    service = _service(settings)
    try:
        results = recut_stored(
            service,
            args.objects,
            grasps_per_part=args.grasps_per_part or settings.grasps_per_part,
            mu=args.mu,
            gripper=args.gripper,
            force=args.force,
            dry_run=args.dry_run,
        )
    finally:
        service.close()
    states: dict[str, int] = {}
    for r in results:
        states[r.state] = states.get(r.state, 0) + 1
        if r.state != "unchanged":
            verb = "would be cut again" if args.dry_run and r.state == "recut" else r.state
            print(f"object {r.object_id} {r.name}: {verb} ({r.parts_before} parts; cut now: {r.parts_after})")
    kept = states.get("kept", 0)
    print(
        f"{states.get('recut', 0)} {'to cut again' if args.dry_run else 'cut again'}, "
        f"{states.get('unchanged', 0)} unchanged, {kept} kept (their grasps carry outcomes or tags: "
        f"--force drops them), {states.get('no mesh', 0)} without a kept mesh, of {len(results)} objects"
    )
    return 0


def add_recut_command(subparsers: Subparsers) -> None:
    parser = subparsers.add_parser(
        "recut",
        help="cut stored objects again with the current segmentation and plan their parts' grasps afresh",
        description="Cut every stored object (or those of --objects) again from its kept mesh with the "
        "current segmentation; where its parts differ from the stored ones, replace its parts and grasps "
        "in one transaction (the object keeps its id; new grasps get new ids). An object whose grasps "
        "carry outcomes or tags, or whose parts carry tags, is kept as it is unless --force (they cannot "
        "follow a new cut); the demo catalog's objects get their generated part names as tags again. "
        "Stop the server first, or restart it after: a running server keeps its index of the old parts.",
    )
    parser.add_argument("--objects", type=int, nargs="+", default=None, help="object ids (unset: all)")
    parser.add_argument("--dry-run", action="store_true", help="only say which objects would change")
    parser.add_argument(
        "--force", action="store_true", help="also objects with outcomes or tags (which are dropped)"
    )
    parser.add_argument(
        "--grasps-per-part",
        type=int,
        default=None,
        help="grasps planned per part (unset: GTP_GRASPS_PER_PART)",
    )
    parser.add_argument("--mu", type=float, default=DEFAULT_MU, help="friction coefficient for planning")
    parser.add_argument(
        "--gripper", default=None, help="gripper preset or JSON (unset: the one its grasps were planned for)"
    )
    parser.set_defaults(func=_recut)


# ---- ingest -------------------------------------------------------------------------------------
def _ingest(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from gtp.meshfile import SUPPORTED_FORMATS
    from service.app.usecases import sha256_of, store_upload, stored_sha256s
    from service.errors import ServiceError

    folder = Path(args.directory)
    if not folder.is_dir():
        raise CliError(f"{folder} is not a folder; give a folder of .stl .obj .ply .off .glb files")
    pattern = "**/*" if args.recursive else "*"
    files = sorted(
        p for p in folder.glob(pattern) if p.is_file() and p.suffix.lower()[1:] in SUPPORTED_FORMATS
    )
    settings = _settings()
    _ready_database(settings, create=True)
    if args.workers:
        return _ingest_queued(settings, files, args)
    service = _service(settings)
    stored = skipped = failed = 0
    try:
        digests = {path: sha256_of(path.read_bytes()) for path in files}
        known = stored_sha256s(service, list(digests.values()))
        for path in tqdm(files, desc="ingest", unit="mesh", disable=args.no_progress):
            if digests[path] in known:
                skipped += 1
                continue
            data = path.read_bytes()
            try:
                result, _ = store_upload(
                    service,
                    data,
                    path.suffix,
                    name=path.stem,
                    category=args.category,
                    grasps_per_part=args.grasps_per_part or settings.grasps_per_part,
                    gripper_width=args.gripper_width,
                    mu=args.mu,
                    gripper=args.gripper,
                )
            except ServiceError as error:
                failed += 1
                tqdm.write(f"skipped {path.name}: {error.detail}", file=sys.stderr)
                continue
            stored += int(result.created)
            skipped += int(not result.created)
            known.add(digests[path])
    finally:
        service.close()
    print(f"{stored} stored, {skipped} already stored, {failed} refused, of {len(files)} mesh files")
    return 1 if failed else 0


def _ingest_queued(settings: Settings, files: list[Path], args: argparse.Namespace) -> int:
    """`gtp ingest --workers`: every mesh queued as a job, then a progress bar over the jobs."""
    from tqdm import tqdm

    from service.app.store_jobs import follow_jobs, submit_store
    from service.app.usecases import mesh_format
    from service.errors import ServiceError
    from service.infra.queue import JobQueue

    if not settings.broker_url:
        raise CliError(
            "--workers needs GTP_BROKER_URL (e.g. redis://127.0.0.1:6379/0); set it, or leave out --workers"
        )
    params = {
        "grasps_per_part": args.grasps_per_part or settings.grasps_per_part,
        "mu": args.mu,
        "gripper": args.gripper,
        "gripper_width": args.gripper_width,
    }
    service, sender = _service(settings), JobQueue(settings)
    job_ids, skipped, failed = [], 0, 0
    try:
        for path in files:
            fields = {"name": path.stem, "category": args.category, "params": params}
            try:
                sub = submit_store(service, sender, path.read_bytes(), mesh_format(path.name, None), **fields)
            except ServiceError as error:
                failed += 1
                print(f"not queued {path.name}: {error.detail}", file=sys.stderr)
                continue
            skipped += int(sub.stored is not None)
            if sub.stored is None and sub.job is not None:
                job_ids.append(sub.job.id)
        names = {}
        with tqdm(total=len(job_ids), desc="jobs", unit="job", disable=args.no_progress) as bar:

            def show(rows: list) -> None:
                ended = [r for r in rows if r.state in ("done", "failed")]
                for r in ended:
                    if r.state == "failed" and r.id not in names:
                        tqdm.write(f"failed {r.name}: {(r.problem or {}).get('detail')}", file=sys.stderr)
                    names[r.id] = r.state
                bar.n = len(ended)
                bar.set_postfix(running=sum(r.state == "running" for r in rows), refresh=False)
                bar.refresh()

            rows = follow_jobs(service, job_ids, show) if job_ids else []
    finally:
        service.close()
    done = sum(r.state == "done" for r in rows)
    failed += len(rows) - done
    print(f"{done} stored by workers, {skipped} already stored, {failed} refused, of {len(files)} mesh files")
    return 1 if failed else 0


def add_ingest_command(subparsers: Subparsers) -> None:
    parser = subparsers.add_parser(
        "ingest", help="store every mesh in a folder, skipping those already stored (migrates first)"
    )
    parser.add_argument("directory", help="folder of .stl .obj .ply .off .glb files")
    parser.add_argument("--category", default=None, help="category given to every object")
    parser.add_argument("--recursive", action="store_true", help="also read sub-folders")
    parser.add_argument(
        "--grasps-per-part",
        type=int,
        default=None,
        help="grasps stored per part (unset: GTP_GRASPS_PER_PART)",
    )
    parser.add_argument("--gripper", default=None, help=_GRIPPER_HELP)
    parser.add_argument("--gripper-width", type=float, default=None, help=_WIDTH_HELP)
    parser.add_argument("--mu", type=float, default=DEFAULT_MU, help="friction coefficient")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar (for logs and CI)")
    parser.add_argument(
        "--workers",
        action="store_true",
        help="queue every mesh as a job for `gtp worker` processes (GTP_BROKER_URL) and follow them",
    )
    parser.set_defaults(func=_ingest)


# ---- transfer, segment, grasps: on the local database or, with --url, on a running server ----------
def _print_json(body: dict[str, Any], compact: bool) -> None:
    print(json.dumps(body, indent=None if compact else 2))


def _remote(args: argparse.Namespace, call: str, **fields: Any) -> dict[str, Any]:
    from gtp.client import Client, GtpError

    path = _mesh_file(args.file)
    with Client(args.url) as client:
        try:
            result = getattr(client, call)(path, **fields)
        except GtpError as error:
            raise CliError(f"the server at {args.url} refused: {error.detail}") from None
    return result.raw


def _local_mesh(service: Any, args: argparse.Namespace) -> Any:  # -> gtp.meshfile.LoadedMesh
    from service.app.usecases import mesh_format, read_mesh

    path = _mesh_file(args.file)
    return read_mesh(service, path.read_bytes(), mesh_format(path.name, args.format))


def _transfer(args: argparse.Namespace) -> int:
    fields: dict[str, Any] = dict(
        top_k=args.top_k,
        max_grasps=args.max_grasps,
        gripper_width=args.gripper_width,
        mu=args.mu,
        method=args.method,
    )
    if args.url:
        if args.gripper is not None:
            fields["gripper"] = args.gripper
        body = _remote(args, "transfer", exclude_object_ids=args.exclude_object_id, **fields)
        _print_json(body, args.compact)
        stats = body["stats"]
        print(
            f"{len(body['grasps'])} grasps; "
            f"transferred {stats['valid']} valid of {stats['attempted']} attempted",
            file=sys.stderr,
        )
        return 0
    from gtp.pipeline import TransferRequest
    from service.api.render import transfer_view
    from service.app.grippers import resolve_gripper
    from service.app.transfers import transfer_mesh

    _mesh_file(args.file)
    settings = _settings()
    _ready_database(settings, create=False)
    service = _service(settings)
    try:
        loaded = _local_mesh(service, args)
        request = TransferRequest(
            top_k=args.top_k,
            max_grasps=args.max_grasps,
            gripper=resolve_gripper(args.gripper, args.gripper_width),
            mu=args.mu,
            exclude_object_ids=args.exclude_object_id,
            method=args.method,
        )
        outcome = transfer_mesh(service, loaded.mesh, request)
    finally:
        service.close()
    _print_json(transfer_view(outcome, loaded.watertight), args.compact)
    print(
        f"{len(outcome.segmentation.parts)} parts, {len(outcome.grasps)} grasps; "  # type: ignore[attr-defined]
        f"transferred {outcome.valid} valid of {outcome.attempted} attempted "
        f"in {outcome.timing_ms['total']:.0f} ms",
        file=sys.stderr,
    )
    return 0


def _segment(args: argparse.Namespace) -> int:
    if args.url:
        _print_json(_remote(args, "segment"), args.compact)
        return 0
    from service.api.render import segment_view
    from service.app.usecases import segment

    _mesh_file(args.file)
    service = _service(_settings())  # segmenting reads no database
    try:
        loaded = _local_mesh(service, args)
        body = segment_view(segment(service, loaded.mesh), loaded)
    finally:
        service.close()
    _print_json(body, args.compact)
    return 0


def _grasps(args: argparse.Namespace) -> int:
    if args.url:
        fields: dict[str, Any] = dict(n=args.n, gripper_width=args.gripper_width, mu=args.mu)
        if args.gripper is not None:
            fields["gripper"] = args.gripper
        _print_json(_remote(args, "grasps", **fields), args.compact)
        return 0
    from service.api.render import plan_view
    from service.app.grippers import resolve_gripper
    from service.app.usecases import plan

    _mesh_file(args.file)
    hand = resolve_gripper(args.gripper, args.gripper_width)
    service = _service(_settings())  # planning reads no database
    try:
        loaded = _local_mesh(service, args)
        result = plan(service, loaded.mesh, args.n, gripper=hand, mu=args.mu)
    finally:
        service.close()
    _print_json(plan_view(result, loaded.watertight), args.compact)
    return 0


def _mesh_command(subparsers: Subparsers, name: str, help_: str, func: Callable) -> argparse.ArgumentParser:
    parser = subparsers.add_parser(name, help=help_)
    parser.add_argument("file", help="mesh file (.stl .obj .ply .off .glb)")
    parser.add_argument(
        "--url",
        default=None,
        help="a running gtp server (e.g. http://127.0.0.1:8000) to ask instead of the local database",
    )
    parser.add_argument("--format", default=None, help="mesh format when the extension does not say")
    parser.add_argument("--compact", action="store_true", help="print the JSON on one line")
    parser.set_defaults(func=func)
    return parser


def _gripper_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--gripper", default=None, help=_GRIPPER_HELP)
    parser.add_argument("--gripper-width", type=float, default=None, help=_WIDTH_HELP)
    parser.add_argument("--mu", type=float, default=DEFAULT_MU, help="friction coefficient")


def add_transfer_command(subparsers: Subparsers) -> None:
    parser = _mesh_command(
        subparsers, "transfer", "transfer stored grasps onto a mesh file and print the JSON", _transfer
    )
    parser.add_argument("--top-k", type=int, default=3, help="stored parts matched per query part")
    parser.add_argument("--max-grasps", type=int, default=100, help="grasps returned at most")
    _gripper_arguments(parser)
    parser.add_argument(
        "--exclude-object-id",
        type=int,
        action="append",
        default=[],
        help="leave this stored object out (repeatable)",
    )
    parser.add_argument(
        "--method", default=DEFAULT_METHOD, choices=list(METHODS), help="transfer method (paper: the study's)"
    )


def add_segment_command(subparsers: Subparsers) -> None:
    _mesh_command(
        subparsers, "segment", "cut a mesh file into superquadric parts and print the JSON", _segment
    )


def add_grasps_command(subparsers: Subparsers) -> None:
    parser = _mesh_command(
        subparsers, "grasps", "plan grasps on a whole mesh file and print the JSON", _grasps
    )
    parser.add_argument("--n", type=int, default=64, help="grasps to plan")
    _gripper_arguments(parser)


# ---- export -------------------------------------------------------------------------------------
def add_export_command(subparsers: Subparsers) -> None:
    """`gtp export OBJECT_ID [--format json|acronym|graspnet|moveit] [--out FILE]`: an object's grasps."""

    suffixes = {"json": None, "moveit": None, "acronym": "h5", "graspnet": "npy"}

    def export(args: argparse.Namespace) -> int:
        from service.app import export as exports
        from service.errors import ServiceError

        service = _service(Settings())
        skipped = 0
        try:
            if args.format == "json":
                body: Any = exports.export_json(service, args.object_id, args.gripper)
            elif args.format == "moveit":
                body, skipped = exports.export_moveit(
                    service, args.object_id, args.gripper, args.frame_id, args.joint_prefix
                )
            elif args.format == "graspnet":
                data, skipped = exports.export_graspnet(service, args.object_id, args.gripper)
            else:
                data = exports.export_acronym(service, args.object_id, args.gripper)
        except ServiceError as error:
            print(f"error: {error.detail}", file=sys.stderr)
            return 2
        finally:
            service.close()
        if args.format in ("json", "moveit"):
            data = (json.dumps(body, default=str, indent=2) + "\n").encode()
        suffix = suffixes[args.format]
        out = args.out or (None if suffix is None else Path(f"object-{args.object_id}.{suffix}"))
        if out is None:
            sys.stdout.write(data.decode())
        else:
            Path(out).write_bytes(data)
            print(f"wrote {out} ({len(data)} bytes)", file=sys.stderr)
        if skipped:
            print(f"left out {skipped} grasps stored without a pose (before v2)", file=sys.stderr)
        return 0

    parser = subparsers.add_parser(
        "export",
        help="write a stored object's grasps: v2 JSON, ACRONYM HDF5, graspnetAPI .npy or MoveIt Grasp JSON",
    )
    parser.add_argument("object_id", type=int, help="the stored object's id (GET /objects)")
    parser.add_argument("--format", default="json", choices=list(suffixes), help="default json")
    parser.add_argument(
        "--out",
        type=Path,
        default=None,
        help="file to write (json, moveit: default stdout; acronym: object-ID.h5; graspnet: object-ID.npy)",
    )
    parser.add_argument("--gripper", default=None, help="only the grasps planned for this gripper")
    parser.add_argument("--frame-id", default=None, help="moveit: the poses' frame (default object_ID)")
    parser.add_argument(
        "--joint-prefix", default="", help="moveit: the robot description's joint prefix, e.g. panda_"
    )
    parser.set_defaults(func=export)


# ---- eval ---------------------------------------------------------------------------------------
def add_eval_command(subparsers: Subparsers) -> None:
    """`gtp eval`: the leave-one-out evaluation (service/evaluation/) on the catalog or a mesh folder."""

    def run(args: argparse.Namespace) -> int:
        from service.evaluation import Protocol, run_eval

        methods = args.methods.split(",") if args.methods else list(METHODS)
        unknown = [m for m in methods if m not in METHODS]
        if unknown:
            print(
                f"unknown method(s) {', '.join(unknown)}; choose from {', '.join(METHODS)}", file=sys.stderr
            )
            return 2
        protocol = Protocol(
            tuple(methods), seed=args.seed, top_k=args.top_k, grasps_per_part=args.grasps_per_part
        )
        return run_eval(
            protocol,
            meshes=Path(args.meshes) if args.meshes else None,
            out=Path(args.out) if args.out else None,
            names=args.objects.split(",") if args.objects else None,
            progress=not args.no_progress,
            seeds=args.seeds,
        )

    parser = subparsers.add_parser(
        "eval", help="run the study's leave-one-out protocol (Table 1) and write a report"
    )
    parser.add_argument("--meshes", help="a folder of meshes to evaluate instead of the demo catalog")
    parser.add_argument(
        "--out", help="output folder for report.md, results.json and the two figures "
        "(unset: eval-out/catalog or eval-out/meshes)"
    )  # fmt: skip
    parser.add_argument("--methods", help="comma-separated transfer methods (unset: all)")
    parser.add_argument("--objects", help="comma-separated object names to keep (unset: all)")
    parser.add_argument("--seed", type=int, default=0, help="seed of every random step")
    parser.add_argument(
        "--seeds", type=int, default=1,
        help="run seeds --seed .. --seed + K - 1 and write seeds.json and seeds.md beside the first seed's "
        "report (compare two such runs with gtp eval-compare)",
    )  # fmt: skip
    parser.add_argument("--top-k", type=int, default=3, help="stored parts matched per query part")
    parser.add_argument("--grasps-per-part", type=int, default=64, help="grasps stored per part")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.set_defaults(func=run)


def add_eval_compare_command(subparsers: Subparsers) -> None:
    """`gtp eval-compare BEFORE AFTER`: two `gtp eval --seeds K` runs paired by seed."""

    def run(args: argparse.Namespace) -> int:
        from service.evaluation.seeds import compare, read_seeds, render_compare

        try:
            rows = compare(read_seeds(Path(args.before)), read_seeds(Path(args.after)))
        except ValueError as error:
            print(f"error: {error}", file=sys.stderr)
            return 2
        print(render_compare(rows, args.before, args.after), end="")
        return 0

    parser = subparsers.add_parser(
        "eval-compare", help="pair two `gtp eval --seeds K` runs by seed: each figure's mean difference"
    )
    parser.add_argument("before", help="seeds.json of the first run, or its --out folder")
    parser.add_argument("after", help="seeds.json of the second run, or its --out folder")
    parser.set_defaults(func=run)


# ---- simulate -----------------------------------------------------------------------------------
def _simulate_mesh(args: argparse.Namespace) -> int:
    """`gtp simulate --mesh FILE --poses FILE`: the trials POST /grasps/simulate runs, as its JSON answer."""
    from gtp.meshfile import MeshError, UnsupportedFormat, load_mesh
    from service.app.grippers import resolve_gripper
    from service.app.pose_evaluation import parse_poses
    from service.app.simulate import simulate_poses
    from service.app.usecases import mesh_format
    from service.errors import ServiceError

    if args.object_ids or args.all:
        raise CliError("--mesh simulates the poses of --poses on a mesh file; leave out object ids and --all")
    if args.poses is None:
        raise CliError("--mesh needs --poses: a JSON file holding an array of 4x4 gripper poses (rows)")
    settings = _settings()
    path = _mesh_file(args.mesh)
    try:
        loaded = load_mesh(path.read_bytes(), mesh_format(path.name, None), max_faces=settings.max_faces)
        answer = simulate_poses(
            loaded.mesh, parse_poses(Path(args.poses).read_bytes()), seed=settings.seed,
            gripper=resolve_gripper(args.gripper), mu=args.mu, mass=args.mass, trials=args.trials,
            pose_noise_mm=args.pose_noise_mm, pose_noise_deg=args.pose_noise_deg,
            engine=args.engine or settings.simulate_engine,
        )  # fmt: skip
    except (MeshError, UnsupportedFormat, ServiceError) as error:
        raise CliError(str(error)) from None
    except OSError as error:
        raise CliError(f"cannot read {args.poses}: {error.strerror}") from None
    text = json.dumps(answer, indent=1)
    if args.out:
        Path(args.out).write_text(text + "\n")
    else:
        print(text)
    stats = answer["stats"]
    held = sum(r["success"] for r in answer["results"])
    print(
        f"{held} of {len(answer['results'])} poses held ({stats['engine']}, {stats['protocol']} protocol, "
        f"{stats['ms_per_trial']:.0f} ms per trial)",
        file=sys.stderr,
    )
    return 0


def _simulate_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of `gtp simulate`."""
    parser.add_argument("object_ids", type=int, nargs="*", metavar="OBJECT_ID", help="stored object ids")
    parser.add_argument("--all", action="store_true", help="every stored object")
    parser.add_argument("--gripper", default=None, help="gripper to try (unset: each grasp's own)")
    parser.add_argument("--mu", type=float, default=DEFAULT_MU, help="friction coefficient of the object")
    parser.add_argument(
        "--close-force", type=float, default=None, help="grip force per finger, N (unset: rated)"
    )
    parser.add_argument(
        "--trials", type=int, default=1, help="physics trials per grasp, one outcome each (more than 1 "
        "needs pose noise; a trial costs tens of milliseconds of one core)",
    )  # fmt: skip
    parser.add_argument(
        "--pose-noise-mm", type=float, default=0.0, help="std of execution noise per trial, millimetres"
    )
    parser.add_argument(
        "--pose-noise-deg", type=float, default=0.0, help="std of execution noise per trial, degrees"
    )
    parser.add_argument(
        "--engine", choices=["mujoco", "pybullet"], default=None,
        help="physics engine (unset: mujoco where it has a model of the hand, else pybullet)",
    )  # fmt: skip
    parser.add_argument("--mass", type=float, default=None, help="object mass, kg (unset: from its volume)")
    parser.add_argument("--mesh", default=None, help="a mesh file: simulate the poses of --poses on it")
    parser.add_argument("--poses", default=None, help="with --mesh: JSON file of 4x4 gripper poses")
    parser.add_argument("--out", default=None, help="with --mesh: write the JSON answer here, not stdout")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar (for logs and CI)")


def add_simulate_command(subparsers: Subparsers) -> None:
    """`gtp simulate [OBJECT_ID ...] [--all] [--trials K --pose-noise-mm M --pose-noise-deg D]`: physics
    trials of stored grasps, K times each with pose noise, each result an outcome; `gtp simulate --mesh FILE
    --poses FILE`: trials of given poses on a mesh file, printed as POST /grasps/simulate answers them."""

    def simulate(args: argparse.Namespace) -> int:
        from tqdm import tqdm

        from gtp.simulation import ShakeTest, SimulationUnavailable
        from service.app.simulate import check_trials, simulate_object
        from service.app.usecases import list_objects

        if not args.mu >= 0 or not (args.close_force is None or args.close_force > 0):
            raise CliError("--mu must be >= 0 and --close-force positive (newtons per finger)")
        if args.mass is not None and not args.mass > 0:
            raise CliError("--mass must be positive (kg)")
        if args.mesh is not None:
            return _simulate_mesh(args)
        if bool(args.object_ids) == args.all:
            raise CliError("give the ids of stored objects to simulate, or --all (not both), or --mesh")
        if not (args.pose_noise_mm >= 0 and args.pose_noise_deg >= 0):
            raise CliError("--pose-noise-mm and --pose-noise-deg must be >= 0")
        test = ShakeTest(
            close_force=args.close_force,
            pose_noise_m=args.pose_noise_mm / 1000,
            pose_noise_deg=args.pose_noise_deg,
        )
        try:
            check_trials(args.trials, test)
        except ValueError as error:
            raise CliError(f"--trials: {error}") from None
        settings = _settings()
        _ready_database(settings, create=False)
        service = _service(settings)
        try:
            ids = args.object_ids or [o.id for o in list_objects(service, limit=1_000_000, offset=0)]
            for object_id in ids:
                with tqdm(desc=f"object {object_id}", unit="grasp", disable=args.no_progress) as bar:

                    def progress(done: int, total: int, bar: Any = bar) -> None:
                        bar.total = total
                        bar.update(done - bar.n)

                    try:
                        summary = simulate_object(
                            service, object_id, gripper=args.gripper, mu=args.mu, test=test,
                            trials=args.trials, progress=progress, mass=args.mass,
                            engine=args.engine or settings.simulate_engine,
                        )  # fmt: skip
                    except SimulationUnavailable as error:
                        raise CliError(str(error)) from None
                print(
                    f"object {object_id}: {summary.passed} of {summary.trials} trials held "
                    f"({summary.simulated} grasps x {args.trials}, {summary.without_pose} without a pose) "
                    f"in {summary.seconds:.1f} s"
                )
        finally:
            service.close()
        return 0

    parser = subparsers.add_parser(
        "simulate",
        help="physics trials (close, lift, shake) of stored grasps, each result recorded as an outcome, or "
        "of given poses on a mesh file (--mesh, --poses)",
    )
    _simulate_arguments(parser)
    parser.set_defaults(func=simulate)


# ---- worker -------------------------------------------------------------------------------------
def _resend_lost_jobs(settings: Settings) -> None:
    from service.app.store_jobs import resend_lost_jobs
    from service.infra.queue import JobQueue

    service = _service(settings)
    try:
        resend_lost_jobs(service, JobQueue(settings))
    finally:
        service.close()


def add_worker_command(subparsers: Subparsers) -> None:
    """`gtp worker [--concurrency N]`: run queued jobs (POST /parts?async=true, gtp ingest --workers)."""

    def worker(args: argparse.Namespace) -> int:
        from service.infra.queue import run_worker

        settings = _settings()
        if not settings.broker_url:
            raise CliError("set GTP_BROKER_URL (e.g. redis://127.0.0.1:6379/0) to run a worker")
        if settings.auto_migrate and not args.no_migrate:
            _migrate(settings)
        _resend_lost_jobs(settings)
        run_worker(settings, args.concurrency, loglevel=settings.log_level.upper())
        return 0

    parser = subparsers.add_parser(
        "worker", help="run queued store jobs from GTP_BROKER_URL (start as many as you like, anywhere)"
    )
    parser.add_argument(
        "--concurrency", type=int, default=_cores(), help="jobs run at once (by default one per core)"
    )
    parser.add_argument("--no-migrate", action="store_true", help="do not apply pending migrations first")
    parser.set_defaults(func=worker)


SUBCOMMANDS: list[Callable[[Subparsers], None]] = [
    add_serve_command,
    add_db_command,
    add_demo_command,
    add_ingest_command,
    add_recut_command,
    add_transfer_command,
    add_segment_command,
    add_grasps_command,
    add_eval_command,
    add_eval_compare_command,
    add_export_command,
    add_simulate_command,
    add_worker_command,
]


def _show_defaults(parser: argparse.ArgumentParser) -> None:
    """Every parser and sub-parser lists each option's default in its --help."""
    parser.formatter_class = argparse.ArgumentDefaultsHelpFormatter
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for sub in action.choices.values():
                _show_defaults(sub)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="gtp",
        description="gtp: grasp transfer by parts. Settings come from GTP_* environment variables "
        "(see README).",
    )
    subparsers = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for add in SUBCOMMANDS:
        add(subparsers)
    _show_defaults(parser)
    return parser


def _redacted(url: str) -> str:
    from sqlalchemy.engine import make_url

    return make_url(url).render_as_string(hide_password=True)


def _run(args: argparse.Namespace) -> int:
    """The subcommand, with every failure the user can fix turned into a CliError."""
    from sqlalchemy.exc import ArgumentError, OperationalError, ProgrammingError

    from service.errors import ServiceError

    try:
        return int(args.func(args) or 0)
    except ServiceError as error:
        raise CliError(error.detail) from None
    except ValidationError as error:
        if error.title != "Settings":
            raise
        raise CliError(_settings_problem(error)) from None
    except ArgumentError:
        raise CliError(
            "GTP_DATABASE_URL is not a database URL; use sqlite:///path/to/gtp.db or "
            "postgresql+psycopg://user:password@host:5432/db, or unset it for ./gtp.db"
        ) from None
    except (OperationalError, ProgrammingError) as error:
        raise CliError(
            f"the database refused: {str(error.orig).strip()}; run `gtp db upgrade` (GTP_DATABASE_URL) "
            "and check that the database is reachable"
        ) from None


def main(argv: list[str] | None = None) -> int:
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    logging.getLogger("alembic.runtime.plugins").setLevel(logging.WARNING)
    logging.getLogger("httpx").setLevel(logging.WARNING)
    args = build_parser().parse_args(argv)
    try:
        code = _run(args)
        sys.stdout.flush()  # a closed pipe shows here, not in the interpreter's last flush
        return code
    except CliError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    except BrokenPipeError:
        # The reader stopped reading (`gtp grasps x.stl | head -1`): end as a program that SIGPIPE
        # stopped, with nothing more on stdout, as the tools in a pipeline do.
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 128 + signal.SIGPIPE


if __name__ == "__main__":
    sys.exit(main())
