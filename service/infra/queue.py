"""The job queue on Celery over the broker at GTP_BROKER_URL (Redis): the task and the sender.

A message carries only a job id; the job itself (state, mesh bytes, fields) is a row of the jobs table
(service.app.store_jobs). Messages are acknowledged after the task returns (acks_late) and given back when the
worker process running them dies (reject_on_worker_lost); a message whose whole worker vanished is
handed to another after GTP_JOB_REDELIVERY_S (the Redis visibility timeout). Each worker takes one
message at a time (prefetch 1), so a killed worker holds at most its running jobs.
"""

from __future__ import annotations

import logging
import threading
from functools import lru_cache

from celery import Celery, Task

from service.errors import QueueUnavailable
from service.settings import Settings

log = logging.getLogger("gtp.queue")

TASK = "gtp.store_object"
# How often and how long a job waits for the database to come back before it is marked failed.
RETRY_DELAY_S, RETRY_LIMIT = 5, 60
PUBLISH_TIMEOUT_S = 3.0
# How long a worker's broker connection waits for an answer before it counts as lost.
WORKER_SOCKET_TIMEOUT_S = 30.0


@lru_cache(maxsize=4)
def celery_app(
    broker_url: str, redelivery_s: float, queue: str, socket_timeout_s: float = WORKER_SOCKET_TIMEOUT_S
) -> Celery:
    """The Celery application of a broker and queue, with the store task registered; a server's sends
    with short connect and socket timeouts (socket_timeout_s), a worker's with WORKER_SOCKET_TIMEOUT_S."""
    app = Celery("gtp", broker=broker_url, set_as_current=False)
    app.conf.update(
        task_default_queue=queue,
        task_acks_late=True,
        task_reject_on_worker_lost=True,
        task_ignore_result=True,
        worker_prefetch_multiplier=1,
        worker_hijack_root_logger=False,
        broker_connection_retry_on_startup=True,
        broker_connection_timeout=min(PUBLISH_TIMEOUT_S, socket_timeout_s),
        broker_transport_options={
            "visibility_timeout": redelivery_s,
            "unacked_restore_interval": max(1.0, min(10.0, redelivery_s / 2)),
            "socket_connect_timeout": min(PUBLISH_TIMEOUT_S, socket_timeout_s),
            "socket_timeout": socket_timeout_s,
        },
    )
    app.task(name=TASK, bind=True, max_retries=RETRY_LIMIT)(_run_store_job)
    return app


def app_for(settings: Settings, sending: bool = False) -> Celery:
    """The Celery application of the settings: a worker's, or with sending a server's (short socket
    timeouts: GTP_BROKER_TIMEOUT_S)."""
    if not settings.broker_url:
        raise ValueError("GTP_BROKER_URL is not set")
    timeout = settings.broker_timeout_s if sending else WORKER_SOCKET_TIMEOUT_S
    return celery_app(settings.broker_url, settings.job_redelivery_s, settings.queue_name, timeout)


class JobQueue:
    """Sends job ids to the workers through the broker (service.app.store_jobs.JobSender), each send within
    GTP_BROKER_TIMEOUT_S: a broker that is down, or that accepts connections and never answers, is a
    503 in that time."""

    def __init__(self, settings: Settings) -> None:
        self.app = app_for(settings, sending=True)
        self.timeout_s = settings.broker_timeout_s
        # Celery and kombu set up their routing, producers and transport on first use: done here, so
        # that the first send's time goes to the broker alone (no connection is opened).
        _ = self.app.amqp.router, self.app.amqp.queues, self.app.amqp.producer_pool

    def send(self, job_id: str) -> None:
        failure: list[BaseException] = []
        done = threading.Event()

        def publish() -> None:
            try:
                self.app.send_task(
                    TASK,
                    args=[job_id],
                    task_id=job_id,
                    retry=True,
                    retry_policy={"max_retries": 1, "interval_start": 0, "interval_step": 0.2},
                )
            except Exception as error:  # kombu raises its own and the socket's errors
                failure.append(error)
            finally:
                done.set()

        # The publish runs in a thread of its own, so the request waits no longer than the timeout even
        # when the client library retries or blocks past its socket timeouts.
        threading.Thread(target=publish, name=f"publish-{job_id[:8]}", daemon=True).start()
        if not done.wait(self.timeout_s) or failure:
            reason = f"{failure[0]}" if failure else f"no answer within {self.timeout_s:g} s"
            log.warning("broker unavailable: %s", reason)
            raise QueueUnavailable(
                f"the job queue's broker (GTP_BROKER_URL) did not accept the job within "
                f"{self.timeout_s:g} s (GTP_BROKER_TIMEOUT_S): it is down or not answering; nothing was "
                "queued, retry after the Retry-After seconds",
                retry_after=5,
            ) from (failure[0] if failure else None)


# ---- the worker side ----------------------------------------------------------------------------
_service = None  # one Service per worker process, made at its first job (after the pool forks)


def _worker_service():  # -> service.app.usecases.Service
    global _service
    if _service is None:
        from service.app.usecases import Service

        _service = Service.from_settings(Settings())
    return _service


def _run_store_job(task: Task, job_id: str) -> str:
    from service.app.store_jobs import RetryLater, run_store_job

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
