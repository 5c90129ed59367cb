"""Collision checkers built from the URDF/SRDF assets: exact (python-fcl), batched (numpy),
compiled (one fused numba kernel) and the fastest (the compiled one, or a per-call dispatch
by batch size between FCL and numpy).

Example:
    >>> from nscdf import systems
    >>> from nscdf.collision import BatchedChecker, ExactChecker
    >>> s = systems.get("wd")
    >>> exact, fast = ExactChecker(s), BatchedChecker(s)
"""

from nscdf.collision.batched import BatchedChecker
from nscdf.collision.compiled import CompiledChecker
from nscdf.collision.exact import ExactChecker
from nscdf.collision.hybrid import FastestChecker

__all__ = ["BatchedChecker", "CompiledChecker", "ExactChecker", "FastestChecker"]
