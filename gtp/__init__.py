"""gtp: grasp transfer by parts. Pure geometry and grasping; knows nothing of HTTP or SQL."""

from gtp.superquadric import Superquadric

__all__ = ["Superquadric"]
