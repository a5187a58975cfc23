"""gtp: grasp transfer by parts. Pure geometry and grasping; knows nothing of HTTP or SQL."""

from __future__ import annotations

import os
import sys
from typing import Any

__all__ = ["Superquadric"]

# numpy chooses its float64 loops by CPU when it is imported. On a machine with AVX-512 (its X86_V4
# target) power, arctan2, exp, log, arccos and the like run SVML code, which rounds some results one
# unit in the last place away from the loops every other x86-64 machine runs (checked: turning off the
# AVX2 loops here leaves every transferred number unchanged). A superquadric fit or a ranking near a tie
# can then go the other way, and the same mesh and seed would give other parts on such a machine. gtp
# turns that target off, which numpy honours only if it is not imported yet; every gtp entry point
# (the command line, the service, its helper and workers) imports gtp first. The names are numpy 2.4's
# dispatch targets (constraints.txt pins numpy); one it does not know costs an ImportWarning, no more.
CPU_FEATURES_OFF = ("X86_V4", "AVX512_ICL", "AVX512_SPR")
_off = os.environ.get("NPY_DISABLE_CPU_FEATURES", "").replace(",", " ").split()
if "numpy" not in sys.modules:
    os.environ["NPY_DISABLE_CPU_FEATURES"] = " ".join(_off + [f for f in CPU_FEATURES_OFF if f not in _off])
elif CPU_FEATURES_OFF[0] not in _off:
    from numpy._core._multiarray_umath import __cpu_features__

    if __cpu_features__.get(CPU_FEATURES_OFF[0]):
        import warnings

        warnings.warn(
            "numpy was imported before gtp on a machine with AVX-512, so its float64 functions round "
            "as on no other machine and gtp's results may differ from other machines' near ties; "
            "import gtp first or set NPY_DISABLE_CPU_FEATURES='" + " ".join(CPU_FEATURES_OFF) + "'",
            RuntimeWarning,
            stacklevel=2,
        )


def __getattr__(name: str) -> Any:
    # Loaded on first use, so `gtp.defaults` (read by the command line's --help) costs no numpy import.
    if name == "Superquadric":
        from gtp.superquadric import Superquadric

        return Superquadric
    raise AttributeError(f"module 'gtp' has no attribute {name!r}")
