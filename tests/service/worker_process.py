"""A real `gtp worker` in a subprocess (its own process group, so kill -9 takes the whole pool)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path


class WorkerProcess:
    """`python -m service.cli worker --concurrency N` with the given GTP_* settings, once it is ready."""

    def __init__(self, env: dict[str, str], log_path: Path, concurrency: int = 1) -> None:
        self.log_path = log_path
        self._log = open(log_path, "ab")  # noqa: SIM115 (closed in stop)
        self._start = log_path.stat().st_size
        self.process = subprocess.Popen(
            [sys.executable, "-m", "service.cli", "worker", f"--concurrency={concurrency}"],
            env={**os.environ, "GTP_LOG_LEVEL": "info", **env},
            stdout=self._log,
            stderr=subprocess.STDOUT,
            cwd=Path(__file__).resolve().parents[2],
            start_new_session=True,
        )
        self._wait_ready()

    def log(self) -> str:
        return self.log_path.read_bytes()[self._start :].decode(errors="replace")

    def _wait_ready(self, timeout_s: float = 60.0) -> None:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.process.poll() is not None:
                raise RuntimeError(f"gtp worker exited with {self.process.returncode}:\n{self.log()}")
            if " ready." in self.log():
                return
            time.sleep(0.1)
        raise RuntimeError(f"gtp worker was not ready in time:\n{self.log()}")

    def kill(self) -> None:
        """kill -9 of the worker and its pool: no chance to acknowledge, give back or clean up."""
        self._signal(signal.SIGKILL)
        self.process.wait(10)

    def _signal(self, sig: int) -> None:
        try:
            os.killpg(self.process.pid, sig)  # the pool too, even when the main process has gone
        except ProcessLookupError:
            pass

    def stop(self) -> None:
        if self.process.poll() is None:
            self._signal(signal.SIGTERM)
            try:
                self.process.wait(20)
            except subprocess.TimeoutExpired:
                self.kill()
        self._signal(signal.SIGKILL)
        self._log.close()
