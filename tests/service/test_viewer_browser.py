"""/docs, /redoc and the viewer pages in a real headless Chromium: they load with no network, log no
console errors and draw. Screenshots go to a temporary folder, or to docs/screenshots with
GTP_UPDATE_SCREENSHOTS=1 (what .ci/run sets on its SQLite run).

Skipped, saying why, when Debian's chromium or the playwright package is missing.
"""

from __future__ import annotations

import os
from pathlib import Path

import browser
import pytest
import sqlalchemy as sa

pytestmark = [
    pytest.mark.skipif(browser.chromium_path() is None, reason="no chromium: apt-get install -y chromium"),
    pytest.mark.filterwarnings("ignore::DeprecationWarning"),
]
playwright = pytest.importorskip("playwright", reason="the playwright package is missing: make dev")

# ReDoc's sidebar credits an image on the maker's CDN; offline it fails and ReDoc hides it. Nothing else
# may be asked of any other host.
REDOC_CREDIT = "https://cdn.redoc.ly/redoc/logo-mini.svg"


@pytest.fixture(scope="module")
def site(database_url: str, tmp_path_factory: pytest.TempPathFactory):  # type: ignore[no-untyped-def]
    """A served app holding two catalog objects, a browser, and where screenshots go."""
    from fastapi.testclient import TestClient

    from gtp.catalog import mug, screwdriver
    from service.api.application import create_app
    from service.app.usecases import export_ply
    from service.settings import Settings

    engine = sa.create_engine(database_url)
    with engine.begin() as connection:
        for table in ("grasp_blocks", "parts", "objects"):
            connection.execute(sa.text(f"DELETE FROM {table}"))
    engine.dispose()
    app = create_app(Settings(database_url=database_url))
    client = TestClient(app)
    ids = {}
    for item in (mug(), screwdriver()):
        files = {"mesh": (f"{item.name}.ply", export_ply(item.mesh))}
        stored = client.post("/parts", files=files, data={"name": item.name, "grasps_per_part": 16})
        assert stored.status_code == 201, stored.text
        ids[item.name] = stored.json()["object"]["id"]
    folder = tmp_path_factory.mktemp("screenshots")
    if os.environ.get("GTP_UPDATE_SCREENSHOTS") == "1":
        folder = browser.SCREENSHOTS
        folder.mkdir(parents=True, exist_ok=True)
    query = tmp_path_factory.mktemp("query") / "bottle.ply"
    from gtp.catalog import bottle

    query.write_bytes(export_ply(bottle().mesh))
    with browser.serving(app) as base, browser.browser() as context:
        yield {"base": base, "context": context, "ids": ids, "folder": folder, "query": query}
    app.state.service.close()


def _check(seen: browser.Visit, folder: Path, name: str, allowed: tuple[str, ...] = ()) -> None:
    (folder / name).write_bytes(seen.screenshot)
    offsite = [u for u in seen.offsite if u not in allowed]
    assert offsite == [], f"the page asked another host for {offsite}"
    errors = [e for e in seen.errors if not (allowed and "ERR_FAILED" in e)]
    assert errors == [], f"console errors: {errors}"
    assert browser.ink_fraction(seen.screenshot) > 0.03, f"{name} is (nearly) blank"


def test_docs_page_renders_offline(site) -> None:
    seen = browser.visit(site["context"], site["base"] + "/docs", ready=".swagger-ui .opblock-tag")
    _check(seen, site["folder"], "docs.png")


def test_redoc_page_renders_offline(site) -> None:
    seen = browser.visit(site["context"], site["base"] + "/redoc", ready="[role=navigation], .menu-content")
    _check(seen, site["folder"], "redoc.png", allowed=(REDOC_CREDIT,))


def test_object_view_draws_parts_and_grasps(site) -> None:
    url = f"{site['base']}/objects/{site['ids']['mug']}/view"
    seen = browser.visit(site["context"], url, ready="body[data-drawn] .plot canvas")
    _check(seen, site["folder"], "object-view.png")
    assert seen.drawn is not None and int(seen.drawn) >= 3  # parts' surfaces and dots, and the grasps


def test_transfer_view_draws_the_query_and_its_sources(site) -> None:
    def upload(page) -> None:  # type: ignore[no-untyped-def]
        page.set_input_files("input[name=mesh]", str(site["query"]))
        page.click("button[type=submit]")

    url = f"{site['base']}/view/transfer"
    seen = browser.visit(site["context"], url, ready="body[data-drawn] .plot canvas", setup=upload)
    _check(seen, site["folder"], "transfer-view.png")
