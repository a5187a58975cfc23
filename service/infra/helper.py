"""Helper processes: one that prepares large query meshes beside a request (service.infra.mesh_cache), and
mesh readers that parse uploaded files where a deadline and a memory bound can be enforced (MeshReaders).

`python -m service.infra.helper` reads tasks from standard input and writes answers on the standard output it
started with (anything else the process prints goes to standard error). Each message is one pickle:
the helper first writes "ready" once gtp is imported and compiled, then, per task (vertices, faces,
seed), ("ok", (segmentation, mass properties)) or ("error", text). It exits at the end of
its input, so it never outlives the process that started it.

`python -m service.infra.helper read MEMORY_BYTES` is a mesh reader: once started it limits its own address
space (RLIMIT_AS) to its resting size plus MEMORY_BYTES, then per task (bytes, format, max_faces,
limits) answers with the cleaned mesh's arrays or the refusal, each answer a length-prefixed pickle.
The server kills a reader that is still reading at the request's deadline and starts another; a reader
whose memory grew well past its resting size exits after answering, so its memory goes back to the
system.

A plain subprocess rather than multiprocessing: multiprocessing's spawn and forkserver children import
the parent's __main__ script again, which reruns any script that is not guarded by
`if __name__ == "__main__"` (a user's, embedding the service).
"""

from __future__ import annotations

import os
import pickle
import select
import struct
import subprocess
import sys
import threading
import time
from typing import IO, Any

import numpy as np

from gtp.budget import BudgetExceeded, Cancelled, current_budget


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
                [sys.executable, "-m", "service.infra.helper"], stdin=subprocess.PIPE, stdout=subprocess.PIPE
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


# ---- mesh readers ------------------------------------------------------------------------------
# A reader whose RSS grew this far past its resting RSS while reading exits after answering.
RECYCLE_BYTES = 200 * 1024 * 1024
_FRAME = struct.Struct("<Q")
# A file this small is read by the caller itself while a reader is still starting (its counts were checked
# before; reading it takes a fraction of the time a reader takes to start).
SMALL_FILE_BYTES = 256 * 1024


class ReadRefused(Exception):
    """The reader refused the file: kind 'unsupported' (the format), 'mesh' (gtp.meshfile's MeshError),
    'memory' (reading needed more than the reader's address space), 'failed' (the reader died)."""

    def __init__(self, kind: str, message: str) -> None:
        super().__init__(message)
        self.kind = kind
        self.message = message


def _statm(field: int) -> int:
    """Field of /proc/self/statm in bytes (0: address space, 1: RSS); 0 where there is no /proc."""
    try:
        with open("/proc/self/statm") as statm:
            return int(statm.read().split()[field]) * os.sysconf("SC_PAGE_SIZE")
    except OSError:
        return 0


def _rss() -> int:
    return _statm(1)


def read_main(memory_bytes: int) -> None:
    """A mesh reader's loop (module docstring)."""
    import resource

    import trimesh

    from gtp.meshfile import MeshError, UnsupportedFormat, load_mesh

    answers = os.fdopen(os.dup(1), "wb")
    os.dup2(2, 1)
    tasks = sys.stdin.buffer
    box = trimesh.creation.box((0.1, 0.1, 0.1)).export(file_type="stl")
    load_mesh(box, "stl", max_faces=100)  # warm up: the first real file finds everything imported
    resting_size = _statm(0)
    if resting_size:  # the address space at rest, and what reading may add to it
        room = resting_size + memory_bytes
        resource.setrlimit(resource.RLIMIT_AS, (room, room))
    _send_frame(answers, "ready")
    resting = _rss()
    while True:
        try:
            data, fmt, max_faces, limits = pickle.load(tasks)
        except EOFError:
            return
        answer: tuple[str, Any]
        try:
            loaded = load_mesh(data, fmt, max_faces=max_faces, limits=limits)
            mesh = loaded.mesh
            arrays = (np.asarray(mesh.vertices), np.asarray(mesh.faces), loaded.input_faces)
            answer = (
                "ok",
                (*arrays, loaded.watertight, loaded.format, loaded.n_input_faces, loaded.warnings),
            )
            del loaded, mesh, arrays
        except UnsupportedFormat as error:
            answer = ("unsupported", str(error))
        except MeshError as error:
            answer = ("mesh", str(error))
        except MemoryError:
            answer = ("memory", "")
        except Exception as error:  # a parser's bug: reported as a file that cannot be read
            answer = ("failed", f"{type(error).__name__}: {error}")
        del data
        # A reader that grew stays grown (the allocator keeps freed memory): it leaves after answering,
        # and the server starts a fresh one.
        leaving = answer[0] == "memory" or _rss() > resting + RECYCLE_BYTES
        try:
            _send_frame(answers, (*answer, leaving))
        except MemoryError:
            _send_frame(answers, ("memory", "", True))
        if leaving:
            return


def _send_frame(stream: IO[bytes], message: object) -> None:
    body = pickle.dumps(message, protocol=pickle.HIGHEST_PROTOCOL)
    stream.write(_FRAME.pack(len(body)) + body)
    stream.flush()


class _ReaderGone(Exception):
    pass


class _Reader:
    """One started mesh reader process."""

    def __init__(self, memory_bytes: int) -> None:
        env = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
        self.process = subprocess.Popen(
            [sys.executable, "-m", "service.infra.helper", "read", str(memory_bytes)],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            env=env,
        )
        self.ready = False

    def alive(self) -> bool:
        return self.process.poll() is None

    def answered(self) -> bool:
        """Whether the reader has written something not read yet (its "ready", once started)."""
        assert self.process.stdout is not None
        return bool(select.select([self.process.stdout.fileno()], [], [], 0)[0])

    def receive(self, deadline: float, budget: Any) -> Any:
        """The next framed answer; TimeoutError past the deadline, Cancelled when the budget is
        cancelled, _ReaderGone when the reader died."""
        assert self.process.stdout is not None
        fd = self.process.stdout.fileno()
        buffer = bytearray()
        wanted = _FRAME.size
        header_read = False
        while len(buffer) < wanted:
            if budget is not None and budget.cancelled:
                raise Cancelled(budget.seconds)
            left = deadline - time.monotonic()
            if left <= 0:
                raise TimeoutError()
            readable, _, _ = select.select([fd], [], [], min(left, 0.1))
            if not readable:
                continue
            chunk = os.read(fd, max(wanted - len(buffer), 1 << 16) if header_read else wanted - len(buffer))
            if not chunk:
                raise _ReaderGone()
            buffer += chunk
            if not header_read and len(buffer) >= _FRAME.size:
                header_read = True
                wanted = _FRAME.size + _FRAME.unpack_from(buffer)[0]
        return pickle.loads(bytes(buffer[_FRAME.size : wanted]))

    def kill(self) -> None:
        if self.process.poll() is None:
            self.process.kill()
        self.process.wait()
        for stream in (self.process.stdin, self.process.stdout):
            if stream is not None:
                stream.close()


class MeshReaders:
    """Mesh reader processes, one per file being read at once (up to `size`), started when first needed
    and kept for the next file; a spare is started beside a reader that was killed or exited.

    read() parses a file in one of them within a deadline: the open time budget's (gtp.budget), else
    `timeout_s`. Past it the reader is killed and BudgetExceeded raised; a file the reader refuses
    raises ReadRefused. Returns None when no reader can be started here (an embedded interpreter):
    the caller reads the file itself.
    """

    def __init__(self, size: int, memory_bytes: int) -> None:
        self.size = size
        self.memory_bytes = memory_bytes
        self._idle: list[_Reader] = []
        self._started = 0
        self._unavailable = False
        self._failed_starts = 0
        self._changed = threading.Condition()

    def read(
        self, data: bytes, fmt: str, max_faces: int, limits: Any, timeout_s: float
    ) -> tuple[Any, ...] | None:
        budget = current_budget()
        seconds = budget.seconds if budget is not None else timeout_s
        deadline = budget.deadline if budget is not None else time.monotonic() + timeout_s
        reader = self._acquire(deadline, seconds)
        if reader is None:
            return None
        if not reader.ready and len(data) <= SMALL_FILE_BYTES and not reader.answered():
            self._release(reader, kept=True)  # still starting: a small file is read by the caller
            return None
        if not reader.ready and not self._await_ready(reader, deadline, budget):
            return None  # it died starting: this file is read by the caller
        kept = False
        try:
            stdin = reader.process.stdin
            assert stdin is not None
            pickle.dump((data, fmt, max_faces, limits), stdin, protocol=pickle.HIGHEST_PROTOCOL)
            stdin.flush()
            status, value, leaving = reader.receive(deadline, budget)
            kept = not leaving
        except TimeoutError as error:
            raise BudgetExceeded(seconds) from error
        except (_ReaderGone, OSError, EOFError, pickle.UnpicklingError) as error:
            raise ReadRefused("failed", "the reader process stopped") from error
        finally:
            self._release(reader, kept)
        if status != "ok":
            raise ReadRefused(status, value)
        return value  # type: ignore[no-any-return]

    def _await_ready(self, reader: _Reader, deadline: float, budget: Any) -> bool:
        """True once a started reader said it is ready; False (and the reader dropped, and after
        MAX_FAILED_STARTS such failures no reader started again) when it died starting."""
        try:
            ready = reader.receive(deadline, budget) == "ready"
        except (_ReaderGone, OSError, EOFError, pickle.UnpicklingError):
            ready = False
        except BaseException:
            self._release(reader, kept=False)
            raise
        if ready:
            reader.ready = True
            self._failed_starts = 0
            return True
        with self._changed:
            self._failed_starts += 1
            if self._failed_starts >= MAX_FAILED_STARTS:
                self._unavailable = True
            self._forget(reader)
            self._changed.notify()
        return False

    def prestart(self) -> None:
        """Start one reader now, so the first file does not wait for it to start."""
        with self._changed:
            if self._idle or self._started >= self.size or self._unavailable:
                return
            try:
                self._idle.append(_Reader(self.memory_bytes))
                self._started += 1
            except (OSError, ValueError):
                self._unavailable = True

    def _acquire(self, deadline: float, seconds: float) -> _Reader | None:
        with self._changed:
            while True:
                while self._idle:
                    reader = self._idle.pop()
                    if reader.alive():
                        return reader
                    self._forget(reader)
                if self._unavailable:
                    return None
                if self._started < self.size:
                    try:
                        reader = _Reader(self.memory_bytes)
                    except (OSError, ValueError):
                        self._unavailable = True
                        return None
                    self._started += 1
                    return reader
                left = deadline - time.monotonic()
                if left <= 0:
                    raise BudgetExceeded(seconds)
                self._changed.wait(min(left, 0.5))

    def _release(self, reader: _Reader, kept: bool) -> None:
        """Back to the idle readers when it answered; else killed, and a spare started in its place."""
        if kept and reader.alive():
            with self._changed:
                self._idle.append(reader)
                self._changed.notify()
            return
        with self._changed:
            self._forget(reader)
            if not self._unavailable:
                try:
                    self._idle.append(_Reader(self.memory_bytes))
                    self._started += 1
                except (OSError, ValueError):
                    pass
            self._changed.notify()

    def _forget(self, reader: _Reader) -> None:
        reader.kill()
        self._started -= 1

    def stop(self) -> None:
        """Stop every idle reader (one reading stops when its read ends)."""
        with self._changed:
            idle, self._idle = self._idle, []
            self._started -= len(idle)
        for reader in idle:
            reader.kill()


_READERS: dict[int, MeshReaders] = {}
_READERS_LOCK = threading.Lock()


def mesh_readers(size: int, memory_bytes: int) -> MeshReaders:
    """The process's mesh readers of this memory bound (shared by every app in the process), with room
    for at least `size` reading at once."""
    with _READERS_LOCK:
        readers = _READERS.get(memory_bytes)
        if readers is None:
            readers = _READERS[memory_bytes] = MeshReaders(size, memory_bytes)
            readers.prestart()
        readers.size = max(readers.size, size)
        return readers


if __name__ == "__main__":
    if sys.argv[1:2] == ["read"]:
        read_main(int(sys.argv[2]))
    else:
        main()
