"""Collision labelling of one robot system for the numerical SCDF (App. A).

:class:`SystemLabeller` adapts a system and a family (its obstacle family, or ``self``)
to the callables of :mod:`nscdf.scdf.dataset`: ``label_grid(g)``, ``label_points(q, g)``,
``sample_obstacles(n, rng)``, plus ``many(G)`` that labels the grid for a whole shard of
obstacles in one batched call (forward kinematics of the grid is then shared by all of
them). Verdicts come from :class:`nscdf.collision.CompiledChecker`, which the tests prove
equal to the numpy checker and to the exact python-fcl checker. The object is picklable (it rebuilds its checker
lazily), so it works in the dataset's process pool.

For a system with ``self_groups`` (mr: two identical robots, DESIGN.md) the ``self``
family is one robot: configurations are its group's coordinates (``q[0:2]`` of mr), and
they are labelled inside full configurations whose other groups sit at a fixed
self-collision-free configuration (:func:`family_space`).

Example:
    >>> lab = SystemLabeller("sc3", "sphere", grid=16)
    >>> G = lab.sample_obstacles(2, np.random.default_rng(0))
    >>> lab.many(G).shape
    (2, 16, 16, 16)
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from nscdf.scdf.numerical import grid_points
from nscdf.systems import get

__all__ = ["CROSS_CHECK", "FamilySpace", "SystemLabeller", "families", "family_space"]

#: (configurations, obstacles) of :meth:`SystemLabeller.cross_check`, and its seed
CROSS_CHECK = (256, 4)
CROSS_CHECK_SEED = 20261224


def families(system_id: str) -> list[str]:
    """The families learned for a system: its obstacle family and ``self``."""
    return [get(system_id).family, "self"]


@dataclass(frozen=True)
class FamilySpace:
    """The coordinates a family's network learns over.

    Attributes:
        dof: network input dimension (configuration part).
        lower, upper: (dof,) limits.
        groups: None (the system's own configuration), or the coordinate groups of the
            system the network is applied to (``System.self_groups``; the field takes the
            minimum over them).
        rest: (D,) full configuration the other groups are held at while one group is
            labelled (self-collision-free), or None.
    """

    dof: int
    lower: np.ndarray
    upper: np.ndarray
    groups: tuple[tuple[int, ...], ...] | None = None
    rest: np.ndarray | None = None

    def embed(self, q: np.ndarray) -> np.ndarray:
        """(B, dof) -> (B, D) system configurations: ``q`` in the first group, the others at
        ``rest`` (identity without groups)."""
        if self.groups is None:
            return q
        full = np.broadcast_to(self.rest, (len(q), len(self.rest))).copy()
        full[:, list(self.groups[0])] = q
        return full


def family_space(system_id: str, family: str) -> FamilySpace:
    """The space of ``family``'s network for ``system_id``: the system's configurations,
    or for ``self`` of a system with ``self_groups`` one group's coordinates (checked:
    disjoint groups of one length, equal limits in every group)."""
    s = get(system_id)
    if family not in families(system_id):
        raise ValueError(f"system {system_id} has families {families(system_id)}, not {family!r}")
    groups = s.self_groups if family == "self" else None
    if not groups:
        return FamilySpace(s.dof, s.lower.copy(), s.upper.copy())
    flat = [j for g in groups for j in g]
    if (len({len(g) for g in groups}) != 1 or len(set(flat)) != len(flat)
            or not all(0 <= j < s.dof for j in flat)):
        raise ValueError(f"system {system_id}: self_groups {groups} must be disjoint groups of one "
                         f"length of coordinates 0..{s.dof - 1}")
    g0 = list(groups[0])
    for g in groups[1:]:
        if not (np.array_equal(s.lower[list(g)], s.lower[g0])
                and np.array_equal(s.upper[list(g)], s.upper[g0])):
            raise ValueError(f"system {system_id}: self_groups {g0} and {list(g)} have different "
                             f"limits (the groups must be the same robot)")
    rest = np.clip(np.zeros(s.dof), s.lower, s.upper)  # checked free by the labeller
    return FamilySpace(len(g0), s.lower[g0].copy(), s.upper[g0].copy(),
                       tuple(tuple(int(j) for j in g) for g in groups), rest)


class SystemLabeller:
    """Labels configurations of ``system_id`` against one obstacle of ``family``
    (or self-collision for ``family == "self"``) on an ``grid``^D grid over the limits."""

    def __init__(self, system_id: str, family: str, grid: int, obstacle_ranges: dict | None = None,
                 threads: int | None = None) -> None:
        s = get(system_id)
        space = family_space(system_id, family)
        if grid < 2:
            raise ValueError(f"grid must be >= 2, got {grid}")
        self.system_id, self.family, self.grid = system_id, family, int(grid)
        self.obstacle_ranges = obstacle_ranges
        self.threads = threads
        self.space = space
        self.lower, self.upper = space.lower.copy(), space.upper.copy()
        self.dof = space.dof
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

            checker = CompiledChecker(get(self.system_id), n_threads=self.threads)
            rest = self.space.rest
            if rest is not None and checker.collide_self(rest[None])[0]:
                raise RuntimeError(f"system {self.system_id}: the rest configuration {rest} of "
                                   f"the other self_groups self-collides")
            self.cross_check(checker)
            self._checker = checker
        return self._checker

    def cross_check(self, checker) -> None:
        """Compare ``checker``'s verdicts with python-fcl's (:class:`~nscdf.collision.
        ExactChecker`) on :data:`CROSS_CHECK` seeded random configurations (against as
        many sampled obstacles of the family, or self-collision) before it labels anything
        in this process; RuntimeError naming the disagreement otherwise. The compiled
        checker is tested equal to python-fcl, so a disagreement means its machine code is
        not the one of its sources (a corrupt numba cache: a ``dvc repro`` once labelled
        mr's obstacle dataset with another robot's kernel, without a single colliding row)."""
        from nscdf.collision import ExactChecker

        s = get(self.system_id)
        n_q, n_obs = CROSS_CHECK
        rng = np.random.default_rng(CROSS_CHECK_SEED)
        q = self.space.embed(rng.uniform(self.lower, self.upper, size=(n_q, self.dof)))
        exact = ExactChecker(s)
        if self.family == "self":
            got, want = checker.collide_self(q), exact.collide_self(q)
        else:
            G = s.sample_obstacles(n_obs, rng, self.obstacle_ranges)
            got, want = checker.collide_obstacles(q, G), exact.collide_obstacles(q, G)
        got, want = np.asarray(got, dtype=bool), np.asarray(want, dtype=bool)
        bad = int(np.count_nonzero(got != want))
        if got.shape != want.shape or bad:
            raise RuntimeError(
                f"system {self.system_id}, family {self.family}: the compiled checker disagrees "
                f"with python-fcl on {bad} of {want.size} seeded verdicts ({int(got.sum())} "
                f"against {int(want.sum())} in collision); its compiled code is not that of its "
                f"sources (a corrupt numba cache? delete the package's __pycache__/*.nbi and "
                f"*.nbc files and run again)")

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
            return self.checker.collide_self(self.space.embed(q))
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
