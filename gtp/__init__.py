"""gtp: grasp transfer by parts. Pure geometry and grasping; knows nothing of HTTP or SQL."""

from __future__ import annotations

import os
import platform
import sys
from typing import Any

__all__ = ["Superquadric"]

# The same mesh, settings and seed must give the same parts on any machine, bit for bit where the
# libraries allow. Two libraries pick their float64 code by CPU when numpy loads, and on a machine with
# AVX-512 both round otherwise than on one without (measured on one Intel machine with AVX-512 against
# an AMD one without: the transfer fingerprint of bench/fingerprint.py differs with either left on and
# matches with both off):
# - numpy's own loops for power, arctan2, exp, log, arccos and the like (its X86_V4 target, SVML code);
# - OpenBLAS, under numpy and scipy, whose matrix kernels for AVX-512 (SkylakeX and later) add up in
#   another order than its Haswell kernels, which every AVX2 machine, Intel or AMD, runs.
# gtp turns the first off and pins the second to Haswell where the CPU has AVX2 and FMA (without them
# the Haswell kernels cannot run, and OpenBLAS keeps its own choice). Both take effect only if numpy is
# not imported yet, so every gtp entry point (the command line, the service, its helper and workers, the
# tests and benches) imports gtp first. A user's own NPY_DISABLE_CPU_FEATURES entries and
# OPENBLAS_CORETYPE are kept. The names are numpy 2.4's dispatch targets (constraints.txt pins numpy);
# one it does not know costs an ImportWarning, no more.
CPU_FEATURES_OFF = ("X86_V4", "AVX512_ICL", "AVX512_SPR")
BLAS_CORE = "Haswell"


def _cpu_flags() -> set[str]:
    """The CPU's feature flags as Linux lists them (empty elsewhere, or when they cannot be read)."""
    try:
        with open("/proc/cpuinfo", encoding="ascii", errors="replace") as f:
            for line in f:
                if line.startswith("flags"):
                    return set(line.partition(":")[2].split())
    except OSError:
        pass
    return set()


def _runs_blas_core() -> bool:
    """True when this CPU can run OpenBLAS's BLAS_CORE kernels (x86-64 with AVX2 and FMA)."""
    return platform.machine().lower() in ("x86_64", "amd64") and {"avx2", "fma"} <= _cpu_flags()


def _pin_numerics() -> None:
    off = os.environ.get("NPY_DISABLE_CPU_FEATURES", "").replace(",", " ").split()
    if "numpy" not in sys.modules:
        os.environ["NPY_DISABLE_CPU_FEATURES"] = " ".join(off + [f for f in CPU_FEATURES_OFF if f not in off])
        if _runs_blas_core():
            os.environ.setdefault("OPENBLAS_CORETYPE", BLAS_CORE)
        return
    if CPU_FEATURES_OFF[0] in off and "OPENBLAS_CORETYPE" in os.environ:
        return
    from numpy._core._multiarray_umath import __cpu_features__

    if __cpu_features__.get("AVX512F"):
        import warnings

        warnings.warn(
            "numpy was imported before gtp on a machine with AVX-512, so numpy and OpenBLAS round "
            "as on no machine without it and gtp's results may differ from other machines' near ties; "
            "import gtp first, or set NPY_DISABLE_CPU_FEATURES='" + " ".join(CPU_FEATURES_OFF) + "' "
            f"and OPENBLAS_CORETYPE={BLAS_CORE}",
            RuntimeWarning,
            stacklevel=3,
        )


_pin_numerics()


def __getattr__(name: str) -> Any:
    # Loaded on first use, so `gtp.defaults` (read by the command line's --help) costs no numpy import.
    if name == "Superquadric":
        from gtp.superquadric import Superquadric

        return Superquadric
    raise AttributeError(f"module 'gtp' has no attribute {name!r}")
