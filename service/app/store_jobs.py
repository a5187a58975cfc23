"""Stores run as jobs: submit one (POST /parts?async=true, `gtp ingest --workers`), look it up, run it.

The jobs table holds each job's state, progress and, until it ends, its mesh bytes: a broker restart
loses nothing but messages, and every replica answers GET /jobs/{id} alike. A job is keyed by the
sha256 of its bytes, so the same bytes queued twice are one job and one object. Running a job is
idempotent: a job delivered again (its worker died mid-job) is computed again and stored once, since
the store is one transaction that re-checks the sha256 (service.app.usecases.store_object).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass
from datetime import UTC, datetime, timedelta
from typing import Protocol

from sqlalchemy.exc import IntegrityError

from service.api.problems import as_service_error
from service.app import usecases
from service.app.usecases import Service, StoredObject
from service.errors import (
    DatabaseUnavailable,
    InvalidMesh,
    NotFound,
    QueueNotConfigured,
    QueueUnavailable,
    ServiceError,
)
from service.store import jobs as job_repository
from service.store import repositories
from service.store.jobs import DONE, FAILED, NewJob
from service.store.models import JobRow

log = logging.getLogger("gtp.jobs")

NOT_CONFIGURED = (
    "the job queue is not configured: start the server with GTP_BROKER_URL (e.g. "
    "redis://127.0.0.1:6379/0) and run `gtp worker`, or send the request without async"
)


class JobSender(Protocol):
    """Hands a job id to the workers (service.infra.queue.JobQueue); QueueUnavailable when it cannot."""

    def send(self, job_id: str) -> None: ...


@dataclass(frozen=True)
class Submission:
    """The answer to a submit: the job (None when the bytes were stored before any job), and the
    stored object when the same bytes are already stored."""

    job: JobRow | None
    stored: StoredObject | None = None


def submit_store(
    service: Service,
    sender: JobSender | None,
    data: bytes,
    file_format: str,
    *,
    name: str,
    category: str | None,
    params: dict,
) -> Submission:
    """Queue a store of the bytes, or answer what is already stored or queued for them."""
    if sender is None:
        raise QueueNotConfigured(NOT_CONFIGURED)
    if not data:
        raise InvalidMesh("the mesh file is empty; upload a mesh with at least one triangle")
    sha256 = usecases.sha256_of(data)
    with service.db.read() as session:
        existing = repositories.find_object_by_sha256(session, sha256)
        job = job_repository.find_job_by_sha256(session, sha256)
    if existing is not None:
        return Submission(job, StoredObject(existing, created=False))
    new = NewJob(sha256, data, file_format, name, category, params)
    try:
        with service.db.write() as session:
            job, must_send = job_repository.queue_job(session, new)
    except IntegrityError:
        # Postgres: a concurrent submit of the same bytes inserted the job first; it is the answer.
        with service.db.read() as session:
            return Submission(job_repository.find_job_by_sha256(session, sha256))
    if must_send:
        _send(service, sender, job)
    return Submission(job)


def _send(service: Service, sender: JobSender, job: JobRow) -> None:
    try:
        sender.send(job.id)
    except QueueUnavailable as error:
        # Marked failed, so the same bytes sent again are queued again rather than waiting forever.
        with service.db.write() as session:
            job_repository.fail_job(session, job.id, problem_of(error))
        raise


def get_job(service: Service, job_id: str) -> JobRow:
    with service.db.read() as session:
        row = job_repository.get_job(session, job_id)
    if row is None:
        raise NotFound(f"there is no job {job_id}; POST /parts?async=true answers with a job's id")
    return row


def problem_of(error: ServiceError) -> dict:
    """The problem detail a failed job reports: what the same request would have answered."""
    return {"type": error.type, "title": error.title, "status": error.status, "detail": error.detail}


class JobBug(ServiceError):
    status, title, slug = 500, "Internal error", "internal"


class RetryLater(Exception):
    """The job could not run now (the database is unavailable); the worker retries it later."""


def run_store_job(service: Service, job_id: str) -> str:
    """Run the job (read, segment, plan, store) and record how it ended: 'done', 'failed', or
    'skipped' when there was nothing to run. RetryLater when the database cannot be reached."""
    try:
        with service.db.write() as session:
            job = job_repository.claim_job(session, job_id)
            if job is None:
                return "skipped"
            data, file_format, name, category, params = (
                job.mesh or b"",
                job.format,
                job.name,
                job.category,
                dict(job.params),
            )
    except Exception as error:
        if isinstance(as_service_error(error), DatabaseUnavailable):
            raise RetryLater(str(error)) from error
        raise
    log.info("job %s: storing %r (attempt %d)", job_id, name, job.attempts)
    try:
        _report_progress(service, job_id)(0.05, "reading")
        stored, _ = usecases.store_upload(
            service,
            data,
            file_format,
            name=name,
            category=category,
            progress=_report_progress(service, job_id),
            **params,
        )
    except Exception as error:
        return _record_failure(service, job_id, error)
    with service.db.write() as session:
        job_repository.finish_job(session, job_id, stored.row.id)
    return DONE


def _record_failure(service: Service, job_id: str, error: Exception) -> str:
    problem = as_service_error(error)
    if isinstance(problem, DatabaseUnavailable):
        raise RetryLater(problem.detail) from error
    if problem is None:
        log.exception("job %s failed with a bug", job_id)
        problem = JobBug("the job failed with an internal error; the worker's log has its traceback")
    with service.db.write() as session:
        job_repository.fail_job(session, job_id, problem_of(problem))
    return FAILED


def _report_progress(service: Service, job_id: str) -> usecases.Progress:
    def report(fraction: float, message: str) -> None:
        with service.db.write() as session:
            job_repository.set_progress(session, job_id, fraction, message)

    return report


def follow_jobs(
    service: Service, job_ids: list[str], on_change: Callable[[list[JobRow]], None], poll_s: float = 0.5
) -> list[JobRow]:
    """Poll the jobs until every one has ended; on_change(rows) whenever a state or stage changed.
    The rows as they ended (done or failed)."""
    seen: tuple = ()
    while True:
        with service.db.read() as session:
            rows = job_repository.get_jobs(session, job_ids)
        now = tuple(sorted((r.id, r.state, r.message) for r in rows))
        if now != seen:
            on_change(rows)
            seen = now
        if all(r.state in (DONE, FAILED) for r in rows):
            return rows
        time.sleep(poll_s)


def resend_lost_jobs(service: Service, sender: JobSender) -> int:
    """Send again the queued or running jobs untouched for GTP_JOB_REDELIVERY_S: their message was lost
    (a broker restarted without persistence). A job still in the broker runs once more at most and is
    stored once. How many were sent."""
    idle_since = datetime.now(UTC) - timedelta(seconds=service.settings.job_redelivery_s)
    with service.db.read() as session:
        job_ids = job_repository.unfinished_job_ids(session, idle_since=idle_since)
    for job_id in job_ids:
        sender.send(job_id)
    if job_ids:
        log.warning("sent %d lost job(s) to the queue again", len(job_ids))
    return len(job_ids)
