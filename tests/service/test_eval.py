"""`gtp eval`: a reduced run end to end, its report consistent with its JSON, repeatable under a seed.

Runs on the test database (SQLite, or Postgres through GTP_TEST_DATABASE_URL).
"""

from __future__ import annotations

import importlib
import json
import math
import re
import struct
import sys
from pathlib import Path

import numpy as np
import pytest
import sqlalchemy as sa

from service.cli import main
from service.evaluation import Protocol, catalog_objects, evaluate, folder_objects, write_outputs
from service.evaluation.loading import read_manifest
from service.evaluation.plots import FIGURE_NAME
from service.evaluation.split import (
    CATALOG,
    DEVELOPMENT,
    DEVELOPMENT_MESHES,
    HELD_OUT,
    HELD_OUT_MESHES,
    split_by_rule,
)
from service.evaluation.views import BEST_GRASPS, DPI, MAX_POINTS, MIN_PART_POINTS, figure_pixels
from service.evaluation.views import FIGURE_NAME as PARTS_FIGURE_NAME
from tests.meshes import EXAMPLE_MESHES

# Figures that measure the machine, not the method: left out of the determinism comparison.
VOLATILE = {"query_ms", "direct_ms", "store_ms", "elapsed_s", "date", "query_ms_median", "direct_ms_median"}
# "Same seed, same numbers" holds to about 1e-8 across machines (BLAS and libm differ in the last bits).
DETERMINISM_TOLERANCE = 1e-8
PROTOCOL = Protocol(("paper", "gtp"), seed=0, grasps_per_part=12)


def _clean(database_url: str) -> None:
    engine = sa.create_engine(database_url)
    with engine.begin() as connection:
        for table in ("grasp_blocks", "parts", "objects"):
            connection.execute(sa.text(f"DELETE FROM {table}"))
    engine.dispose()


def _run(database_url, out):
    _clean(database_url)
    report = evaluate(
        catalog_objects(["lightbulb", "screwdriver"]),
        PROTOCOL,
        workdir=out,
        progress=False,
        database_url=database_url,
    )
    write_outputs(report, out, "reduced eval")
    _clean(database_url)
    return report


@pytest.fixture(scope="module")
def reduced(tmp_path_factory, database_url):
    tmp = tmp_path_factory.mktemp("eval")
    return tmp, _run(database_url, tmp / "first"), _run(database_url, tmp / "second")


def _png_size(path: Path) -> tuple[int, int]:
    """(width, height) from a PNG's IHDR chunk."""
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and data[12:16] == b"IHDR"
    return struct.unpack(">II", data[16:24])


def test_the_report_files_are_written_with_two_figures(reduced):
    tmp, _, _ = reduced
    out = tmp / "first"
    assert (out / "report.md").exists() and (out / "results.json").exists()
    assert sorted(p.name for p in out.glob("*.png")) == sorted([FIGURE_NAME, PARTS_FIGURE_NAME])
    assert (out / FIGURE_NAME).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    saved = json.loads((out / "results.json").read_text())
    assert saved["settings"]["seed"] == 0
    assert "views" not in saved  # drawing data stays out of the results
    assert re.fullmatch(r"[0-9a-f]{7,}(-dirty)?|unknown", saved["commit"])
    text = (out / "report.md").read_text()
    assert f"Commit `{saved['commit']}`" in text and "Seed 0" in text
    assert f"![quality histograms]({FIGURE_NAME})" in text


def test_the_parts_figure_is_drawn_at_its_size_and_linked_from_the_report(reduced):
    tmp, _, _ = reduced
    figure = tmp / "first" / PARTS_FIGURE_NAME
    # Two objects: two 3-inch subplots side by side under a half-inch legend band, at 90 dpi.
    assert figure_pixels(2) == (2 * 3 * DPI, round(3.5 * DPI)) == _png_size(figure)
    # Drawn, not blank: the empty 3D boxes are grey and the legend alone colours about 300 pixels;
    # the parts and grasps of the two objects colour some 2000.
    pixels = importlib.import_module("matplotlib.image").imread(figure)[..., :3]
    assert ((pixels.max(axis=-1) - pixels.min(axis=-1)) > 0.2).sum() > 1200
    text = (tmp / "first" / "report.md").read_text()
    assert f"![parts and best grasps]({PARTS_FIGURE_NAME})" in text
    assert f"[parts and best grasps]({PARTS_FIGURE_NAME})" in text.split("## Summary")[0]  # linked at the top


def test_the_figure_keeps_little_of_each_query(reduced):
    _, report, _ = reduced
    assert list(report["views"]) == ["lightbulb", "screwdriver"]
    by_name = {r["name"]: r for r in report["results"] if r["method"] == "gtp"}
    for name, view in report["views"].items():
        assert view["method"] == "gtp" and len(view["parts"]) == by_name[name]["n_query_parts"]
        n_points = sum(len(points) for points in view["parts"])
        assert 0 < n_points <= MAX_POINTS + MIN_PART_POINTS * len(view["parts"])
        assert all(len(point) == 3 for points in view["parts"] for point in points)
        assert len(view["grasps"]) == min(BEST_GRASPS, by_name[name]["n_returned"])
        for grasp in view["grasps"]:
            assert np.asarray(grasp["contacts"]).shape == (2, 3)
            assert grasp["origin"] in ("transferred", "adapted", "planned") and 0 < grasp["quality"] <= 1


def test_the_report_speaks_to_users_and_marks_tuned_data(reduced):
    tmp, _, _ = reduced
    text = (tmp / "first" / "report.md").read_text()
    assert not re.search(r"\bissue\b", text, flags=re.IGNORECASE)
    assert "## Demo catalog (in-sample)" in text
    assert "valid = faithful + adapted" in text
    widest = max(line.count("|") - 1 for line in text.splitlines() if line.startswith("|"))
    assert widest <= 11


def test_fidelity_counts_and_shares_are_what_their_definitions_say(reduced):
    _, report, _ = reduced
    assert len(report["results"]) == 4
    for r in report["results"]:
        assert 0 <= r["faithful"] <= r["valid"] <= r["attempted"] and r["attempted"] > 0
        assert r["faithful"] + r["adapted"] == r["valid"]
        assert len(r["faithful_qualities"]) == r["faithful"] and len(r["adapted_qualities"]) == r["adapted"]
        assert r["p_valid"] == pytest.approx(r["valid"] / r["attempted"])
        assert r["faithful_of_attempted"] == pytest.approx(r["faithful"] / r["attempted"])
        assert r["faithful_of_valid"] == pytest.approx(r["faithful"] / r["valid"] if r["valid"] else 0.0)
        valid_q = r["faithful_qualities"] + r["adapted_qualities"]
        assert r["quality_all"] == pytest.approx(sum(valid_q) / r["attempted"])
        assert r["quality_all_faithful"] == pytest.approx(sum(r["faithful_qualities"]) / r["attempted"])
        assert r["quality_valid"] == pytest.approx(np.mean(valid_q))
        # with no faithful grasp the report says 0.0 (a mean over nothing)
        faithful_mean = np.mean(r["faithful_qualities"]) if r["faithful_qualities"] else 0.0
        assert r["quality_faithful"] == pytest.approx(faithful_mean)
        assert r["quality_precomputed"] == pytest.approx(np.mean(r["precomputed_qualities"]))
        assert all(0 < q <= 1 for q in valid_q)
        assert r["n_returned"] == r["valid"] + r["n_planned"]
        # Invalid (and, faithful-only, adapted) transfers count as zero: "all" never beats its mean.
        assert r["quality_all_faithful"] <= r["quality_all"] <= r["quality_valid"] + 1e-12
        for key, share in r["retrieval"].items():
            assert share is None or 0 <= share <= 1, key
        assert r["retrieval"]["top1_category_or_kind"] <= r["retrieval"]["top3_category_or_kind"]


def test_the_pooled_shares_come_from_the_per_object_counts(reduced):
    _, report, _ = reduced
    assert list(report["sets"]) == [CATALOG]  # one set: no separate pooled group
    for method in PROTOCOL.methods:
        rows = [r for r in report["results"] if r["method"] == method]
        pooled = report["summary"][CATALOG][method]
        attempted = sum(r["attempted"] for r in rows)
        assert pooled["faithful"] == sum(r["faithful"] for r in rows)
        assert pooled["faithful_of_attempted"] == pytest.approx(pooled["faithful"] / attempted)
        assert pooled["faithful_of_valid"] == pytest.approx(pooled["faithful"] / pooled["valid"])
        assert pooled["p_valid"] == pytest.approx(sum(r["valid"] for r in rows) / attempted)
        assert pooled["planned"] == sum(r["n_planned"] for r in rows)


def _row(section: str, name: str, method: str) -> list[str]:
    line = next(x for x in section.splitlines() if x.startswith(f"| {name} | {method} |"))
    return [c.strip() for c in line.strip("|").split("|")]


def test_the_markdown_tables_print_the_json_numbers(reduced):
    tmp, report, _ = reduced
    text = (tmp / "first" / "report.md").read_text()
    table1 = text.split("### Table 1 columns")[1].split("###")[0]
    fidelity = text.split("### Fidelity")[1].split("###")[0]
    for r in report["results"]:
        cells = _row(table1, r["name"], r["method"])
        # object, method, then ours beside the study's: P(valid), q all, q valid, q precomputed.
        assert cells[2::2] == [
            f"{r['p_valid']:.2f}",
            f"{r['quality_all']:.3f}",
            f"{r['quality_valid']:.3f}",
            f"{r['quality_precomputed']:.3f}",
        ]
        cells = _row(fidelity, r["name"], r["method"])
        assert cells[2:8] == [
            str(r["attempted"]),
            str(r["valid"]),
            str(r["faithful"]),
            f"{r['faithful_of_attempted']:.2f}",
            f"{r['faithful_of_valid']:.2f}",
            f"{r['quality_faithful']:.3f}",
        ]
    summary = text.split("## Summary")[1].split("## ")[0]
    for method in PROTOCOL.methods:
        pooled = report["summary"][CATALOG][method]
        cells = _row(summary, "Demo catalog (in-sample)", method)
        assert cells[3:6] == [
            f"{pooled['p_valid']:.2f}",
            f"{pooled['faithful_of_attempted']:.2f}",
            f"{pooled['faithful_of_valid']:.2f}",
        ]


def _assert_close(a, b, where="report"):
    """Equal structure, equal ints and strings, floats within DETERMINISM_TOLERANCE."""
    if isinstance(a, dict):
        assert a.keys() == b.keys(), where
        for key in a:
            if key not in VOLATILE:
                _assert_close(a[key], b[key], f"{where}.{key}")
    elif isinstance(a, list):
        assert len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            _assert_close(x, y, f"{where}[{i}]")
    elif isinstance(a, float) and not isinstance(b, bool):
        assert math.isclose(a, b, rel_tol=DETERMINISM_TOLERANCE, abs_tol=DETERMINISM_TOLERANCE), where
    else:
        assert a == b, where


def test_the_same_seed_gives_the_same_numbers_to_about_1e_8(reduced):
    _, first, second = reduced
    _assert_close(first, second)


def test_without_matplotlib_the_report_is_written_and_says_the_figure_was_skipped(
    reduced, tmp_path, monkeypatch
):
    _, report, _ = reduced
    # A None entry in sys.modules makes `import matplotlib` raise ImportError, as when it is not installed.
    monkeypatch.setitem(sys.modules, "matplotlib", None)
    monkeypatch.setitem(sys.modules, "matplotlib.pyplot", None)
    assert write_outputs(report, tmp_path, "no plots") == {}
    assert not list(tmp_path.glob("*.png"))
    assert json.loads((tmp_path / "results.json").read_text())["results"] == report["results"]
    text = (tmp_path / "report.md").read_text()
    assert "The figure was skipped: matplotlib is not installed" in text and "![" not in text


def test_the_split_is_disjoint_follows_its_rule_and_holds_a_third_out():
    development, held_out = set(DEVELOPMENT_MESHES), set(HELD_OUT_MESHES)
    assert not development & held_out
    assert split_by_rule(development | held_out) == (sorted(development), sorted(held_out))
    assert len(held_out) == len(development | held_out) // 3


def test_the_split_covers_the_example_meshes_and_tags_the_objects():
    manifest = read_manifest(EXAMPLE_MESHES)
    assert len(manifest) == 9 and set(manifest) <= set(DEVELOPMENT_MESHES) | set(HELD_OUT_MESHES)
    objects = {o.name: o for o in folder_objects(EXAMPLE_MESHES, ["wt_nut_screwdriver", "wt_screwdriver"])}
    held, developed = objects["wt_nut_screwdriver"], objects["wt_screwdriver"]
    assert held.subset == HELD_OUT and held.category == "screwdriver"
    assert developed.subset == DEVELOPMENT and developed.face_labels is not None


def test_bad_arguments_are_refused_with_a_message(tmp_path, capsys):
    assert main(["eval", "--methods", "nonsense", "--out", str(tmp_path)]) == 2
    assert "unknown method" in capsys.readouterr().err
    assert main(["eval", "--meshes", str(tmp_path / "missing"), "--out", str(tmp_path)]) == 2
    assert "not a folder" in capsys.readouterr().err
