"""`gtp eval`: the study's leave-one-out protocol (its Table 1), through the code path of POST /transfer.

loading  : the objects (the demo catalog, or a folder of meshes with its manifest and part labels)
split    : the committed development / held-out split of the real meshes
protocol : store every object, query each against all the others, time direct planning beside it
metrics  : the figures of one query (fidelity, quality, retrieval) and their pooled summaries
report   : report.md and results.json; plots: the histogram figure; views: the parts-and-grasps figure
           (matplotlib is optional)
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

from service.evaluation.loading import EvalObject, catalog_objects, folder_objects
from service.evaluation.plots import INSTALL_HINT
from service.evaluation.protocol import Protocol, evaluate
from service.evaluation.report import STUDY_TABLE_1, render_markdown, write_outputs
from service.evaluation.seeds import SEEDS_FILE, evaluate_seeds, render_spread, seeds_record, write_seeds

__all__ = [
    "STUDY_TABLE_1",
    "EvalObject",
    "Protocol",
    "catalog_objects",
    "evaluate",
    "folder_objects",
    "render_markdown",
    "run_eval",
    "write_outputs",
]


def run_eval(
    protocol: Protocol,
    *,
    meshes: Path | None,
    out: Path | None,
    names: list[str] | None = None,
    progress: bool = True,
    seeds: int = 1,
) -> int:
    """Run the evaluation on the catalog (meshes None) or a folder, write the report; an exit status.

    seeds: run seeds protocol.seed .. + seeds - 1; the report and figures are the first seed's, and
    seeds.json / seeds.md (service.evaluation.seeds) summarise them all."""
    if seeds < 1:
        print(f"--seeds must be at least 1, not {seeds}", file=sys.stderr)
        return 2
    if meshes is not None and not meshes.is_dir():
        print(f"--meshes {meshes} is not a folder of meshes", file=sys.stderr)
        return 2
    if meshes is not None:
        objects = folder_objects(meshes, names)
        out = out or Path("eval-out") / "meshes"
        title = f"gtp eval: leave-one-out on the meshes in {meshes.name}/"
    else:
        objects = catalog_objects(names)
        out = out or Path("eval-out") / "catalog"
        title = "gtp eval: the study's Table 1 protocol on the demo catalog"
    if len(objects) < 2:
        print("the evaluation needs at least two objects", file=sys.stderr)
        return 2

    workdir = out

    def one(seeded: Protocol) -> dict[str, Any]:
        if seeds > 1:
            print(f"seed {seeded.seed} ({seeded.seed - protocol.seed + 1} of {seeds})", file=sys.stderr)
        return evaluate(objects, seeded, workdir=workdir, progress=progress)

    reports = evaluate_seeds(one, protocol, seeds)
    report = reports[0]
    figures = write_outputs(report, out, title)
    for stale in out.glob("eval.db*"):
        stale.unlink()
    text = render_markdown(report, title, figures)
    print("## Summary" + text.partition("## Summary")[2].split("\n## ")[0])
    paths = " and ".join(str(out / name) for name in figures.values())
    drawn = f"the figures {paths}" if figures else f"no figure (matplotlib is not installed: {INSTALL_HINT})"
    print(f"\nwrote {out / 'report.md'}, {out / 'results.json'} and {drawn}")
    if seeds > 1:
        record = seeds_record(reports)
        write_seeds(record, out)
        print("\n" + render_spread(record).partition("\n\n")[2])
        print(f"wrote {out / 'seeds.md'} and {out / SEEDS_FILE} (seed {protocol.seed}'s report above)")
    return 0
