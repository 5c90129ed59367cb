"""Seeded benchmark worlds and queries (paper Appendix D, "World space instances").

Settings:

- ``"paper"``: as in the paper, every world holds ONE random obstacle (one geometry vector
  from :meth:`System.sample_obstacles`; for mr, one base offset), plus self-collision, which
  is part of every world implicitly;
- ``"cluttered"``: several obstacles per world (default 5). Not available for mr (its only
  "obstacle" is the other robot's base offset, one per world).

Queries: start/goal pairs, both collision-free (sampled by :meth:`System.sample_free` and
confirmed by the checker), whose straight segment is NOT collision-free: the segment is
densified at ``resolution`` (default :data:`nscdf.plan.ompl_adapters.DEFAULT_RESOLUTION`,
0.02 planned units, the OMPL adapters' motion-validation resolution) and at least one
state must be in collision for the exact (python-fcl) checker. That excludes trivial
queries (paper: "the query pairs cannot be connected with a collision-free line").

Everything is reproducible from the numpy Generator passed in.

Example:
    >>> import numpy as np
    >>> from nscdf import systems
    >>> s = systems.get("sc3")
    >>> worlds = make_worlds(s, 2, "paper", np.random.default_rng(0))
    >>> len(worlds), len(worlds[0].obstacles)
    (2, 1)
"""

from __future__ import annotations

import logging

import numpy as np

from nscdf.plan.ompl_adapters import DEFAULT_RESOLUTION, densify
from nscdf.systems.registry import System
from nscdf.world import Obstacle, World

logger = logging.getLogger(__name__)

__all__ = ["SETTINGS", "make_queries", "make_worlds", "segment_in_collision"]

SETTINGS = ("paper", "cluttered")


def make_worlds(
    system: System,
    n_worlds: int,
    setting: str = "paper",
    rng: np.random.Generator | int | None = None,
    n_obstacles: int = 5,
    ranges: dict | None = None,
) -> list[World]:
    """``n_worlds`` random worlds of ``system``.

    Args:
        system: the robot system.
        n_worlds: number of worlds (>= 1).
        setting: ``"paper"`` (one obstacle per world) or ``"cluttered"`` (``n_obstacles``).
        rng: numpy Generator or seed.
        n_obstacles: obstacles per world in the cluttered setting.
        ranges: obstacle sampling ranges overriding the system's defaults.

    Raises:
        ValueError: unknown setting, ``n_worlds < 1``, ``n_obstacles < 1``, or the cluttered
            setting for a system that supports only one obstacle (mr).
    """
    if setting not in SETTINGS:
        raise ValueError(f"unknown setting {setting!r}; valid: {', '.join(SETTINGS)}")
    if int(n_worlds) < 1:
        raise ValueError(f"n_worlds must be >= 1, got {n_worlds}")
    rng = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
    if setting == "paper":
        per_world = 1
    else:
        if system.max_obstacles is not None and system.max_obstacles < 2:
            raise ValueError(
                f"setting 'cluttered' is not available for system {system.id}: it supports at "
                f"most {system.max_obstacles} obstacle ({system.family}) per world; use 'paper'"
            )
        if int(n_obstacles) < 1:
            raise ValueError(f"n_obstacles must be >= 1, got {n_obstacles}")
        per_world = int(n_obstacles)
    worlds = []
    for _ in range(int(n_worlds)):
        G = system.sample_obstacles(per_world, rng, ranges)
        worlds.append(World(system.id, [Obstacle(system.family, g) for g in G]))
    return worlds


def segment_in_collision(checker, world: World, a, b, resolution: float = DEFAULT_RESOLUTION) -> bool:
    """True if some state of the segment ``a -> b`` densified at ``resolution`` (end points
    included) is in collision for ``checker`` (``in_collision(q, world)``)."""
    states = densify(np.stack([np.asarray(a, float), np.asarray(b, float)]), resolution)
    return bool(np.any(checker.in_collision(states, world)))


def _segment_collides(checker, fast, world: World, a, b, resolution: float) -> bool:
    """Exact verdict "some densified state collides", computed fast: the batched checker
    (same geometry) proposes the colliding states and ``checker`` confirms them. A segment
    the batched checker calls free is skipped as a candidate (a false "free" could only
    drop a valid pair, never admit a straight-line-connectable one)."""
    states = densify(np.stack([a, b]), resolution)
    hit = fast.in_collision(states, world)
    return bool(hit.any() and checker.in_collision(states[hit], world).any())


def make_queries(
    system: System,
    world: World,
    n_queries: int,
    rng: np.random.Generator | int | None = None,
    checker=None,
    resolution: float = DEFAULT_RESOLUTION,
    max_attempts: int | None = None,
    min_queries: int | None = None,
) -> np.ndarray:
    """Collision-free start/goal pairs that a straight collision-free segment cannot connect.

    Candidates come from :meth:`System.sample_free` (batched checker); each end point is
    confirmed free and the segment is required to collide, both by ``checker`` (default: a
    new :class:`~nscdf.collision.ExactChecker`, python-fcl) on the segment densified at
    ``resolution`` planned units (the batched checker only proposes which states to check
    first; the verdict is ``checker``'s).

    Args:
        system: the robot system.
        world: a world of that system.
        n_queries: number of pairs.
        rng: numpy Generator or seed.
        checker: object with ``in_collision(q, world)``; default the exact checker.
        resolution: densification step of the straight-segment test (planned units).
        max_attempts: candidate pairs tried at most (default ``200 * n_queries``).
        min_queries: accept this many pairs (default ``n_queries``) when ``max_attempts``
            candidates gave fewer, with a warning; benchmarks pass 1, so one nearly empty
            world does not end a long run.

    Returns:
        (Q, 2, D) array, ``min_queries <= Q <= n_queries``: ``[:, 0]`` starts, ``[:, 1]``
        goals.

    Raises:
        RuntimeError: fewer than ``min_queries`` pairs after ``max_attempts`` candidates (the
            world is nearly empty, so almost every straight segment is free, or nearly full).
    """
    n_queries = int(n_queries)
    if n_queries < 1:
        raise ValueError(f"n_queries must be >= 1, got {n_queries}")
    system.check_world(world)
    rng = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
    if checker is None:
        from nscdf.collision import ExactChecker

        checker = ExactChecker(system)
    max_attempts = 200 * n_queries if max_attempts is None else int(max_attempts)
    from nscdf.collision import CompiledChecker

    fast = CompiledChecker(system)
    out: list[np.ndarray] = []
    attempts = 0
    while len(out) < n_queries and attempts < max_attempts:
        batch = min(max(4 * (n_queries - len(out)), 8), max_attempts - attempts)
        q = system.sample_free(2 * batch, world, rng).reshape(batch, 2, system.dof)
        free = ~checker.in_collision(q.reshape(-1, system.dof), world).reshape(batch, 2)
        for k in range(batch):
            attempts += 1
            if not free[k].all():
                continue
            if _segment_collides(checker, fast, world, q[k, 0], q[k, 1], resolution):
                out.append(q[k])
                if len(out) == n_queries:
                    break
    min_queries = n_queries if min_queries is None else int(min_queries)
    if len(out) < n_queries and len(out) >= max(min_queries, 1):
        logger.warning("make_queries: only %d of %d query pairs for system %s after %d "
                       "candidate pairs; nearly every straight segment is free in this world",
                       len(out), n_queries, system.id, attempts)
    elif len(out) < n_queries:
        raise RuntimeError(
            f"make_queries: found only {len(out)} of {n_queries} query pairs for system "
            f"{system.id} after {attempts} candidate pairs (max_attempts={max_attempts}): "
            "nearly every straight segment between free configurations is collision-free "
            "(or free space is tiny) in this world"
        )
    return np.stack(out)
