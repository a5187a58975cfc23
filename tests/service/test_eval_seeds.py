"""`gtp eval --seeds K` and `gtp eval-compare`: several seeds of one evaluation, two runs paired by seed.

The runs store their objects in the eval's own SQLite file (as `gtp eval` does); test_eval.py covers the
evaluation itself on the test database.
"""

from __future__ import annotations

import copy
import json
import math

import pytest

from service.cli import main
from service.evaluation import Protocol, catalog_objects, evaluate
from service.evaluation.seeds import compare, read_seeds

OBJECTS = "lightbulb,screwdriver"


@pytest.fixture(scope="module")
def two_seeds(tmp_path_factory):
    out = tmp_path_factory.mktemp("seeds")
    argv = ["eval", "--objects", OBJECTS, "--methods", "gtp", "--grasps-per-part", "8"]
    assert main([*argv, "--seed", "3", "--seeds", "2", "--out", str(out), "--no-progress"]) == 0
    return out


def test_each_seed_of_a_run_is_the_single_seed_run_of_that_seed(two_seeds, tmp_path) -> None:
    record = read_seeds(two_seeds)
    assert sorted(record["summaries"]) == ["3", "4"]
    single = evaluate(
        catalog_objects(OBJECTS.split(",")),
        Protocol(("gtp",), seed=4, grasps_per_part=8),
        workdir=tmp_path,
        progress=False,
    )
    got, want = record["summaries"]["4"]["catalog"]["gtp"], single["summary"]["catalog"]["gtp"]
    for figure in ("attempted", "valid", "faithful", "p_valid"):
        assert got[figure] == want[figure]
    # The report beside seeds.json is the first seed's.
    assert json.loads((two_seeds / "results.json").read_text())["settings"]["seed"] == 3


def test_the_seeds_table_gives_mean_spread_and_range_of_the_seeds(two_seeds) -> None:
    record = read_seeds(two_seeds)
    values = [record["summaries"][s]["catalog"]["gtp"]["p_valid"] for s in ("3", "4")]
    text = (two_seeds / "seeds.md").read_text()
    row = next(line for line in text.splitlines() if line.startswith("| catalog | gtp | P(valid) |"))
    cells = [c.strip() for c in row.strip("|").split("|")]
    mean, sd = sum(values) / 2, abs(values[0] - values[1]) / math.sqrt(2)
    assert cells[3:] == ["2", f"{mean:.3f}", f"{sd:.3f}", f"{sd / math.sqrt(2):.3f}",
                         f"{min(values):.3f}", f"{max(values):.3f}"]  # fmt: skip


def test_a_run_compared_with_itself_differs_by_nothing(two_seeds, capsys) -> None:
    assert main(["eval-compare", str(two_seeds), str(two_seeds / "seeds.json")]) == 0
    rows = [line for line in capsys.readouterr().out.splitlines() if line.startswith("| catalog |")]
    assert len(rows) == 3 and all("| +0.000 | 0.000 |" in row for row in rows)


def test_the_difference_is_the_mean_of_the_paired_differences_over_shared_seeds(two_seeds) -> None:
    before = read_seeds(two_seeds)
    after = copy.deepcopy(before)
    after["summaries"]["3"]["catalog"]["gtp"]["p_valid"] += 0.10
    after["summaries"]["4"]["catalog"]["gtp"]["p_valid"] += 0.02
    after["summaries"]["5"] = after["summaries"]["4"]  # a seed the first run does not have: left out
    row = next(r for r in compare(before, after) if r["figure"] == "p_valid")
    assert row["seeds"] == 2
    assert row["difference"] == pytest.approx(0.06)
    assert row["se"] == pytest.approx(0.04)  # sd of (0.10, 0.02) is 0.08/sqrt(2), over sqrt(2) seeds


def test_runs_of_other_settings_or_no_common_seed_are_refused_with_a_message(two_seeds, tmp_path, capsys):
    record = read_seeds(two_seeds)
    other = copy.deepcopy(record)
    other["settings"]["top_k"] = 5
    (tmp_path / "other.json").write_text(json.dumps(other))
    assert main(["eval-compare", str(two_seeds), str(tmp_path / "other.json")]) == 2
    assert "differ in top_k" in capsys.readouterr().err
    apart = copy.deepcopy(record)
    apart["summaries"] = {"9": record["summaries"]["3"]}
    (tmp_path / "apart.json").write_text(json.dumps(apart))
    assert main(["eval-compare", str(two_seeds), str(tmp_path / "apart.json")]) == 2
    assert "share no seed" in capsys.readouterr().err
    assert main(["eval-compare", str(two_seeds), str(tmp_path / "missing")]) == 2
    assert "gtp eval --seeds" in capsys.readouterr().err
    assert main(["eval", "--seeds", "0", "--out", str(tmp_path)]) == 2
    assert "at least 1" in capsys.readouterr().err
