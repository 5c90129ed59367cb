"""Collision labelling of one robot system for the numerical SCDF (App. A).

:class:`SystemLabeller` adapts a system and a family (its obstacle family, or ``self``)
to the callables of :mod:`nscdf.scdf.dataset`: ``label_grid(g)``, ``label_points(q, g)``,
``sample_obstacles(n, rng)``, plus ``many(G)`` that labels the grid for a whole shard of
obstacles in one batched call (forward kinematics of the grid is then shared by all of
them). Verdicts come from :class:`nscdf.collision.CompiledChecker`, which the tests prove
equal to the numpy checker and to the exact python-fcl checker. The object is picklable (it rebuilds its checker
lazily), so it works in the dataset's process pool.

Example:
    >>> lab = SystemLabeller("sc3", "sphere", grid=16)
    >>> G = lab.sample_obstacles(2, np.random.default_rng(0))
    >>> lab.many(G).shape
    (2, 16, 16, 16)
"""

from __future__ import annotations

import numpy as np

from nscdf.scdf.numerical import grid_points
from nscdf.systems import get

__all__ = ["SystemLabeller", "families"]


def families(system_id: str) -> list[str]:
    """The families learned for a system: its obstacle family and ``self``."""
    return [get(system_id).family, "self"]


class SystemLabeller:
    """Labels configurations of ``system_id`` against one obstacle of ``family``
    (or self-collision for ``family == "self"``) on an ``grid``^D grid over the limits."""

    def __init__(self, system_id: str, family: str, grid: int, obstacle_ranges: dict | None = None,
                 threads: int | None = None) -> None:
        s = get(system_id)
        if family not in families(system_id):
            raise ValueError(f"system {system_id} has families {families(system_id)}, not {family!r}")
        if grid < 2:
            raise ValueError(f"grid must be >= 2, got {grid}")
        self.system_id, self.family, self.grid = system_id, family, int(grid)
        self.obstacle_ranges = obstacle_ranges
        self.threads = threads
        self.lower, self.upper = s.lower.copy(), s.upper.copy()
        self.dof = s.dof
        self.n_geom = 0 if family == "self" else s.geom_dim
        self._checker = None
        self._grid = None

    def __getstate__(self) -> dict:
        d = dict(self.__dict__)
        d["_checker"] = d["_grid"] = None
        return d

    @property
    def checker(self):
        if self._checker is None:
            from nscdf.collision import CompiledChecker

            self._checker = CompiledChecker(get(self.system_id), n_threads=self.threads)
        return self._checker

    @property
    def grid_q(self) -> np.ndarray:
        """(grid^D, D) grid configurations, C order (last joint fastest)."""
        if self._grid is None:
            self._grid = grid_points(self.lower, self.upper, self.grid)
        return self._grid

    def sample_obstacles(self, n: int, rng: np.random.Generator) -> np.ndarray:
        if self.family == "self":
            return np.zeros((n, 0))
        return get(self.system_id).sample_obstacles(n, rng, self.obstacle_ranges)

    def label_points(self, q: np.ndarray, g: np.ndarray) -> np.ndarray:
        """(B, D), (G,) -> (B,) verdicts against one obstacle (or self-collision)."""
        q = np.clip(np.asarray(q, dtype=float), self.lower, self.upper)
        if self.family == "self":
            return self.checker.collide_self(q)
        return self.checker.collide_obstacles(q, np.asarray(g, dtype=float)[None])[:, 0]

    def label_grid(self, g: np.ndarray) -> np.ndarray:
        """(G,) -> bool (grid,)*D."""
        return self.label_points(self.grid_q, g).reshape((self.grid,) * self.dof)

    def many(self, G: np.ndarray) -> np.ndarray:
        """(K, G) -> bool (K, grid, ..., grid): the grid labelled for K obstacles at once."""
        G = np.asarray(G, dtype=float)
        shape = (len(G),) + (self.grid,) * self.dof
        if self.family == "self":
            return np.broadcast_to(self.label_grid(np.zeros(0)), shape).copy()
        return self.checker.collide_obstacles(self.grid_q, G).T.reshape(shape)
