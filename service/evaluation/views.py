"""The second figure of a report: per object, its parts and its best grasps, one 3D subplot each.

During the protocol, `view_of` keeps of each query only what the figure draws: a seeded subsample of
the query's surface samples, labelled by part, and the contacts, origin and quality of the first
returned grasps (the order POST /transfer returns them in, best first). That is a few kilobytes per
object; no mesh is held. The views travel in the report dict under "views" but are not written to
results.json (they are drawing data, not results). matplotlib is optional, as for the histograms.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from gtp.outcome import ORIGINS, TransferOutcome
from service.evaluation.plots import SUBSET_TAGS, load_pyplot

FIGURE_NAME = "parts_and_grasps.png"
# Surface samples kept per object: about MAX_POINTS, shared between its parts by their sample
# counts, with at least MIN_PART_POINTS (or all it has) for every part so that a thin part still shows.
MAX_POINTS = 800
MIN_PART_POINTS = 80
BEST_GRASPS = 5
DIGITS = 5  # coordinates are kept to 10 µm in mesh units (metres)
# The view: from a fixed elevation and azimuth (degrees), with equal scaling on the three axes.
ELEVATION, AZIMUTH = 22.0, -58.0
_COLUMNS = 5
SUBPLOT_INCHES = 3.0
LEGEND_INCHES = 0.5
DPI = 90
# Parts in muted colours that none of the grasp colours repeat (no green, orange or black);
# grasps in the histogram figure's colours: faithful green, adapted orange, planned black.
PART_COLOURS = ("#7fa6d6", "#d98cb3", "#a9a9a9", "#b39ddb", "#c9b37e", "#7fc8c8", "#e3a0a0", "#8c8cb8")
ORIGIN_COLOURS = {"transferred": "tab:green", "adapted": "tab:orange", "planned": "black"}
ORIGIN_LABELS = {"transferred": "faithful", "adapted": "adapted", "planned": "planned"}


def view_of(outcome: TransferOutcome, method: str, seed: int) -> dict[str, Any]:
    """What the figure draws of one query, as JSON-ready lists: points per part and the best grasps."""
    parts = outcome.segmentation.parts
    sizes = np.array([len(p.points) for p in parts], dtype=float)
    keep = np.maximum(MIN_PART_POINTS, np.floor(MAX_POINTS * sizes / max(sizes.sum(), 1.0))).astype(int)
    rng = np.random.default_rng(seed)
    points = []
    for part, k in zip(parts, keep, strict=True):
        chosen = rng.choice(len(part.points), min(k, len(part.points)), replace=False)
        points.append(np.round(part.points[np.sort(chosen)], DIGITS).tolist())
    best = range(min(BEST_GRASPS, len(outcome.grasps)))
    grasps = [
        {
            "contacts": np.round(outcome.grasps.contacts[i], DIGITS).tolist(),
            "origin": ORIGINS[int(outcome.origin[i])],
            "quality": float(outcome.grasps.quality[i]),
        }
        for i in best
    ]
    return {"method": method, "parts": points, "grasps": grasps}


def figure_pixels(n_objects: int) -> tuple[int, int]:
    """(width, height) in pixels of the figure of n_objects subplots."""
    columns = min(_COLUMNS, n_objects)
    rows = math.ceil(n_objects / columns)
    return round(columns * SUBPLOT_INCHES * DPI), round((rows * SUBPLOT_INCHES + LEGEND_INCHES) * DPI)


def _equal_box(ax: Any, points: np.ndarray) -> float:
    """Equal scaling: a cube around the points' bounding box; its side (mesh units)."""
    lo, hi = points.min(axis=0), points.max(axis=0)
    centre, half = (lo + hi) / 2, max(float((hi - lo).max()) / 2, 1e-9) * 1.05
    ax.set_xlim(centre[0] - half, centre[0] + half)
    ax.set_ylim(centre[1] - half, centre[1] + half)
    ax.set_zlim(centre[2] - half, centre[2] + half)
    ax.set_box_aspect((1, 1, 1))
    return 2 * half


def _draw_view(ax: Any, title: str, view: dict[str, Any]) -> None:
    """One subplot: the part samples as dots, the best grasps as jaw segments drawn over them."""
    every = np.concatenate([np.asarray(p, dtype=float).reshape(-1, 3) for p in view["parts"]])
    for i, part in enumerate(view["parts"]):
        xyz = np.asarray(part, dtype=float).reshape(-1, 3)
        colour = PART_COLOURS[i % len(PART_COLOURS)]
        ax.scatter(*xyz.T, s=3, color=colour, alpha=0.7, linewidths=0, depthshade=False, zorder=1)
    for grasp in view["grasps"]:
        (a, b), colour = np.asarray(grasp["contacts"]), ORIGIN_COLOURS[grasp["origin"]]
        ax.plot(*np.stack([a, b]).T, color=colour, linewidth=1.8, zorder=3)
        ax.scatter(*np.stack([a, b]).T, s=9, marker="s", color=colour, depthshade=False, zorder=4)
    side = _equal_box(ax, every)
    ax.view_init(elev=ELEVATION, azim=AZIMUTH)
    ax.set_xticks([]), ax.set_yticks([]), ax.set_zticks([])  # the box side is given in the title
    n = len(view["parts"])
    ax.set_title(
        f"{title}\n{n} part{'s' * (n != 1)}, cube side {side * 100:.3g} cm, {view['method']} grasps",
        fontsize=8,
        y=0.93,
    )


def write_parts_figure(report: dict[str, Any], out: Path) -> Path | None:
    """parts_and_grasps.png in out, or None when matplotlib is missing or there is nothing to draw."""
    views: dict[str, dict[str, Any]] = report.get("views") or {}
    plt = load_pyplot() if views else None
    if plt is None:
        return None
    width, height = figure_pixels(len(views))
    columns = min(_COLUMNS, len(views))
    rows = math.ceil(len(views) / columns)
    fig = plt.figure(figsize=(width / DPI, height / DPI), dpi=DPI)
    subsets = {r["name"]: SUBSET_TAGS.get(r["subset"] or "", "") for r in report["results"]}
    for i, (name, view) in enumerate(views.items()):
        ax = fig.add_subplot(rows, columns, i + 1, projection="3d", computed_zorder=False)
        _draw_view(ax, name + (f" ({subsets[name]})" if subsets.get(name) else ""), view)
    handles = [
        plt.Line2D(
            [], [], color=ORIGIN_COLOURS[o], linewidth=1.8, marker="s", label=f"{ORIGIN_LABELS[o]} grasp"
        )
        for o in ORIGINS
    ]
    handles.append(
        plt.Line2D(
            [], [], color=PART_COLOURS[0], marker="o", linestyle="", label="part samples, a colour per part"
        )
    )
    fig.legend(handles=handles, loc="upper center", ncol=4, fontsize=9, frameon=False)
    fig.subplots_adjust(
        left=0, right=1, bottom=0.01, top=1 - LEGEND_INCHES / (height / DPI), wspace=0, hspace=0.08
    )
    path = out / FIGURE_NAME
    fig.savefig(path, dpi=DPI)
    plt.close(fig)
    return path
