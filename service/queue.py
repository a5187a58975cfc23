"""The job queue on Celery over the broker at GTP_BROKER_URL (Redis): the task and the sender.

A message carries only a job id; the job itself (state, mesh bytes, fields) is a row of the jobs table
(service.jobs). Messages are acknowledged after the task returns (acks_late) and given back when the
worker process running them dies (reject_on_worker_lost); a message whose whole worker vanished is
handed to another after GTP_JOB_REDELIVERY_S (the Redis visibility timeout). Each worker takes one
message at a time (prefetch 1), so a killed worker holds at most its running jobs.
"""

from __future__ import annotations

import logging
from functools import lru_cache

from celery import Celery, Task

from service.errors import QueueUnavailable
from service.settings import Settings

log = logging.getLogger("gtp.queue")

TASK = "gtp.store_object"
# How often and how long a job waits for the database to come back before it is marked failed.
RETRY_DELAY_S, RETRY_LIMIT = 5, 60
PUBLISH_TIMEOUT_S = 3.0


@lru_cache(maxsize=4)
def celery_app(broker_url: str, redelivery_s: float, queue: str) -> Celery:
    """The Celery application of a broker and queue, with the store task registered."""
    app = Celery("gtp", broker=broker_url, set_as_current=False)
    app.conf.update(
        task_default_queue=queue,
        task_acks_late=True,
        task_reject_on_worker_lost=True,
        task_ignore_result=True,
        worker_prefetch_multiplier=1,
        worker_hijack_root_logger=False,
        broker_connection_retry_on_startup=True,
        broker_connection_timeout=PUBLISH_TIMEOUT_S,
        broker_transport_options={
            "visibility_timeout": redelivery_s,
            "unacked_restore_interval": max(1.0, min(10.0, redelivery_s / 2)),
            "socket_connect_timeout": PUBLISH_TIMEOUT_S,
            "socket_timeout": 30.0,
        },
    )
    app.task(name=TASK, bind=True, max_retries=RETRY_LIMIT)(_run_store_job)
    return app


def app_for(settings: Settings) -> Celery:
    if not settings.broker_url:
        raise ValueError("GTP_BROKER_URL is not set")
    return celery_app(settings.broker_url, settings.job_redelivery_s, settings.queue_name)


class JobQueue:
    """Sends job ids to the workers through the broker (service.jobs.JobSender)."""

    def __init__(self, settings: Settings) -> None:
        self.app = app_for(settings)

    def send(self, job_id: str) -> None:
        try:
            self.app.send_task(
                TASK,
                args=[job_id],
                task_id=job_id,
                retry=True,
                retry_policy={"max_retries": 2, "interval_start": 0.2, "interval_step": 0.5},
            )
        except Exception as error:  # kombu raises its own and the socket's errors
            log.warning("broker unavailable: %s", error)
            raise QueueUnavailable(
                "the job queue's broker (GTP_BROKER_URL) cannot be reached; nothing was queued, "
                "retry after the Retry-After seconds",
                retry_after=5,
            ) from error


# ---- the worker side ----------------------------------------------------------------------------
_service = None  # one Service per worker process, made at its first job (after the pool forks)


def _worker_service():  # -> service.usecases.Service
    global _service
    if _service is None:
        from service.usecases import Service

        _service = Service.from_settings(Settings())
    return _service


def _run_store_job(task: Task, job_id: str) -> str:
    from service.jobs import RetryLater, run_store_job

    try:
        return run_store_job(_worker_service(), job_id)
    except RetryLater as error:
        log.warning("job %s: database unavailable, retrying in %d s: %s", job_id, RETRY_DELAY_S, error)
        raise task.retry(countdown=RETRY_DELAY_S) from error


def run_worker(settings: Settings, concurrency: int, loglevel: str = "INFO") -> None:
    """Run a Celery worker of the queue in this process, with `concurrency` pool processes."""
    app = app_for(settings)
    argv = [
        "worker",
        f"--concurrency={concurrency}",
        f"--queues={settings.queue_name}",
        f"--loglevel={loglevel}",
    ]
    app.worker_main([*argv, "--without-gossip", "--without-mingle", "--without-heartbeat"])
