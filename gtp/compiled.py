"""Every numba-compiled piece of gtp, compiled ahead into numba's disk cache and loaded from it.

Compiling holds LLVM's memory in the compiling process for good, and takes far longer than loading, so
a process that answers requests should never compile: `prepare()` first compiles whatever numba's cache
lacks in short-lived child processes (one module each, as many at once as there are cores), then loads
every piece from the cache into this process. `python -m gtp.compiled` does the compiling alone: `make
setup` runs it after installing, and the Docker image at build time, where the image's user could not
write the cache beside the modules; it also builds the preset hands' sweep grids into their cache.
"""

from __future__ import annotations

import hashlib
import importlib
import os
import subprocess
import sys
import tempfile
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager
from pathlib import Path
from types import ModuleType

# The modules with compiled pieces: the superquadric solver, the part-ranking bit count, the sweep check,
# the first-hit steps, the tie settling, the layout screen's nearest-point table and the storage form's
# walk, and the depth PNG reader's row filters. Each has a warm_up() that calls its pieces once on small
# inputs.
MODULES = ("fitting_lm", "similarity", "sweep", "rays", "ties", "registration", "meshorder", "pointfile")


def _module(name: str) -> ModuleType:
    return importlib.import_module(f"gtp.{name}")


def warm_up() -> None:
    """Compile, or load from numba's disk cache, every piece in this process."""
    for name in MODULES:
        _module(name).warm_up()


def _compile_in_child(name: str) -> None:
    """Compile one module's pieces into the cache in a new interpreter, which then exits."""
    code = f"from gtp import compiled; compiled.warm_and_mark({name!r})"
    subprocess.run([sys.executable, "-c", code], check=True, stdout=subprocess.DEVNULL)


def _marker(name: str) -> Path | None:
    """The file saying that numba's cache holds everything the module's warm_up() compiles, for this
    source, numba release and CPU: beside the module's cache files, named by a digest of the three.
    None when numba keeps no cache folder for the module."""
    import numba
    from numba.core.dispatcher import Dispatcher
    from numba.core.registry import cpu_target

    module = _module(name)
    kernels = [v for v in vars(module).values() if isinstance(v, Dispatcher)]
    folder = next((getattr(getattr(k, "_cache", None), "_cache_path", None) for k in kernels), None)
    if folder is None or module.__file__ is None:
        return None
    digest = hashlib.sha1(Path(module.__file__).read_bytes())
    digest.update(numba.__version__.encode())
    digest.update(repr(cpu_target.target_context.codegen().magic_tuple()).encode())
    return Path(folder) / f"gtp-{name}-{digest.hexdigest()[:16]}.warm"


def warm_and_mark(name: str) -> None:
    """Compile or load one module's pieces, then mark its cache complete (a child's work)."""
    _module(name).warm_up()
    marker = _marker(name)
    if marker is not None:
        try:
            marker.touch()
        except OSError:  # a cache folder this user cannot write: the next process compiles again
            pass


def uncached() -> list[str]:
    """The modules whose warm_up() numba's cache may not hold in full: no child has marked them since
    their source, numba or the CPU changed."""
    names = []
    for name in MODULES:
        marker = _marker(name)
        if marker is None or not marker.exists():
            names.append(name)
    return names


@contextmanager
def _compile_lock() -> Iterator[None]:
    """One compiling at a time for one installation of gtp: server processes started together wait for
    the first to fill the cache instead of compiling the same pieces side by side."""
    where = hashlib.sha1(str(Path(__file__).resolve().parent).encode()).hexdigest()[:12]
    path = Path(tempfile.gettempdir()) / f"gtp-compile-{where}.lock"
    try:
        import fcntl
    except ImportError:  # not POSIX: no lock, the compiles only overlap
        yield
        return
    with path.open("a") as handle:
        fcntl.flock(handle, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(handle, fcntl.LOCK_UN)


def compile_ahead(processes: int | None = None) -> list[str]:
    """Compile into numba's disk cache every module it lacks, in child processes (at most `processes`
    at once, by default one per core), leaving this process's memory as it was. Returns the modules
    compiled."""
    with _compile_lock():
        names = uncached()
        if names:
            workers = max(1, min(len(names), processes or os.cpu_count() or 1))
            with ThreadPoolExecutor(max_workers=workers) as pool:
                list(pool.map(_compile_in_child, names))
    return names


def prepare() -> None:
    """Before a process's first request: compile what the cache lacks elsewhere, then load it all here."""
    compile_ahead()
    warm_up()


def build_preset_grids() -> None:
    """Build the preset hands' sweep grids into their cache (gtp.sweep.grid_cache_dir), so that no
    request waits seconds for one."""
    from gtp.hand import preset_hand
    from gtp.sweep import sweep_grid

    for name in ("robotiq-2f85", "franka"):
        sweep_grid(preset_hand(name))


if __name__ == "__main__":
    compiled = compile_ahead()
    print(f"gtp: compiled {', '.join(compiled)}" if compiled else "gtp: every compiled piece is cached")
    build_preset_grids()
    sys.exit(0)
