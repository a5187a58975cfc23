"""House rules a reader relies on: short functions, service/ in layers, distinct module names."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
MAX_LINES = 80


def test_no_function_in_gtp_or_service_is_over_80_lines() -> None:
    long = []
    for package in ("gtp", "service"):
        for path in sorted((ROOT / package).rglob("*.py")):
            for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
                if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                    lines = (node.end_lineno or node.lineno) - node.lineno + 1
                    if lines > MAX_LINES:
                        long.append(f"{path.relative_to(ROOT)}:{node.lineno} {node.name} ({lines} lines)")
    assert long == []


def test_service_shows_its_layers_in_folders_with_few_modules_at_its_top() -> None:
    top = sorted(p.name for p in (ROOT / "service").glob("*.py"))
    assert len(top) <= 15, top
    for layer in ("api", "app", "infra", "store"):
        assert (ROOT / "service" / layer / "__init__.py").is_file(), layer


def test_no_two_modules_of_gtp_and_service_share_a_name() -> None:
    seen: dict[str, list[str]] = {}
    for package in ("gtp", "service"):
        for path in (ROOT / package).rglob("*.py"):
            if path.name != "__init__.py" and "migrations" not in path.parts:
                seen.setdefault(path.stem, []).append(str(path.relative_to(ROOT)))
    assert {name: paths for name, paths in seen.items() if len(paths) > 1} == {}


def test_the_service_transfer_is_a_thin_adapter_of_gtp_pipeline() -> None:
    adapter = ROOT / "service" / "app" / "transfers.py"
    assert len(adapter.read_text().splitlines()) < 250
    assert "transfer_onto" in adapter.read_text()
