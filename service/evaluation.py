"""`gtp eval`: the study's leave-one-out protocol (its Table 1), through the code path of POST /transfer.

Every object is stored in a fresh database exactly as POST /parts stores it; each is then queried
against all the others (its own parts excluded) exactly as POST /transfer answers it. The report gives,
per object and per transfer method, P(valid), the mean quality of all transferred grasps (invalid = 0),
of the valid ones, and of the object's own precomputed grasps, beside the study's published figures;
the time per query and the time to plan as many grasps directly; top-1 retrieval; segmentation quality
where ground truth is known. Outputs: report.md, results.json and one quality histogram PNG per object.
"""

from __future__ import annotations

import argparse
import csv
import datetime as dt
import json
import subprocess
import sys
import time
from collections.abc import Iterable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import trimesh

from gtp.meshio import SUPPORTED_FORMATS
from service.settings import Settings

# The study's Table 1 (METHOD.md): P(valid), mean quality of all transferred (invalid = 0), of the
# valid transferred, and of the precomputed grasps. Printed beside ours; never used as a result.
STUDY_TABLE_1: dict[str, tuple[float, float, float, float]] = {
    "bottle": (0.70, 0.603, 0.858, 0.963),
    "door handle extender": (0.24, 0.213, 0.875, 0.961),
    "lightbulb": (0.47, 0.419, 0.899, 0.976),
    "mug": (0.76, 0.506, 0.670, 0.966),
    "ring torus": (0.18, 0.133, 0.756, 0.985),  # the study's "ring 1"
    "ring band": (0.21, 0.132, 0.640, 0.976),  # the study's "ring 2"
    "screwdriver": (0.42, 0.368, 0.872, 0.963),
}
STUDY_NAMES = {"ring torus": "ring 1", "ring band": "ring 2"}


@dataclass
class EvalObject:
    """An object of the evaluation: its name, category, bytes as uploaded and optional face labels."""

    name: str
    category: str | None
    data: bytes
    file_format: str
    face_labels: np.ndarray | None = None
    labelled_mesh: trimesh.Trimesh | None = None  # the mesh the labels index (faces as in the file)


@dataclass
class ObjectResult:
    """One object queried with one method; every figure the report prints for it."""

    name: str
    category: str | None
    method: str
    n_query_parts: int
    attempted: int
    valid: int
    p_valid: float
    quality_all: float
    quality_valid: float
    quality_precomputed: float
    n_precomputed: int
    n_returned: int
    n_planned: int
    query_ms: float
    direct_ms: float
    direct_n: int
    direct_quality: float
    category_in_database: bool
    top1_same_category: float | None
    top1_same_kind: float | None
    top1_category_or_kind: float | None
    valid_qualities: list[float] = field(repr=False, default_factory=list)
    precomputed_qualities: list[float] = field(repr=False, default_factory=list)


def commit_id() -> str:
    """The git commit of the working tree, with '+dirty' when it has changes; 'unknown' outside git."""
    root = Path(__file__).resolve().parents[1]
    try:
        head = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"], cwd=root, capture_output=True, text=True, check=True
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no"], cwd=root, capture_output=True, text=True
        ).stdout.strip()
        return head + ("+dirty" if dirty else "")
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


# ---- the objects --------------------------------------------------------------------------------
def catalog_objects(names: Iterable[str] | None = None) -> list[EvalObject]:
    """The demo catalog as uploads (binary PLY), with their ground-truth part labels."""
    from gtp.catalog import demo_catalog
    from service.usecases import export_ply

    wanted = set(names) if names else None
    objects = []
    for item in demo_catalog():
        if wanted is not None and item.name not in wanted:
            continue
        data = export_ply(item.mesh)
        objects.append(EvalObject(item.name, item.category, data, "ply", item.face_labels, item.mesh))
    return objects


def folder_objects(folder: Path, names: Iterable[str] | None = None) -> list[EvalObject]:
    """Every mesh file in a folder; categories from its MANIFEST.tsv and labels from parts/ when present."""
    categories: dict[str, str] = {}
    manifest = folder / "MANIFEST.tsv"
    if manifest.exists():
        with manifest.open(newline="") as handle:
            for row in csv.DictReader(handle, delimiter="\t"):
                categories[row["name"]] = row["category"]
    wanted = set(names) if names else None
    objects = []
    for path in sorted(folder.iterdir()):
        if path.suffix.lower()[1:] not in SUPPORTED_FORMATS or (
            wanted is not None and path.stem not in wanted
        ):
            continue
        labels_path = folder / "parts" / f"{path.stem}.face_labels.npy"
        labels = labelled = None
        if labels_path.exists():
            labels = np.load(labels_path)
            labelled = trimesh.load(path, force="mesh", process=False)
        objects.append(
            EvalObject(
                path.stem,
                categories.get(path.stem),
                path.read_bytes(),
                path.suffix[1:].lower(),
                labels,
                labelled,
            )
        )
    return objects


# ---- the protocol -------------------------------------------------------------------------------
def _top1_rates(
    outcome: Any,
    category: str | None,
    categories: dict[int, str | None],
    kinds: dict[int, str],
    query_kinds: list[str],
) -> tuple[float | None, float | None, float | None]:
    """Shares of query parts whose best match is of the same category, primitive kind, or either."""
    same_category = same_kind = either = n = 0
    for part_matches, kind in zip(outcome.matches, query_kinds, strict=True):
        if not part_matches:
            continue
        best = part_matches[0]
        n += 1
        cat = category is not None and categories.get(best.object_id) == category
        knd = kinds.get(best.part_id) == kind
        same_category += int(cat)
        same_kind += int(knd)
        either += int(cat or knd)
    if n == 0:
        return None, None, None
    return same_category / n, same_kind / n, either / n


def evaluate(
    objects: list[EvalObject],
    *,
    methods: list[str],
    workdir: Path,
    seed: int = 0,
    top_k: int = 3,
    grasps_per_part: int = 64,
    gripper_width: float = 0.085,
    mu: float = 0.5,
    progress: bool = True,
    database_url: str | None = None,
) -> dict[str, Any]:
    """Every figure of the leave-one-out protocol over the objects, as a JSON-ready dict.

    The objects are stored in a fresh SQLite file in workdir, or in the (empty) database at
    database_url when one is given.
    """
    from tqdm import tqdm

    from gtp.grasps import plan_grasps
    from gtp.similarity import primitive_kind
    from service.store import repositories
    from service.store.migrate import upgrade
    from service.transfer import transfer_mesh
    from service.usecases import Service, read_mesh, store_object

    workdir.mkdir(parents=True, exist_ok=True)
    if database_url is None:
        for stale in workdir.glob("eval.db*"):
            stale.unlink()
        database_url = f"sqlite:///{workdir / 'eval.db'}"
    url = database_url
    upgrade(url)
    commit = commit_id()  # the code as it is when the run starts
    settings = Settings(database_url=url, seed=seed, grasps_per_part=grasps_per_part)
    service = Service.from_settings(settings)
    started = time.perf_counter()
    try:
        steps = len(objects) * (1 + len(methods))
        bar = tqdm(total=steps, desc="gtp eval", unit="step", disable=not progress, file=sys.stderr)
        stored: dict[str, Any] = {}
        loaded: dict[str, Any] = {}
        segmentation_scores: dict[str, dict[str, Any]] = {}
        for obj in objects:
            bar.set_postfix_str(f"store {obj.name}")
            loaded[obj.name] = read_mesh(service, obj.data, obj.file_format)
            t0 = time.perf_counter()
            stored[obj.name] = store_object(
                service,
                obj.data,
                loaded[obj.name],
                name=obj.name,
                category=obj.category,
                grasps_per_part=grasps_per_part,
                gripper_width=gripper_width,
                mu=mu,
            )
            store_ms = (time.perf_counter() - t0) * 1e3
            if obj.face_labels is not None and obj.labelled_mesh is not None:
                segmentation_scores[obj.name] = _segmentation_score(obj, seed)
            segmentation_scores.setdefault(obj.name, {})["store_ms"] = store_ms
            bar.update(1)

        categories: dict[int, str | None] = {}
        kinds: dict[int, str] = {}
        precomputed: dict[str, list[float]] = {}
        with service.db.read() as session:
            for obj in objects:
                row = stored[obj.name].row
                categories[row.id] = obj.category
                part_ids = [p.id for p in row.parts]
                qualities: list[float] = []
                for part_id, part_row in repositories.get_parts_with_grasps(session, part_ids).items():
                    kinds[part_id] = primitive_kind(repositories.superquadric_of(part_row))
                    qualities += repositories.grasps_of(part_row)[0].quality.tolist()
                precomputed[obj.name] = qualities

        object_categories = {o.name: o.category for o in objects}
        results: list[ObjectResult] = []
        for method in methods:
            for obj in objects:
                bar.set_postfix_str(f"{method}: {obj.name}")
                mesh = loaded[obj.name].mesh
                t0 = time.perf_counter()
                outcome = transfer_mesh(
                    service,
                    mesh,
                    top_k=top_k,
                    max_grasps=10**9,
                    gripper_width=gripper_width,
                    mu=mu,
                    exclude_object_ids=[stored[obj.name].row.id],
                    method=method,
                    seed=seed,
                )
                query_ms = (time.perf_counter() - t0) * 1e3
                carried = outcome.grasps.quality[outcome.transferred]
                n_returned = len(outcome.grasps)
                t0 = time.perf_counter()
                direct = plan_grasps(
                    mesh,
                    max(n_returned, 1),
                    gripper_width=gripper_width,
                    mu=mu,
                    rng=np.random.default_rng(seed),
                )
                direct_ms = (time.perf_counter() - t0) * 1e3
                query_kinds = [primitive_kind(p.superquadric) for p in outcome.segmentation.parts]
                top1_cat, top1_kind, top1_either = _top1_rates(
                    outcome, obj.category, categories, kinds, query_kinds
                )
                others = {c for other, c in object_categories.items() if other != obj.name}
                own = precomputed[obj.name]
                results.append(
                    ObjectResult(
                        name=obj.name,
                        category=obj.category,
                        method=method,
                        n_query_parts=len(outcome.segmentation.parts),
                        attempted=outcome.attempted,
                        valid=outcome.valid,
                        p_valid=outcome.valid / outcome.attempted if outcome.attempted else 0.0,
                        quality_all=float(carried.sum() / outcome.attempted) if outcome.attempted else 0.0,
                        quality_valid=float(carried.mean()) if len(carried) else 0.0,
                        quality_precomputed=float(np.mean(own)) if own else 0.0,
                        n_precomputed=len(own),
                        n_returned=n_returned,
                        n_planned=int((~outcome.transferred).sum()),
                        query_ms=query_ms,
                        direct_ms=direct_ms,
                        direct_n=len(direct.grasps),
                        direct_quality=float(direct.grasps.quality.mean()) if len(direct.grasps) else 0.0,
                        category_in_database=obj.category is not None and obj.category in others,
                        top1_same_category=top1_cat,
                        top1_same_kind=top1_kind,
                        top1_category_or_kind=top1_either,
                        valid_qualities=carried.tolist(),
                        precomputed_qualities=list(own),
                    )
                )
                bar.update(1)
        bar.close()
    finally:
        service.close()
    return {
        "settings": {
            "seed": seed,
            "top_k": top_k,
            "grasps_per_part": grasps_per_part,
            "gripper_width": gripper_width,
            "mu": mu,
            "methods": methods,
            "objects": [o.name for o in objects],
        },
        "commit": commit,
        "date": dt.datetime.now(dt.UTC).strftime("%Y-%m-%d %H:%M UTC"),
        "elapsed_s": time.perf_counter() - started,
        "results": [asdict(r) for r in results],
        "segmentation": segmentation_scores,
        "summary": summarise(results),
    }


def _segmentation_score(obj: EvalObject, seed: int) -> dict[str, Any]:
    from gtp.segmentation import score_segmentation, segment_mesh

    assert obj.labelled_mesh is not None and obj.face_labels is not None
    seg = segment_mesh(obj.labelled_mesh, seed=seed)
    mean, per_part = score_segmentation(seg.face_labels, obj.face_labels)
    return {
        "iou": mean,
        "per_part": per_part.tolist(),
        "n_parts": len(seg.parts),
        "n_true_parts": len(per_part),
    }


def summarise(results: list[ObjectResult]) -> dict[str, dict[str, float]]:
    """Per method: P(valid) pooled over all attempts, and the means over objects of each column."""
    summary: dict[str, dict[str, float]] = {}
    for method in sorted({r.method for r in results}):
        rows = [r for r in results if r.method == method]
        attempted = sum(r.attempted for r in rows)
        top1 = [r.top1_same_category for r in rows if r.top1_same_category is not None]
        kind = [r.top1_same_kind for r in rows if r.top1_same_kind is not None]
        either = [r.top1_category_or_kind for r in rows if r.top1_category_or_kind is not None]
        summary[method] = {
            "attempted": attempted,
            "valid": sum(r.valid for r in rows),
            "p_valid_pooled": sum(r.valid for r in rows) / attempted if attempted else 0.0,
            "p_valid_min": min(r.p_valid for r in rows),
            "quality_valid_mean": float(np.mean([r.quality_valid for r in rows])),
            "quality_precomputed_mean": float(np.mean([r.quality_precomputed for r in rows])),
            "query_ms_median": float(np.median([r.query_ms for r in rows])),
            "direct_ms_median": float(np.median([r.direct_ms for r in rows])),
            "min_returned": min(r.n_returned for r in rows),
            "top1_same_category": float(np.mean(top1)) if top1 else float("nan"),
            "top1_same_kind": float(np.mean(kind)) if kind else float("nan"),
            "top1_category_or_kind": float(np.mean(either)) if either else float("nan"),
            "direct_quality_mean": float(np.mean([r.direct_quality for r in rows])),
            "objects": len(rows),
            "objects_p_valid_ge_0.9": sum(r.p_valid >= 0.9 for r in rows),
            "objects_quality_valid_ge_0.9": sum(r.quality_valid >= 0.9 for r in rows),
            "objects_quality_ge_0.9_direct": sum(r.quality_valid >= 0.9 * r.direct_quality for r in rows),
            "objects_returned_ge_20": sum(r.n_returned >= 20 for r in rows),
        }
    return summary


# ---- the outputs --------------------------------------------------------------------------------
def _f(value: float | None, digits: int = 3) -> str:
    return "–" if value is None or (isinstance(value, float) and np.isnan(value)) else f"{value:.{digits}f}"


def render_markdown(report: dict[str, Any], title: str) -> str:
    """The Markdown report of an evaluation dict."""
    s = report["settings"]
    lines = [
        f"# {title}",
        "",
        f"Commit `{report['commit']}`, {report['date']}, {report['elapsed_s']:.0f} s. Seed {s['seed']}, "
        f"top_k {s['top_k']}, {s['grasps_per_part']} stored grasps per part, gripper width "
        f"{s['gripper_width']} m, mu {s['mu']}. Each object is queried against all the others with its own "
        "parts excluded, through the code path of POST /transfer. P(valid) = valid / attempted over every "
        "stored grasp carried over; 'all' counts invalid transfers as quality 0; 'precomputed' is the mean "
        "quality of the object's own stored grasps. Study figures are its published Table 1.",
        "",
    ]
    by_method: dict[str, list[dict[str, Any]]] = {}
    for r in report["results"]:
        by_method.setdefault(r["method"], []).append(r)
    for method, rows in by_method.items():
        lines += [
            f"## Method `{method}`",
            "",
            "| object | P(valid) | study | q all | study | q valid | study | q precomputed | study "
            "| attempted | returned (planned) | query ms | direct ms | q direct | category stored |",
            "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
        ]
        for r in rows:
            study = STUDY_TABLE_1.get(r["name"])
            st = [_f(v, 2 if i == 0 else 3) for i, v in enumerate(study)] if study else ["–"] * 4
            label = r["name"] + (f" ({STUDY_NAMES[r['name']]})" if r["name"] in STUDY_NAMES else "")
            lines.append(
                f"| {label} | {_f(r['p_valid'], 2)} | {st[0]} | {_f(r['quality_all'])} | {st[1]} | "
                f"{_f(r['quality_valid'])} | {st[2]} | {_f(r['quality_precomputed'])} | {st[3]} | "
                f"{r['attempted']} | {r['n_returned']} ({r['n_planned']}) | {r['query_ms']:.0f} | "
                f"{r['direct_ms']:.0f} | {_f(r['direct_quality'])} | "
                f"{'yes' if r['category_in_database'] else 'no'} |"
            )
        m = report["summary"][method]
        lines += [
            "",
            f"Pooled P(valid) {_f(m['p_valid_pooled'], 3)} ({m['valid']} of {m['attempted']}), "
            f"lowest {_f(m['p_valid_min'], 2)}; mean quality of valid transfers "
            f"{_f(m['quality_valid_mean'])} against {_f(m['quality_precomputed_mean'])} precomputed; "
            f"median query {m['query_ms_median']:.0f} ms against {m['direct_ms_median']:.0f} ms to plan "
            f"as many grasps directly; every object got at least {m['min_returned']} grasps. Top-1 match "
            f"of the same category: {_f(m['top1_same_category'], 2)}; of the same primitive kind: "
            f"{_f(m['top1_same_kind'], 2)}; of either: {_f(m['top1_category_or_kind'], 2)} (means over "
            "objects of the shares of their query parts).",
            "",
            f"Against the targets of issue 5, of {m['objects']} objects: P(valid) >= 0.9 for "
            f"{m['objects_p_valid_ge_0.9']}; mean quality of valid transfers >= 0.9 for "
            f"{m['objects_quality_valid_ge_0.9']} and >= 90% of direct planning's "
            f"({_f(m['direct_quality_mean'])} on average) for {m['objects_quality_ge_0.9_direct']}; "
            "at least 20 grasps returned for "
            f"{m['objects_returned_ge_20']}.",
            "",
        ]
        for r in rows:
            lines.append(f"![{r['name']} ({method})](hist_{method}_{_slug(r['name'])}.png)")
        lines.append("")
    if len(by_method) > 1:
        names = list(by_method)
        header = " | ".join(f"P(valid) {m} | q valid {m} | top-1 cat. or kind {m}" for m in names)
        lines += [
            "## Side by side",
            "",
            f"| object | {header} |",
            "|---|" + "---|" * (3 * len(names)),
        ]
        for i, r0 in enumerate(by_method[names[0]]):
            cells = []
            for m in names:
                r = by_method[m][i]
                cells += [_f(r["p_valid"], 2), _f(r["quality_valid"]), _f(r["top1_category_or_kind"], 2)]
            lines.append(f"| {r0['name']} | " + " | ".join(cells) + " |")
        lines.append("")
    seg = {k: v for k, v in report["segmentation"].items() if "iou" in v}
    if seg:
        lines += [
            "## Segmentation against ground truth",
            "",
            "Mean per-part IoU of face labels after one-to-one matching of predicted to true parts.",
            "",
            "| object | IoU | parts (true) | per true part |",
            "|---|---|---|---|",
        ]
        for name, v in seg.items():
            per = ", ".join(f"{x:.2f}" for x in v["per_part"])
            lines.append(f"| {name} | {v['iou']:.3f} | {v['n_parts']} ({v['n_true_parts']}) | {per} |")
        lines += ["", f"Mean over {len(seg)} objects: {np.mean([v['iou'] for v in seg.values()]):.3f}.", ""]
    return "\n".join(lines)


def _slug(name: str) -> str:
    return "".join(c if c.isalnum() else "_" for c in name)


def write_histograms(report: dict[str, Any], out: Path) -> list[Path]:
    """One PNG per object and method: quality of valid transferred grasps against precomputed ones."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = []
    bins = np.linspace(0, 1, 21)
    for r in report["results"]:
        fig, ax = plt.subplots(figsize=(4.8, 3.2), dpi=100)
        ax.hist(
            r["precomputed_qualities"],
            bins=bins,
            alpha=0.6,
            label=f"precomputed ({r['n_precomputed']})",
            density=True,
        )
        ax.hist(
            r["valid_qualities"],
            bins=bins,
            alpha=0.6,
            label=f"valid transferred ({r['valid']})",
            density=True,
        )
        ax.set_xlabel("grasp quality")
        ax.set_ylabel("density")
        ax.set_title(f"{r['name']} — {r['method']}")
        ax.legend(loc="upper left", fontsize=8)
        fig.tight_layout()
        path = out / f"hist_{r['method']}_{_slug(r['name'])}.png"
        fig.savefig(path)
        plt.close(fig)
        paths.append(path)
    return paths


def write_outputs(report: dict[str, Any], out: Path, title: str) -> None:
    out.mkdir(parents=True, exist_ok=True)
    (out / "results.json").write_text(json.dumps(report, indent=1))
    (out / "report.md").write_text(render_markdown(report, title))
    write_histograms(report, out)


# ---- the command --------------------------------------------------------------------------------
def _eval(args: argparse.Namespace) -> int:
    from gtp.transfer import METHODS

    methods = args.methods.split(",") if args.methods else list(METHODS)
    unknown = [m for m in methods if m not in METHODS]
    if unknown:
        print(f"unknown method(s) {', '.join(unknown)}; choose from {', '.join(METHODS)}", file=sys.stderr)
        return 2
    names = args.objects.split(",") if args.objects else None
    if args.meshes:
        folder = Path(args.meshes)
        if not folder.is_dir():
            print(f"--meshes {folder} is not a folder of meshes", file=sys.stderr)
            return 2
        objects = folder_objects(folder, names)
        out = Path(args.out) / "meshes"
        title = f"gtp eval: leave-one-out on the meshes in {folder.name}/"
    else:
        objects = catalog_objects(names)
        out = Path(args.out) / "catalog"
        title = "gtp eval: the study's Table 1 protocol on the demo catalog"
    if len(objects) < 2:
        print("the evaluation needs at least two objects", file=sys.stderr)
        return 2
    report = evaluate(
        objects,
        methods=methods,
        workdir=out,
        seed=args.seed,
        top_k=args.top_k,
        grasps_per_part=args.grasps_per_part,
        progress=not args.no_progress,
    )
    write_outputs(report, out, title)
    for stale in out.glob("eval.db*"):
        stale.unlink()
    print(render_markdown(report, title).split("\n## Segmentation")[0])
    print(f"\nwrote {out / 'report.md'}, {out / 'results.json'} and {len(report['results'])} histograms")
    return 0


def add_eval_command(subparsers: Any) -> None:
    parser = subparsers.add_parser(
        "eval", help="run the study's leave-one-out protocol (Table 1) and write a report"
    )
    parser.add_argument("--meshes", help="a folder of meshes to evaluate instead of the demo catalog")
    parser.add_argument("--out", default="eval-out", help="output folder (default eval-out/)")
    parser.add_argument("--methods", help="comma-separated transfer methods (default: all)")
    parser.add_argument("--objects", help="comma-separated object names to keep (default: all)")
    parser.add_argument("--seed", type=int, default=0, help="seed of every random step (default 0)")
    parser.add_argument(
        "--top-k", type=int, default=3, help="stored parts matched per query part (default 3)"
    )
    parser.add_argument("--grasps-per-part", type=int, default=64, help="grasps stored per part (default 64)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.set_defaults(func=_eval)
