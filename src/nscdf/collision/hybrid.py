"""The fastest checker: python-fcl for small batches, numpy for large ones.

:class:`FastestChecker` answers the queries of :class:`ExactChecker` (``in_collision``,
``collide_self``, ``collide_obstacles``) and dispatches each call by its batch size: up to
the system's crossover the optimised FCL checker (about 20-60 us per configuration and no
per-call numpy overhead, so it wins for the tens of states of an OMPL motion validator),
above it the batched numpy checker (a per-call overhead of about 1-3 ms, then 3-10 us per
configuration). Both give the same verdicts away from contact (``tests/test_collision.py``:
they may differ only within :data:`CONTACT_TOLERANCE` of contact, where FCL's GJK may miss a
shallow penetration), so the dispatch does not change any verdict there.

Crossovers (:data:`CROSSOVER`) were measured on a 2-core machine with 1 and 3 obstacles by
:func:`measure_crossover` (median per-configuration times, batch sizes 16..2048, batched
checker on one thread as in the planners): the smallest batch size from which the batched
checker was at least as fast (sc3 128/128, sc4 256/256, mr 512/256, wd 1024/1024, arm6
2048/1024; near the crossover both cost about the same, 10-25 us per configuration). They are
constants, not measured at construction, so that a planner's behaviour does not depend on
machine load; pass ``crossover=`` (or use :func:`measure_crossover`) to override.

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
from collections.abc import Callable

import numpy as np

from nscdf.collision.batched import BatchedChecker
from nscdf.collision.exact import ExactChecker
from nscdf.systems.registry import System
from nscdf.world import World

__all__ = ["CROSSOVER", "FastestChecker", "measure_crossover"]

#: batch size from which the batched (numpy) checker is used, per system id
CROSSOVER: dict[str, int] = {"sc3": 128, "sc4": 256, "mr": 512, "wd": 1024, "arm6": 1024}
_DEFAULT_CROSSOVER = 256


class FastestChecker:
    """Per-call dispatch between :class:`ExactChecker` (batches below ``crossover``) and
    :class:`BatchedChecker` (batches of ``crossover`` configurations or more).

    Args:
        system: the system.
        crossover: batch size from which the batched checker answers; default
            :data:`CROSSOVER` of the system.
        n_threads: threads of the batched checker (``None``: its default).
    """

    def __init__(
        self, system: System, crossover: int | None = None, n_threads: int | None = None
    ) -> None:
        self.system = system
        self.exact = ExactChecker(system)
        self.batched = BatchedChecker(system, n_threads=n_threads)
        c = CROSSOVER.get(system.id, _DEFAULT_CROSSOVER) if crossover is None else int(crossover)
        if c < 1:
            raise ValueError(f"crossover must be >= 1, got {crossover}")
        self.crossover = c

    def _pick(self, q):
        n = np.shape(q)[0] if np.ndim(q) == 2 else 1
        return self.batched if n >= self.crossover else self.exact

    def in_collision(self, q, world: World) -> np.ndarray:
        """(B, D) -> (B,): obstacle hit, self-collision or kinematic infeasibility."""
        return self._pick(q).in_collision(q, world)

    def collide_self(self, q) -> np.ndarray:
        """(B, D) -> (B,) self-collision or kinematic infeasibility."""
        return self._pick(q).collide_self(q)

    def collide_obstacles(self, q, G) -> np.ndarray:
        """(B, D) x (N, G) -> (B, N) verdicts, one obstacle at a time (no self-collision)."""
        return self._pick(q).collide_obstacles(q, G)

    def validity(self, world: World) -> Callable[[np.ndarray], np.ndarray]:
        """A validity function ``q (B, D) -> (B,) collision-free`` in ``world`` (the form
        of :data:`nscdf.plan.api.CHECKERS`)."""
        self.system.check_world(world)
        return lambda q: ~self.in_collision(q, world)


def measure_crossover(
    system: System,
    world: World,
    sizes=(1, 4, 16, 32, 64, 128, 256, 512, 1024, 2048, 4096),
    seconds: float = 0.05,
    rng: np.random.Generator | None = None,
    n_threads: int | None = None,
) -> tuple[int, dict[int, tuple[float, float]]]:
    """Time both checkers' ``in_collision`` per configuration on random batches.

    Returns:
        ``(crossover, table)``: the smallest size from which the batched checker was at
        least as fast at every larger size measured (the largest size + 1 if never), and
        ``{size: (exact_us, batched_us)}`` per configuration (median of repeats).
    """
    rng = np.random.default_rng(0) if rng is None else rng
    exact, batched = ExactChecker(system), BatchedChecker(system, n_threads=n_threads)
    table: dict[int, tuple[float, float]] = {}
    for n in sizes:
        q = system.sample_uniform(n, rng)
        row = []
        for chk in (exact, batched):
            chk.in_collision(q, world)  # warm up
            times, t_end = [], time.perf_counter() + seconds
            while time.perf_counter() < t_end or len(times) < 3:
                t0 = time.perf_counter()
                chk.in_collision(q, world)
                times.append(time.perf_counter() - t0)
            row.append(float(np.median(times)) / n * 1e6)
        table[n] = (row[0], row[1])
    cross = max(sizes) + 1
    for n in sorted(sizes, reverse=True):
        if table[n][1] <= table[n][0]:
            cross = n
        else:
            break
    return cross, table
