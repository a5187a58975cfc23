"""Every query on the jobs table. Functions take a Session; the caller owns the transaction."""

from __future__ import annotations

import uuid
from dataclasses import dataclass
from datetime import UTC, datetime

import sqlalchemy as sa
from sqlalchemy.orm import Session, defer

from service.store.models import JobRow

QUEUED, RUNNING, DONE, FAILED = "queued", "running", "done", "failed"
STATES = (QUEUED, RUNNING, DONE, FAILED)


@dataclass(frozen=True)
class NewJob:
    """What a job needs to run: the mesh bytes, its format and the POST /parts fields."""

    sha256: str
    mesh: bytes
    format: str
    name: str
    category: str | None
    params: dict


def _now() -> datetime:
    return datetime.now(UTC)


def get_job(session: Session, job_id: str) -> JobRow | None:
    """The job without its mesh bytes."""
    query = sa.select(JobRow).where(JobRow.id == job_id).options(defer(JobRow.mesh))
    return session.scalars(query).one_or_none()


def find_job_by_sha256(session: Session, sha256: str) -> JobRow | None:
    query = sa.select(JobRow).where(JobRow.sha256 == sha256).options(defer(JobRow.mesh))
    return session.scalars(query).one_or_none()


def queue_job(session: Session, new: NewJob) -> tuple[JobRow, bool]:
    """The job for these bytes and whether it must be sent to the broker.

    A queued or running job, or a done one whose object is still stored, is answered as it is (False).
    A failed job, or a done one whose object was deleted since, is queued again with the new fields;
    otherwise a new job is inserted (True). Run it in a write transaction.
    """
    row = session.scalars(sa.select(JobRow).where(JobRow.sha256 == new.sha256)).one_or_none()
    if row is not None and (row.state in (QUEUED, RUNNING) or (row.state == DONE and row.object_id)):
        return row, False
    if row is None:
        row = JobRow(id=uuid.uuid4().hex, sha256=new.sha256, attempts=0)
        session.add(row)
    row.state, row.progress, row.message = QUEUED, 0.0, "queued"
    row.mesh, row.format, row.name, row.category, row.params = (
        new.mesh,
        new.format,
        new.name,
        new.category,
        new.params,
    )
    row.object_id, row.problem, row.updated_at = None, None, _now()
    session.flush()
    return row, True


def claim_job(session: Session, job_id: str) -> JobRow | None:
    """The job with its mesh, now running (one more attempt), or None when there is nothing to run:
    unknown, already done or failed. A running job is claimed again: its worker died mid-job."""
    row = session.get(JobRow, job_id)
    if row is None or row.state not in (QUEUED, RUNNING) or row.mesh is None:
        return None
    row.state, row.attempts, row.updated_at = RUNNING, row.attempts + 1, _now()
    session.flush()
    return row


def set_progress(session: Session, job_id: str, fraction: float, message: str) -> None:
    """Record the running job's stage; a job that has ended meanwhile is left as it is."""
    session.execute(
        sa.update(JobRow)
        .where(JobRow.id == job_id, JobRow.state == RUNNING)
        .values(progress=float(fraction), message=message[:200], updated_at=_now())
    )


def finish_job(session: Session, job_id: str, object_id: int) -> None:
    """Done: the stored object's id; the mesh bytes are dropped (the object holds what was kept)."""
    session.execute(
        sa.update(JobRow)
        .where(JobRow.id == job_id)
        .values(state=DONE, progress=1.0, message="done", object_id=object_id, mesh=None, updated_at=_now())
    )


def fail_job(session: Session, job_id: str, problem: dict) -> None:
    """Failed with the problem detail ({type, title, status, detail}); the mesh bytes are dropped."""
    session.execute(
        sa.update(JobRow)
        .where(JobRow.id == job_id, JobRow.state != DONE)
        .values(state=FAILED, message="failed", problem=problem, mesh=None, updated_at=_now())
    )


def unfinished_job_ids(session: Session, *, idle_since: datetime) -> list[str]:
    """Queued or running jobs not touched since idle_since: candidates to send to the broker again."""
    # SQLite keeps naive UTC timestamps; Postgres compares aware ones.
    cutoff = idle_since if session.get_bind().dialect.name != "sqlite" else idle_since.replace(tzinfo=None)
    query = sa.select(JobRow.id).where(
        JobRow.state.in_([QUEUED, RUNNING]), JobRow.updated_at < cutoff, JobRow.mesh.is_not(None)
    )
    return list(session.scalars(query))


def get_jobs(session: Session, job_ids: list[str]) -> list[JobRow]:
    """The jobs with these ids (without their mesh bytes), in no particular order."""
    query = sa.select(JobRow).where(JobRow.id.in_(job_ids)).options(defer(JobRow.mesh))
    return list(session.scalars(query))
