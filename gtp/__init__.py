"""gtp: grasp transfer by parts. Pure geometry and grasping; knows nothing of HTTP or SQL."""

from __future__ import annotations

from typing import Any

__all__ = ["Superquadric"]


def __getattr__(name: str) -> Any:
    # Loaded on first use, so `gtp.defaults` (read by the command line's --help) costs no numpy import.
    if name == "Superquadric":
        from gtp.superquadric import Superquadric

        return Superquadric
    raise AttributeError(f"module 'gtp' has no attribute {name!r}")
