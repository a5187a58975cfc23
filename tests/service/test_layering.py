"""Dependencies run one way: gtp knows nothing of HTTP, SQL or the service."""

from __future__ import annotations

import subprocess
import sys
import textwrap

MODULES = ["meshio", "superquadric", "segmentation", "grasps", "similarity", "catalog", "transfer"]
FORBIDDEN = {"fastapi", "sqlalchemy", "service", "starlette", "alembic"}

PROBE = """
import importlib, sys
for name in {modules!r}:
    try:
        importlib.import_module("gtp." + name)
    except ModuleNotFoundError as error:
        if error.name != "gtp." + name:
            raise
print(",".join(sorted(m for m in sys.modules if m.split(".")[0] in {forbidden!r})))
"""


def test_importing_gtp_pulls_in_no_service_code() -> None:
    code = textwrap.dedent(PROBE.format(modules=MODULES, forbidden=FORBIDDEN))
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == ""
