"""The FastAPI application of the HTTP contract (docs/api.md): routers by resource, one error rendering."""

from __future__ import annotations

from fastapi import FastAPI

from gtp import compiled
from service.api.gate import KeyGate, UploadLimit
from service.api.openapi import install_openapi
from service.api.problems import add_problem_handlers
from service.api.routes import compute, docs, health
from service.api.routes import objects as store
from service.api.routes import outcomes as knowledge
from service.api.routes import queued as jobs
from service.api.routes import robot as grasps
from service.api.routes import viewer as view
from service.app.usecases import Service
from service.infra.admission import Admission, HeavyRequests
from service.settings import Settings


def create_app(settings: Settings | None = None, service: Service | None = None) -> FastAPI:
    """The FastAPI application over a migrated database."""
    if service is None:
        service = Service.from_settings(settings or Settings())
    # Loaded from numba's disk cache before the first request rather than in it; what the cache lacks is
    # compiled first in child processes, so this process never holds the compiler's memory.
    compiled.prepare()
    s = service.settings
    app = FastAPI(
        title="gtp: grasp transfer by parts",
        version="1.0",
        description="Store objects cut into superquadric parts with their grasps, and carry grasps over "
        "to new objects by part similarity. Units are metres, angles radians.",
        docs_url=None,  # served offline by service.api.routes.docs
        redoc_url=None,
    )
    app.state.service = service
    app.state.admission = Admission(s.workers, s.max_queue)
    app.state.queue = None  # without GTP_BROKER_URL async requests answer 503 (queue not configured)
    if s.broker_url:
        from service.infra.queue import JobQueue

        app.state.queue = JobQueue(s)
    # Outermost first to see a request: the key, then the size, then admission and the time budget;
    # each refuses before the body is read.
    app.add_middleware(HeavyRequests, admission=app.state.admission, timeout_s=s.request_timeout_s)
    app.add_middleware(UploadLimit, max_bytes=s.max_upload_bytes)
    app.add_middleware(KeyGate, key=s.api_key, protect=s.protect)
    add_problem_handlers(app)
    routers = (health.router, store.router, compute.router, grasps.router, knowledge.router, view.router)
    for router in (*routers, jobs.router):
        app.include_router(router)
    docs.add_docs(app)
    install_openapi(app)
    return app
