"""Admission control, time budgets, cancellation, database unavailability and the key checked before
the body: what a client sees when the server is busy, slow, or cut off from its database."""

from __future__ import annotations

import asyncio
import sqlite3
import threading

import httpx
import pytest
import sqlalchemy as sa
from hostile_inputs import box, export, soup
from sample_meshes import capsule

from service.api.application import create_app
from service.infra.admission import Admission, HeavyRequests, heap_trimmer
from service.settings import Settings

PROBLEM = "application/problem+json"


def TestClient(app, **kwargs):  # noqa: N802 (imported late: it warns about httpx on import)
    from fastapi.testclient import TestClient as Client

    return Client(app, **kwargs)


def assert_unavailable(response, slug: str, says: str = "") -> dict:
    assert response.status_code == 503, response.text
    assert response.headers["content-type"].startswith(PROBLEM)
    assert int(response.headers["retry-after"]) >= 1
    body = response.json()
    assert body["type"].endswith(slug), body
    assert says.lower() in body["detail"].lower(), body["detail"]
    return body


def post(client, endpoint: str, data: bytes, **fields):
    form = {"/parts": {"name": "x", "grasps_per_part": "2"}, "/grasps": {"n": "4"}}.get(endpoint, {})
    return client.post(endpoint, files={"mesh": ("m.stl", data)}, data={**form, **fields})


# ---- time budget --------------------------------------------------------------------------------
@pytest.mark.parametrize("endpoint", ["/parts", "/segment", "/grasps", "/transfer"])
def test_a_tiny_time_budget_answers_the_timeout_problem_not_a_500(make_client, capsule_stl, endpoint) -> None:
    # The budget is opened in the event loop; it stops the work in the worker thread only if the
    # context variable follows the request there.
    client = make_client(request_timeout_s=0.001)
    assert_unavailable(post(client, endpoint, capsule_stl), "timeout", "GTP_REQUEST_TIMEOUT_S")
    assert client.get("/health").json()["objects"] == 0


def test_a_disconnected_client_stops_its_work(make_client) -> None:
    app = make_client(request_timeout_s=120).app
    request = httpx.Request("POST", "http://test/transfer", files={"mesh": ("soup.ply", soup(3000))})
    body = request.read()
    scope = {
        "type": "http", "asgi": {"version": "3.0"}, "http_version": "1.1", "method": "POST",
        "scheme": "http", "path": "/transfer", "raw_path": b"/transfer", "query_string": b"",
        "root_path": "", "server": ("test", 80), "client": ("127.0.0.1", 1),
        "headers": [(k.lower().encode(), v.encode()) for k, v in request.headers.items()],
    }  # fmt: skip
    sent: list[dict] = []

    async def run() -> None:
        messages = [{"type": "http.request", "body": body, "more_body": False}, {"type": "http.disconnect"}]

        async def receive() -> dict:
            return messages.pop(0) if messages else await asyncio.Event().wait()  # type: ignore[func-returns-value]

        async def send(message: dict) -> None:
            sent.append(message)

        await app(scope, receive, send)

    asyncio.run(run())
    assert sent[0]["status"] == 503
    assert b"client disconnected" in sent[1]["body"]


# ---- workers and queue --------------------------------------------------------------------------
def test_with_every_worker_busy_and_no_queue_the_answer_is_503_with_retry_after(
    make_client, capsule_stl
) -> None:
    client = make_client(workers=1, max_queue=0)
    with client.app.state.admission.slot():  # the one worker is taken
        assert_unavailable(post(client, "/segment", capsule_stl), "busy", "GTP_WORKERS")
        assert_unavailable(post(client, "/parts", capsule_stl), "busy")
        # Reads are never queued behind heavy work.
        assert client.get("/health").status_code == 200
        assert client.get("/objects").status_code == 200
    assert post(client, "/segment", capsule_stl).status_code == 200


def test_a_request_waiting_past_its_budget_for_a_worker_gets_503(make_client, capsule_stl) -> None:
    client = make_client(workers=1, max_queue=1, request_timeout_s=0.6)
    with client.app.state.admission.slot():
        assert_unavailable(post(client, "/grasps", capsule_stl), "busy", "no worker became free")


def test_a_queued_request_runs_once_a_worker_frees(make_client, capsule_stl) -> None:
    client = make_client(workers=1, max_queue=1, request_timeout_s=30)
    admission = client.app.state.admission
    taken, release = threading.Event(), threading.Event()

    def hold() -> None:
        with admission.slot():
            taken.set()
            release.wait(10)

    holder = threading.Thread(target=hold)
    holder.start()
    taken.wait(10)
    threading.Timer(0.5, release.set).start()
    response = post(client, "/segment", capsule_stl)
    holder.join()
    assert response.status_code == 200, response.text


def test_identical_concurrent_uploads_compute_once(make_client, segment_calls) -> None:
    calls = segment_calls  # the query-mesh cache is off, so only single-flight can spare the repeats
    client = make_client(workers=4, max_queue=4, mesh_cache_faces=0)
    data = export(capsule(), "stl")
    barrier = threading.Barrier(4)
    statuses: list[int] = []

    def upload() -> None:
        barrier.wait()
        statuses.append(post(client, "/parts", data, grasps_per_part="16").status_code)

    threads = [threading.Thread(target=upload) for _ in range(4)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    assert sorted(statuses) == [200, 200, 200, 201]
    assert len(calls) == 1
    assert client.get("/health").json()["objects"] == 1


# ---- database failures --------------------------------------------------------------------------
def test_a_held_sqlite_write_lock_gives_503_on_writes_and_never_blocks_health(
    make_client, database_url
) -> None:
    if not database_url.startswith("sqlite"):
        pytest.skip("the SQLite write lock")
    client = make_client(sqlite_busy_timeout_ms=300)
    other = sqlite3.connect(database_url.removeprefix("sqlite:///"), isolation_level=None)
    try:
        other.execute("BEGIN IMMEDIATE")  # another process holds the write lock
        other.execute(
            "INSERT INTO objects (name, sha256, format, n_faces, watertight) VALUES ('o', 's', 'stl', 1, 1)"
        )
        assert_unavailable(
            post(client, "/parts", export(box(), "stl")), "database-unavailable", "Retry-After"
        )
        health = client.get("/health")
        assert health.status_code == 200
        assert health.json() == {"status": "ok", "database": "sqlite", "objects": 0, "parts": 0}
    finally:
        other.execute("ROLLBACK")
        other.close()
    assert client.get("/health").json()["objects"] == 0  # nothing partial was left


def test_an_open_postgres_write_never_blocks_health(make_client, database_url) -> None:
    if database_url.startswith("sqlite"):
        pytest.skip("Postgres only")
    client = make_client()
    engine = sa.create_engine(database_url)
    try:
        with engine.connect() as connection:
            insert = "INSERT INTO objects (name, sha256, format, n_faces, watertight) "
            insert += "VALUES ('o', 's', 'stl', 1, true)"
            connection.execute(sa.text(insert))  # uncommitted, row locks held
            health = client.get("/health")
            assert health.status_code == 200
            assert health.json()["objects"] == 0
            connection.rollback()
    finally:
        engine.dispose()


def test_a_held_postgres_table_lock_gives_503_on_writes_and_leaves_nothing(make_client, database_url) -> None:
    if database_url.startswith("sqlite"):
        pytest.skip("Postgres only")
    client = make_client(postgres_lock_timeout_ms=300)
    engine = sa.create_engine(database_url)
    try:
        with engine.connect() as connection:
            connection.execute(sa.text("LOCK TABLE objects IN EXCLUSIVE MODE"))  # another replica's migration
            assert_unavailable(
                post(client, "/parts", export(box(), "stl")), "database-unavailable", "Retry-After"
            )
            connection.rollback()
    finally:
        engine.dispose()
    assert client.get("/health").json()["objects"] == 0  # nothing partial was left
    assert post(client, "/parts", export(box(), "stl")).status_code == 201  # and writes work again


@pytest.mark.parametrize(
    "url", ["sqlite:////nonexistent-folder/gtp.db", "postgresql+psycopg://postgres@127.0.0.1:1/gone"]
)
def test_an_unreachable_database_gives_503_and_a_degraded_health(url: str) -> None:
    client = TestClient(create_app(Settings(database_url=url, health_timeout_s=1)))
    try:
        health = client.get("/health")
        assert health.status_code == 503
        assert health.headers["retry-after"]
        assert health.json()["status"] == "degraded"
        assert_unavailable(client.get("/objects"), "database-unavailable")
        assert_unavailable(client.get("/parts/1"), "database-unavailable")
    finally:
        client.app.state.service.close()  # type: ignore[attr-defined]


def test_an_exhausted_connection_pool_gives_503(make_client) -> None:
    client = make_client(workers=1, db_pool_timeout_s=0.2)
    engine = client.app.state.service.db.engine
    held = [engine.connect() for _ in range(engine.pool.size() + engine.pool._max_overflow)]  # type: ignore[attr-defined]
    try:
        assert_unavailable(client.get("/objects"), "database-unavailable")
        assert client.get("/health").status_code == 200  # its own pool
    finally:
        for connection in held:
            connection.close()
    assert client.get("/objects").status_code == 200


# ---- 500s ---------------------------------------------------------------------------------------
def test_a_500_closes_the_connection_so_the_next_request_is_not_broken(make_client) -> None:
    app = make_client().app

    @app.get("/boom")
    def boom() -> None:
        raise RuntimeError("a bug")

    @app.get("/integrity")
    def integrity() -> None:
        raise sa.exc.IntegrityError("INSERT", {}, Exception("duplicate"))

    client = TestClient(app, raise_server_exceptions=False)
    for path in ("/boom", "/integrity"):
        response = client.get(path)
        assert response.status_code == 500
        assert response.headers["connection"] == "close"
        assert response.headers["content-type"].startswith(PROBLEM)
        assert "RuntimeError" not in response.text and "IntegrityError" not in response.text
    assert client.get("/health").status_code == 200


# ---- the key, before the body -------------------------------------------------------------------
def _streamed_post(app, path: str, headers: dict) -> tuple[httpx.Response, int]:
    boundary = "gtpboundary"
    sent = []

    async def body():
        yield (
            f'--{boundary}\r\nContent-Disposition: form-data; name="mesh"; filename="m.stl"\r\n\r\n'
        ).encode()
        for _ in range(200):
            sent.append(1)
            yield b"\0" * 10_000
        yield f"\r\n--{boundary}--\r\n".encode()

    async def go() -> httpx.Response:
        transport = httpx.ASGITransport(app=app)
        async with httpx.AsyncClient(transport=transport, base_url="http://test") as client:
            h = {"content-type": f"multipart/form-data; boundary={boundary}", **headers}
            return await client.post(path, content=body(), headers=h)

    response = asyncio.run(go())
    return response, len(sent)


@pytest.mark.parametrize("path", ["/parts", "/objects/1"])
def test_a_write_without_the_key_is_refused_before_its_body_is_read(make_client, path) -> None:
    app = make_client(api_key="s3cret").app
    for headers in ({}, {"Authorization": "Bearer wrong"}):
        response, chunks = _streamed_post(app, path, headers) if path == "/parts" else (
            TestClient(app).delete(path, headers=headers), 0)  # fmt: skip
        assert response.status_code == 401
        assert response.headers["www-authenticate"] == "Bearer"
        assert chunks < 5, "the server answered before reading the upload"


def test_protect_all_puts_the_compute_endpoints_behind_the_key(make_client, capsule_stl) -> None:
    locked = make_client(api_key="s3cret", protect="all")
    for endpoint in ("/segment", "/grasps", "/transfer"):
        assert post(locked, endpoint, capsule_stl).status_code == 401
    key = {"Authorization": "Bearer s3cret"}
    ok = locked.post("/segment", files={"mesh": ("m.stl", capsule_stl)}, headers=key)
    assert ok.status_code == 200
    assert locked.get("/health").status_code == 200 and locked.get("/parts").status_code == 200
    open_compute = make_client(api_key="s3cret")  # protect=writes, the default
    assert post(open_compute, "/segment", capsule_stl).status_code == 200


# ---- memory after a heavy request ---------------------------------------------------------------
def _rss() -> int:
    import psutil

    return int(psutil.Process().memory_info().rss)


@pytest.mark.skipif(heap_trimmer() is None, reason="returning the heap's free pages needs glibc")
def test_memory_a_heavy_request_freed_goes_back_to_the_system_when_it_ends() -> None:
    # 200 MB in 64 KB pieces (below glibc's mmap threshold, so in the heap); every 16th outlives the
    # request, so the freed ones are holes in the heap, which stay resident unless the heap is trimmed.
    keep: list[bytes] = []
    rss: dict[str, int] = {}

    async def compute(scope, receive, send) -> None:
        rss["before"] = _rss()
        pieces = [bytes([i % 251]) * (64 * 1024) for i in range(3200)]
        keep.extend(pieces[::16])
        rss["peak"] = _rss()
        del pieces
        await send({"type": "http.response.start", "status": 200, "headers": []})
        await send({"type": "http.response.body", "body": b"{}"})

    async def receive() -> dict:
        return {"type": "http.request", "body": b"", "more_body": False}

    async def send(message: dict) -> None:
        pass

    scope = {"type": "http", "method": "POST", "path": "/grasps", "query_string": b"", "headers": []}
    asyncio.run(HeavyRequests(compute, Admission(1, 0), timeout_s=30)(scope, receive, send))
    after = _rss()
    assert rss["peak"] - rss["before"] > 150 * 2**20, rss
    assert after - rss["before"] < 50 * 2**20, (rss, after)
