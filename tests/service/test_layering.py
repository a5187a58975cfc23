"""Dependencies run one way: gtp knows nothing of HTTP, SQL or the service."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

GTP = Path(__file__).resolve().parents[2] / "gtp"
FORBIDDEN = {"fastapi", "sqlalchemy", "service", "starlette", "alembic", "pydantic", "uvicorn"}
# The HTTP client is the one module of gtp that may speak HTTP (it never touches the service code).
CLIENT_ONLY = {"httpx"}


def imported_roots(path: Path) -> set[str]:
    """The top-level package of every import statement in a file, wherever the statement stands."""
    roots = set()
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            roots |= {alias.name.split(".")[0] for alias in node.names}
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            roots.add(node.module.split(".")[0])
    return roots


def test_no_file_of_gtp_imports_web_database_or_service_code() -> None:
    files = sorted(GTP.rglob("*.py"))
    assert len(files) >= 10, f"expected the gtp package at {GTP}"
    offenders = {}
    for path in files:
        banned = FORBIDDEN | (set() if path.name == "client.py" else CLIENT_ONLY)
        found = imported_roots(path) & banned
        if found:
            offenders[str(path.relative_to(GTP.parent))] = sorted(found)
    assert offenders == {}


def test_importing_every_gtp_module_pulls_in_no_service_code() -> None:
    modules = [f"gtp.{p.stem}" for p in sorted(GTP.glob("*.py")) if p.stem not in ("__init__", "client")]
    code = (
        "import importlib, sys\n"
        f"for name in {modules!r}: importlib.import_module(name)\n"
        f"print(','.join(sorted(m for m in sys.modules if m.split('.')[0] in {sorted(FORBIDDEN)!r})))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == ""
