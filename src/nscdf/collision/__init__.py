"""Collision checkers built from the URDF/SRDF assets: exact (python-fcl), batched (numpy)
and the fastest (per-call dispatch by batch size between the two).

Example:
    >>> from nscdf import systems
    >>> from nscdf.collision import BatchedChecker, ExactChecker
    >>> s = systems.get("wd")
    >>> exact, fast = ExactChecker(s), BatchedChecker(s)
"""

from nscdf.collision.batched import BatchedChecker
from nscdf.collision.exact import ExactChecker
from nscdf.collision.hybrid import FastestChecker

__all__ = ["BatchedChecker", "ExactChecker", "FastestChecker"]
