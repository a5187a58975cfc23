"""One small-multiples figure per report: grasp quality per object, one subplot each.

matplotlib is an optional extra (`pip install 'gtp[plots]'`): without it the report is written
without the figure and says so. It is imported when a figure is drawn, not with the package, so that
the server and `gtp eval` run without it.
"""

from __future__ import annotations

import importlib
import math
from pathlib import Path
from typing import Any

import numpy as np

FIGURE_NAME = "quality_histograms.png"
INSTALL_HINT = "pip install 'gtp[plots]'"
_BINS = np.linspace(0.0, 1.0, 21)
_COLUMNS = 5
# Series drawn per object: (label, colour); colours from matplotlib's colour-blind-safe tab10 set.
PAPER, GTP_FAITHFUL, GTP_ADAPTED, PRECOMPUTED = (
    ("paper, valid", "tab:blue"),
    ("gtp, faithful", "tab:green"),
    ("gtp, adapted", "tab:orange"),
    ("precomputed", "black"),
)
SUBSET_TAGS = {"development": "dev, in-sample", "held-out": "held-out", "catalog": "in-sample"}


def load_pyplot() -> Any | None:
    """matplotlib.pyplot with the file-only Agg backend, or None when matplotlib is not installed."""
    try:
        matplotlib = importlib.import_module("matplotlib")
    except ImportError:
        return None
    matplotlib.use("Agg")
    return importlib.import_module("matplotlib.pyplot")


def _weights(values: list[float], total: int) -> np.ndarray:
    return np.full(len(values), 1.0 / max(total, 1))


def _draw_object(ax: Any, rows: dict[str, dict[str, Any]]) -> None:
    """One subplot: shares of each method's valid grasps and of the stored ones per quality bin."""
    any_row = next(iter(rows.values()))
    line = {"bins": _BINS, "histtype": "step", "linewidth": 1.4, "zorder": 3}  # lines drawn over the bars
    stored = any_row["precomputed_qualities"]
    ax.hist(stored, color=PRECOMPUTED[1], weights=_weights(stored, len(stored)), **line)
    if "paper" in rows:
        valid = rows["paper"]["faithful_qualities"] + rows["paper"]["adapted_qualities"]
        ax.hist(valid, color=PAPER[1], weights=_weights(valid, len(valid)), **line)
    if "gtp" in rows:
        series = [rows["gtp"]["faithful_qualities"], rows["gtp"]["adapted_qualities"]]
        n = len(series[0]) + len(series[1])
        ax.hist(
            series,
            bins=_BINS,
            stacked=True,
            alpha=0.55,
            color=[GTP_FAITHFUL[1], GTP_ADAPTED[1]],
            weights=[_weights(values, n) for values in series],
        )
    tag = SUBSET_TAGS.get(any_row["subset"] or "", "")
    ax.set_title(any_row["name"] + (f" ({tag})" if tag else ""), fontsize=8)
    ax.tick_params(labelsize=7)
    ax.set_xlim(0, 1)


def write_histograms(report: dict[str, Any], out: Path) -> Path | None:
    """The figure's path in out, or None when matplotlib is missing (nothing is written then)."""
    plt = load_pyplot()
    if plt is None:
        return None
    by_object: dict[str, dict[str, dict[str, Any]]] = {}
    for r in report["results"]:
        by_object.setdefault(r["name"], {})[r["method"]] = r
    n = len(by_object)
    columns = min(_COLUMNS, n)
    rows = math.ceil(n / columns)
    fig, axes = plt.subplots(rows, columns, figsize=(2.9 * columns, 2.2 * rows + 0.7), squeeze=False, dpi=90)
    for ax, methods in zip(axes.flat, by_object.values(), strict=False):
        _draw_object(ax, methods)
    for ax in list(axes.flat)[n:]:
        ax.set_visible(False)
    handles = [
        plt.Line2D([], [], color=PRECOMPUTED[1], label=PRECOMPUTED[0]),
        plt.Line2D([], [], color=PAPER[1], label=PAPER[0]),
        plt.Rectangle((0, 0), 1, 1, color=GTP_FAITHFUL[1], alpha=0.55, label=GTP_FAITHFUL[0]),
        plt.Rectangle((0, 0), 1, 1, color=GTP_ADAPTED[1], alpha=0.55, label=GTP_ADAPTED[0]),
    ]
    fig.legend(handles=handles, loc="upper center", ncol=4, fontsize=9, frameon=False)
    fig.supxlabel("grasp quality", fontsize=9)
    fig.supylabel("share of the series' grasps per bin", fontsize=9)
    fig.tight_layout(rect=(0, 0, 1, 1 - 0.5 / (2.2 * rows + 0.7)))
    path = out / FIGURE_NAME
    fig.savefig(path)
    plt.close(fig)
    return path
