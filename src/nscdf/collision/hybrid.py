"""The fastest exact-equivalent checker, and the per-batch-size timing that chooses it.

:class:`FastestChecker` is the checker the planners and the OMPL baselines use when asked for
the "fastest" one. It is the compiled checker (:class:`~nscdf.collision.CompiledChecker`):
measured against python-fcl (:class:`ExactChecker`) and numpy (:class:`BatchedChecker`) with
:func:`measure_batch_sizes` on a 2-core machine, 3 obstacles, one thread, it was the fastest
at every batch size from 1 to 4096 configurations (1 configuration: 11-14 us against FCL's
27-56 us; 64 configurations: 0.7-1.4 us per configuration against 13-21 us), so there is
nothing left to dispatch. (Until the compiled kernel existed this class switched from FCL to
numpy at a per-system batch size of 128-1024.) ``nscdf bench collision`` reports the same
table for a system.

The verdicts are the other checkers' (``tests/test_collision.py``: identical to numpy, and to
FCL except within :data:`~nscdf.collision.exact.CONTACT_TOLERANCE` of contact, where FCL's
GJK may call a shallow penetration free).

Example:
    >>> from nscdf import World, systems
    >>> from nscdf.collision import FastestChecker
    >>> s = systems.get("sc3")
    >>> chk = FastestChecker(s)
    >>> w = World("sc3", [{"family": "sphere", "g": [0.35, 0.0, 0.4, 0.05]}])
    >>> bool(chk.in_collision([[0.0, 0.0, 0.0]], w)[0])
    True
"""

from __future__ import annotations

import time

import numpy as np

from nscdf.collision.batched import BatchedChecker
from nscdf.collision.compiled import CompiledChecker
from nscdf.collision.exact import ExactChecker
from nscdf.systems.registry import System
from nscdf.world import World

__all__ = ["FastestChecker", "measure_batch_sizes"]


class FastestChecker(CompiledChecker):
    """The fastest checker with the exact checker's verdicts: the compiled one at every
    batch size (see the module docstring for the measurement)."""


def measure_batch_sizes(
    system: System,
    world: World,
    sizes=(1, 4, 16, 64, 256, 1024, 4096),
    seconds: float = 0.05,
    rng: np.random.Generator | None = None,
    n_threads: int = 1,
) -> dict[int, dict[str, float]]:
    """Median ``in_collision`` time per configuration (us) of the exact, numpy and compiled
    checkers on random batches of each size: ``{size: {"exact": us, "batched": us,
    "compiled": us}}``."""
    rng = np.random.default_rng(0) if rng is None else rng
    checkers = {
        "exact": ExactChecker(system),
        "batched": BatchedChecker(system, n_threads=n_threads),
        "compiled": CompiledChecker(system, n_threads=n_threads),
    }
    table: dict[int, dict[str, float]] = {}
    for n in sizes:
        q = system.sample_uniform(n, rng)
        row = {}
        for name, chk in checkers.items():
            chk.in_collision(q, world)  # warm up
            times, t_end = [], time.perf_counter() + seconds
            while time.perf_counter() < t_end or len(times) < 3:
                t0 = time.perf_counter()
                chk.in_collision(q, world)
                times.append(time.perf_counter() - t0)
            row[name] = float(np.median(times)) / n * 1e6
        table[n] = row
    return table
