"""`gtp eval`: a reduced run end to end, its report consistent with its JSON, repeatable under a seed."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest

from service.cli import main
from service.evaluation import catalog_objects, evaluate, write_outputs

TIMING_KEYS = {"query_ms", "direct_ms"}


def run(database_url, tmp_path, name):
    objects = catalog_objects(["lightbulb", "screwdriver"])
    report = evaluate(
        objects,
        methods=["paper", "gtp"],
        workdir=tmp_path / name,
        seed=0,
        grasps_per_part=12,
        progress=False,
        database_url=database_url,
    )
    write_outputs(report, tmp_path / name, "reduced eval")
    return report


@pytest.fixture(scope="module")
def reduced(tmp_path_factory, database_url):
    import sqlalchemy as sa

    def clean():
        engine = sa.create_engine(database_url)
        with engine.begin() as connection:
            for table in ("grasps", "parts", "objects"):
                connection.execute(sa.text(f"DELETE FROM {table}"))
        engine.dispose()

    tmp = tmp_path_factory.mktemp("eval")
    clean()
    first = run(database_url, tmp, "first")
    clean()
    second = run(database_url, tmp, "second")
    clean()
    return tmp, first, second


def test_the_report_files_are_written(reduced):
    tmp, report, _ = reduced
    out = tmp / "first"
    assert (out / "report.md").exists() and (out / "results.json").exists()
    pngs = sorted(p.name for p in out.glob("hist_*.png"))
    assert pngs == [f"hist_{m}_{o}.png" for m in ("gtp", "paper") for o in ("lightbulb", "screwdriver")]
    assert all((out / p).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" for p in pngs)
    saved = json.loads((out / "results.json").read_text())
    assert saved["settings"]["seed"] == 0 and saved["commit"]
    assert "Seed 0" in (out / "report.md").read_text()


def test_figures_are_what_their_definitions_say(reduced):
    _, report, _ = reduced
    assert len(report["results"]) == 4
    for r in report["results"]:
        assert r["attempted"] > 0
        assert len(r["valid_qualities"]) == r["valid"]
        assert r["p_valid"] == pytest.approx(r["valid"] / r["attempted"])
        assert r["quality_all"] == pytest.approx(sum(r["valid_qualities"]) / r["attempted"])
        assert r["quality_valid"] == pytest.approx(np.mean(r["valid_qualities"]))
        assert r["quality_precomputed"] == pytest.approx(np.mean(r["precomputed_qualities"]))
        assert all(0 < q <= 1 for q in r["valid_qualities"])
        # Invalid transfers count as zero, so "all" can never beat "valid".
        assert r["quality_all"] <= r["quality_valid"] + 1e-12


def test_the_markdown_table_prints_the_json_numbers(reduced):
    tmp, report, _ = reduced
    text = (tmp / "first" / "report.md").read_text()
    for r in report["results"]:
        section = text.split(f"## Method `{r['method']}`")[1].split("## ")[0]
        row = next(line for line in section.splitlines() if line.startswith(f"| {r['name']} "))
        cells = [c.strip() for c in row.strip("|").split("|")]
        assert cells[1] == f"{r['p_valid']:.2f}"
        assert cells[3] == f"{r['quality_all']:.3f}"
        assert cells[5] == f"{r['quality_valid']:.3f}"
        assert cells[7] == f"{r['quality_precomputed']:.3f}"
        assert cells[9] == str(r["attempted"])
    pooled = report["summary"]["gtp"]
    match = re.search(r"Pooled P\(valid\) ([0-9.]+) \((\d+) of (\d+)\)", text.split("## Method `gtp`")[1])
    assert match and int(match.group(2)) == pooled["valid"] and int(match.group(3)) == pooled["attempted"]


def test_the_same_seed_gives_the_same_numbers(reduced):
    _, first, second = reduced
    strip = [{k: v for k, v in r.items() if k not in TIMING_KEYS} for r in first["results"]]
    again = [{k: v for k, v in r.items() if k not in TIMING_KEYS} for r in second["results"]]
    assert strip == again


def test_bad_arguments_are_refused_with_a_message(tmp_path, capsys):
    assert main(["eval", "--methods", "nonsense", "--out", str(tmp_path)]) == 2
    assert "unknown method" in capsys.readouterr().err
    assert main(["eval", "--meshes", str(tmp_path / "missing"), "--out", str(tmp_path)]) == 2
