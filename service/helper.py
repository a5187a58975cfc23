"""The helper process that prepares large query meshes beside a request (service.mesh_cache).

`python -m service.helper` reads tasks from standard input and writes answers on the standard output it
started with (anything else the process prints goes to standard error). Each message is one pickle:
the helper first writes "ready" once gtp is imported and compiled, then, per task (vertices, faces,
seed), ("ok", (segmentation, mass properties)) or ("error", text). It exits at the end of
its input, so it never outlives the process that started it.

A plain subprocess rather than multiprocessing: multiprocessing's spawn and forkserver children import
the parent's __main__ script again, which reruns any script that is not guarded by
`if __name__ == "__main__"` (a user's, embedding the service).
"""

from __future__ import annotations

import os
import pickle
import subprocess
import sys
import threading
from typing import IO, Any

import numpy as np


def prepare(vertices: np.ndarray, faces: np.ndarray, seed: int) -> tuple[Any, Any]:
    """The segmentation and the mass properties of the mesh of these arrays, built as gtp.meshfile
    builds a loaded mesh."""
    import trimesh

    from gtp.segmentation import segment_mesh
    from gtp.simulation import mass_properties

    mesh = trimesh.Trimesh(vertices=vertices, faces=faces, process=False, validate=False)
    return segment_mesh(mesh, seed=seed), mass_properties(mesh)


def _warm_up() -> None:
    """Prepare a small mesh once, so the first real task finds gtp imported and compiled."""
    import trimesh

    mesh = trimesh.creation.capsule(height=0.1, radius=0.02, count=[8, 8])
    prepare(np.asarray(mesh.vertices), np.asarray(mesh.faces), 0)


def main() -> None:
    answers = os.fdopen(os.dup(1), "wb")
    os.dup2(2, 1)  # what libraries print goes to standard error, never into the answers
    tasks = sys.stdin.buffer
    _warm_up()
    _send(answers, "ready")
    while True:
        try:
            vertices, faces, seed = pickle.load(tasks)
        except EOFError:
            return
        try:
            answer: tuple[str, object] = ("ok", prepare(vertices, faces, seed))
        except Exception as error:  # the caller prepares in-process instead, and meets the error there
            answer = ("error", f"{type(error).__name__}: {error}")
        _send(answers, answer)


def _send(stream: IO[bytes], message: object) -> None:
    pickle.dump(message, stream, protocol=pickle.HIGHEST_PROTOCOL)
    stream.flush()


class HelperFailed(RuntimeError):
    """The helper could not answer (it died, or the task failed there)."""


MAX_FAILED_STARTS = 3  # a helper that dies this many times before it is ready is not started again


class Helper:
    """A started helper process: one task at a time; started lazily and warmed up in the background."""

    def __init__(self) -> None:
        self._process: subprocess.Popen[bytes] | None = None
        self._failed_starts = 0
        self._ready = threading.Event()
        self._busy = threading.Lock()  # one task at a time
        self._lock = threading.Lock()  # starting and stopping

    def try_acquire(self) -> bool:
        """True (and the helper reserved for one task) when it is up and idle; starts it when it is not
        running. Release with release()."""
        with self._lock:
            if self._process is None or self._process.poll() is not None:
                if self._process is not None and not self._ready.is_set():
                    self._failed_starts += 1
                if self._failed_starts < MAX_FAILED_STARTS:
                    self._start()
                return False
        if not self._ready.is_set() or not self._busy.acquire(blocking=False):
            return False
        return True

    def release(self) -> None:
        self._busy.release()

    def send(self, vertices: np.ndarray, faces: np.ndarray, seed: int) -> None:
        """Send the helper a task (prepare); HelperFailed when it died. Between try_acquire() and release();
        the helper works on it while the caller goes on, until answer()."""
        process = self._process
        assert process is not None and process.stdin is not None
        try:
            _send(process.stdin, (np.ascontiguousarray(vertices), np.ascontiguousarray(faces), int(seed)))
        except OSError as error:
            self.stop()
            raise HelperFailed(f"the helper process stopped: {error}") from error

    def answer(self) -> tuple[Any, Any]:
        """The answer to the task sent; HelperFailed when the helper died or the task failed there."""
        process = self._process
        assert process is not None and process.stdout is not None
        try:
            status, value = pickle.load(process.stdout)
        except (OSError, EOFError, pickle.UnpicklingError) as error:
            self.stop()
            raise HelperFailed(f"the helper process stopped: {error}") from error
        if status != "ok":
            raise HelperFailed(str(value))
        return value  # type: ignore[no-any-return]

    def stop(self) -> None:
        """Stop the helper (the next try_acquire starts another)."""
        with self._lock:
            process, self._process = self._process, None
            self._ready.clear()
        if process is not None:
            process.kill()
            process.wait()
            for stream in (process.stdin, process.stdout):
                if stream is not None:
                    stream.close()

    @property
    def pid(self) -> int | None:
        return None if self._process is None else self._process.pid

    def _start(self) -> None:
        self._ready.clear()
        try:
            process = subprocess.Popen(
                [sys.executable, "-m", "service.helper"], stdin=subprocess.PIPE, stdout=subprocess.PIPE
            )
        except (OSError, ValueError):  # no interpreter to start (an embedded one): never use a helper
            self._failed_starts = MAX_FAILED_STARTS
            return
        self._process = process
        threading.Thread(target=self._await_ready, args=(process,), daemon=True).start()

    def _await_ready(self, process: subprocess.Popen[bytes]) -> None:
        assert process.stdout is not None
        try:
            if pickle.load(process.stdout) == "ready" and process is self._process:
                self._failed_starts = 0
                self._ready.set()
        except (OSError, EOFError, pickle.UnpicklingError):
            pass  # it died starting; the next try_acquire starts another


if __name__ == "__main__":
    main()
