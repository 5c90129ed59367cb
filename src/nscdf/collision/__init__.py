"""Collision checkers built from the URDF/SRDF assets: exact (python-fcl) and batched (numpy).

Example:
    >>> from nscdf import systems
    >>> from nscdf.collision import BatchedChecker, ExactChecker
    >>> s = systems.get("wd")
    >>> exact, fast = ExactChecker(s), BatchedChecker(s)
"""

from nscdf.collision.batched import BatchedChecker
from nscdf.collision.exact import ExactChecker

__all__ = ["BatchedChecker", "ExactChecker"]
