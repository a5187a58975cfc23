"""The `gtp` command line: serve, db upgrade, demo, ingest DIR, transfer FILE.

Each subcommand is a function that adds its parser to the group; `SUBCOMMANDS` lists them. Adding one
(say `eval` from service/evaluation.py) is: import its `add_*_command(subparsers)` function and append it
to `SUBCOMMANDS`. Its parser sets `func=handler(args) -> int` with `set_defaults`.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

from service.settings import Settings

log = logging.getLogger("gtp.cli")

Subparsers = Any  # argparse._SubParsersAction, private in typeshed


def _service(settings: Settings):  # -> service.usecases.Service
    from service.usecases import Service

    return Service.from_settings(settings)


def _migrate(settings: Settings) -> None:
    from service.store.migrate import upgrade

    upgrade(settings.database_url)


_GRIPPER_HELP = "gripper preset (franka, robotiq-2f85; default robotiq-2f85) or a JSON object"
_WIDTH_HELP = "largest jaw opening, metres; overrides the gripper's"


# ---- serve --------------------------------------------------------------------------------------
def _serve(args: argparse.Namespace) -> int:
    import uvicorn

    from service.api import create_app

    settings = Settings()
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
    print(f"gtp serving at http://{args.host}:{args.port} (API docs at /docs)", file=sys.stderr, flush=True)
    level = settings.log_level.lower()
    if args.workers > 1:
        _share_cores(args.workers)
        # Each process builds its own app from the environment (the factory), with its own pool and index.
        factory = "service.api:create_app"
        uvicorn.run(
            factory, factory=True, workers=args.workers, host=args.host, port=args.port, log_level=level
        )
        return 0
    uvicorn.run(create_app(settings), host=args.host, port=args.port, log_level=level)
    return 0


def _share_cores(processes: int) -> None:
    """GTP_WORKERS counts per process: unless set, the cores are split between the processes, so N
    processes compute as many heavy requests at once (and hold as much memory) as one did."""
    import os

    os.environ.setdefault("GTP_WORKERS", str(max(1, (os.cpu_count() or 1) // processes)))


def add_serve_command(subparsers: Subparsers) -> None:
    parser = subparsers.add_parser("serve", help="run the HTTP server (migrates the database first)")
    parser.add_argument("--host", default="127.0.0.1", help="interface to listen on (default 127.0.0.1)")
    parser.add_argument("--port", type=int, default=8000, help="port to listen on (default 8000)")
    parser.add_argument("--no-migrate", action="store_true", help="do not apply pending migrations first")
    parser.add_argument(
        "--workers",
        type=int,
        default=_cores(),
        help=f"server processes (default: one per core, {_cores()} here); each holds its own memory",
    )
    parser.set_defaults(func=_serve)


def _cores() -> int:
    import os

    return os.cpu_count() or 1


# ---- db -----------------------------------------------------------------------------------------
def _db_upgrade(_args: argparse.Namespace) -> int:
    settings = Settings()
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
    from service.usecases import load_demo

    settings = Settings()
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
        "demo", help="store the demo catalog (seven objects); re-running stores nothing"
    )
    parser.add_argument("--gripper", default=None, help=_GRIPPER_HELP)
    parser.set_defaults(func=_demo)


# ---- ingest -------------------------------------------------------------------------------------
def _ingest(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from gtp.meshio import SUPPORTED_FORMATS
    from service.errors import ServiceError
    from service.usecases import read_mesh, sha256_of, store_object, stored_sha256s

    folder = Path(args.directory)
    if not folder.is_dir():
        print(f"error: {folder} is not a folder", file=sys.stderr)
        return 2
    pattern = "**/*" if args.recursive else "*"
    files = sorted(
        p for p in folder.glob(pattern) if p.is_file() and p.suffix.lower()[1:] in SUPPORTED_FORMATS
    )
    settings = Settings()
    if args.workers:
        return _ingest_queued(settings, files, args)
    service = _service(settings)
    stored = skipped = failed = 0
    try:
        digests = {path: sha256_of(path.read_bytes()) for path in files}
        known = stored_sha256s(service, list(digests.values()))
        for path in tqdm(files, desc="ingest", unit="mesh"):
            if digests[path] in known:
                skipped += 1
                continue
            data = path.read_bytes()
            try:
                loaded = read_mesh(service, data, path.suffix)
                result = store_object(
                    service,
                    data,
                    loaded,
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

    from service.errors import ServiceError
    from service.jobs import follow_jobs, submit_store
    from service.queue import JobQueue
    from service.usecases import mesh_format

    if not settings.broker_url:
        print("error: --workers needs GTP_BROKER_URL (e.g. redis://127.0.0.1:6379/0)", file=sys.stderr)
        return 2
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
        with tqdm(total=len(job_ids), desc="jobs", unit="job") as bar:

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
        "ingest", help="store every mesh in a folder, skipping those already stored"
    )
    parser.add_argument("directory", help="folder of .stl .obj .ply .off .glb files")
    parser.add_argument("--category", default=None, help="category given to every object")
    parser.add_argument("--recursive", action="store_true", help="also read sub-folders")
    parser.add_argument("--grasps-per-part", type=int, default=None, help="default: GTP_GRASPS_PER_PART")
    parser.add_argument("--gripper", default=None, help=_GRIPPER_HELP)
    parser.add_argument("--gripper-width", type=float, default=None, help=_WIDTH_HELP)
    parser.add_argument("--mu", type=float, default=0.5, help="friction coefficient")
    parser.add_argument(
        "--workers",
        action="store_true",
        help="queue every mesh as a job for `gtp worker` processes (GTP_BROKER_URL) and follow them",
    )
    parser.set_defaults(func=_ingest)


# ---- transfer -----------------------------------------------------------------------------------
def _transfer(args: argparse.Namespace) -> int:
    from service.errors import ServiceError
    from service.transfer import transfer_mesh
    from service.usecases import mesh_format, read_mesh
    from service.views import transfer_view

    settings = Settings()
    service = _service(settings)
    path = Path(args.file)
    try:
        loaded = read_mesh(service, path.read_bytes(), mesh_format(path.name, args.format))
        outcome = transfer_mesh(
            service,
            loaded.mesh,
            top_k=args.top_k,
            max_grasps=args.max_grasps,
            gripper=args.gripper,
            gripper_width=args.gripper_width,
            mu=args.mu,
            exclude_object_ids=args.exclude_object_id,
            method=args.method,
        )
    except ServiceError as error:
        print(f"error: {error.detail}", file=sys.stderr)
        return 2
    finally:
        service.close()
    print(json.dumps(transfer_view(outcome, loaded.watertight), indent=None if args.compact else 2))
    print(
        f"{len(outcome.segmentation.parts)} parts, {len(outcome.grasps)} grasps; "  # type: ignore[attr-defined]
        f"transferred {outcome.valid} valid of {outcome.attempted} attempted "
        f"in {outcome.timing_ms['total']:.0f} ms",
        file=sys.stderr,
    )
    return 0


def add_transfer_command(subparsers: Subparsers) -> None:
    parser = subparsers.add_parser(
        "transfer", help="transfer stored grasps onto a mesh file and print the JSON"
    )
    parser.add_argument("file", help="mesh file (.stl .obj .ply .off .glb)")
    parser.add_argument("--format", default=None, help="mesh format when the extension does not say")
    parser.add_argument("--top-k", type=int, default=3, help="stored parts matched per query part")
    parser.add_argument("--max-grasps", type=int, default=100, help="grasps returned at most")
    parser.add_argument("--gripper", default=None, help=_GRIPPER_HELP)
    parser.add_argument("--gripper-width", type=float, default=None, help=_WIDTH_HELP)
    parser.add_argument("--mu", type=float, default=0.5, help="friction coefficient")
    parser.add_argument(
        "--exclude-object-id",
        type=int,
        action="append",
        default=[],
        help="leave this stored object out (repeatable)",
    )
    parser.add_argument(
        "--method",
        default="gtp",
        choices=["gtp", "paper"],
        help="transfer method (default: gtp; paper: the study's)",
    )
    parser.add_argument("--compact", action="store_true", help="print the JSON on one line")
    parser.set_defaults(func=_transfer)


# ---- export -------------------------------------------------------------------------------------
def add_export_command(subparsers: Subparsers) -> None:
    """`gtp export OBJECT_ID [--format json|acronym] [--out FILE]`: a stored object's grasps."""

    def export(args: argparse.Namespace) -> int:
        from service.errors import ServiceError
        from service.export import export_acronym, export_json

        service = _service(Settings())
        try:
            if args.format == "json":
                data = (
                    json.dumps(export_json(service, args.object_id), default=str, indent=2) + "\n"
                ).encode()
            else:
                data = export_acronym(service, args.object_id)
        except ServiceError as error:
            print(f"error: {error.detail}", file=sys.stderr)
            return 2
        finally:
            service.close()
        out = args.out or (None if args.format == "json" else Path(f"object-{args.object_id}.h5"))
        if out is None:
            sys.stdout.write(data.decode())
        else:
            Path(out).write_bytes(data)
            print(f"wrote {out} ({len(data)} bytes)", file=sys.stderr)
        return 0

    parser = subparsers.add_parser(
        "export", help="write a stored object's grasps: v2 JSON or an ACRONYM-style HDF5 file"
    )
    parser.add_argument("object_id", type=int, help="the stored object's id (GET /objects)")
    parser.add_argument("--format", default="json", choices=["json", "acronym"], help="default json")
    parser.add_argument(
        "--out", type=Path, default=None, help="file to write (json default: stdout; acronym: object-ID.h5)"
    )
    parser.set_defaults(func=export)


# ---- eval ---------------------------------------------------------------------------------------
def add_eval_command(subparsers: Subparsers) -> None:
    """`gtp eval`: the leave-one-out evaluation (service/evaluation/) on the catalog or a mesh folder."""

    def run(args: argparse.Namespace) -> int:
        from gtp.transfer import METHODS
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
        )

    parser = subparsers.add_parser(
        "eval", help="run the study's leave-one-out protocol (Table 1) and write a report"
    )
    parser.add_argument("--meshes", help="a folder of meshes to evaluate instead of the demo catalog")
    parser.add_argument(
        "--out", help="output folder for report.md, results.json and the figure "
        "(default eval-out/catalog or eval-out/meshes)"
    )  # fmt: skip
    parser.add_argument("--methods", help="comma-separated transfer methods (default: all)")
    parser.add_argument("--objects", help="comma-separated object names to keep (default: all)")
    parser.add_argument("--seed", type=int, default=0, help="seed of every random step (default 0)")
    parser.add_argument(
        "--top-k", type=int, default=3, help="stored parts matched per query part (default 3)"
    )
    parser.add_argument("--grasps-per-part", type=int, default=64, help="grasps stored per part (default 64)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.set_defaults(func=run)


# ---- worker -------------------------------------------------------------------------------------
def _resend_lost_jobs(settings: Settings) -> None:
    from service.jobs import resend_lost_jobs
    from service.queue import JobQueue

    service = _service(settings)
    try:
        resend_lost_jobs(service, JobQueue(settings))
    finally:
        service.close()


def add_worker_command(subparsers: Subparsers) -> None:
    """`gtp worker [--concurrency N]`: run queued jobs (POST /parts?async=true, gtp ingest --workers)."""

    def worker(args: argparse.Namespace) -> int:
        from service.queue import run_worker

        settings = Settings()
        if not settings.broker_url:
            print(
                "error: set GTP_BROKER_URL (e.g. redis://127.0.0.1:6379/0) to run a worker", file=sys.stderr
            )
            return 2
        if settings.auto_migrate and not args.no_migrate:
            _migrate(settings)
        _resend_lost_jobs(settings)
        run_worker(settings, args.concurrency, loglevel=settings.log_level.upper())
        return 0

    parser = subparsers.add_parser(
        "worker", help="run queued store jobs from GTP_BROKER_URL (start as many as you like, anywhere)"
    )
    parser.add_argument(
        "--concurrency", type=int, default=_cores(), help="jobs run at once (default: one per core)"
    )
    parser.add_argument("--no-migrate", action="store_true", help="do not apply pending migrations first")
    parser.set_defaults(func=worker)


SUBCOMMANDS: list[Callable[[Subparsers], None]] = [
    add_serve_command,
    add_db_command,
    add_demo_command,
    add_ingest_command,
    add_transfer_command,
    add_eval_command,
    add_export_command,
    add_worker_command,
]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="gtp",
        description="gtp: grasp transfer by parts. Settings come from GTP_* environment variables "
        "(see README).",
    )
    subparsers = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for add in SUBCOMMANDS:
        add(subparsers)
    return parser


def _redacted(url: str) -> str:
    from sqlalchemy.engine import make_url

    return make_url(url).render_as_string(hide_password=True)


def main(argv: list[str] | None = None) -> int:
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    logging.getLogger("alembic.runtime.plugins").setLevel(logging.WARNING)
    args = build_parser().parse_args(argv)
    return int(args.func(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
