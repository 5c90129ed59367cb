"""The batched collision checker: numpy, built from the same URDF primitives as the exact one.

It answers the questions of :class:`nscdf.collision.ExactChecker` for a whole batch of
configurations against all obstacles at once, with no per-configuration Python loop:
forward kinematics for the batch, then for every moving link a bounding-sphere cull of the
(configuration, obstacle) pairs, then closed-form primitive tests
(:mod:`nscdf.collision.primitives`) on the surviving pairs only. The tests are exact for the
primitive pairs that occur (sphere, box, vertical cylinder), so verdicts equal FCL's except
within floating-point tolerance of contact.

Example:
    >>> import numpy as np
    >>> from nscdf import World, systems
    >>> from nscdf.collision import BatchedChecker
    >>> s = systems.get("sc3"); chk = BatchedChecker(s)
    >>> q = s.sample_uniform(1000, np.random.default_rng(0))
    >>> G = s.sample_obstacles(50, np.random.default_rng(1))
    >>> chk.collide_obstacles(q, G).shape
    (1000, 50)
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from nscdf.collision import primitives as P
from nscdf.systems.registry import System
from nscdf.world import World

__all__ = ["BatchedChecker"]

_ORDER = {"sphere": 0, "cylinder": 1, "box": 2}
_CHUNK = 1 << 21  # (configuration x obstacle) pairs per chunk


def _size_param(kind: str, size) -> np.ndarray:
    if kind == "sphere":
        return np.array(size[0], dtype=float)
    if kind == "cylinder":
        return np.array([size[0], size[1] / 2.0])
    return np.asarray(size, dtype=float) / 2.0


def pair_sep(ka: str, ca, Ra, sa, kb: str, cb, Rb, sb) -> np.ndarray:
    """Separation of two primitives of kinds ``ka``, ``kb`` (broadcast over batch axes).

    ``s`` is the size parameter: sphere radius, cylinder (radius, half length) with a
    trailing axis of 2, box half extents with a trailing axis of 3.
    """
    if _ORDER[ka] > _ORDER[kb]:
        ka, ca, Ra, sa, kb, cb, Rb, sb = kb, cb, Rb, sb, ka, ca, Ra, sa
    if ka == "sphere":
        if kb == "sphere":
            return P.sep_sphere_sphere(ca, sa, cb, sb)
        if kb == "cylinder":
            P.check_vertical(Rb, "sphere-cylinder")
            return P.sep_sphere_vcyl(ca, sa, cb, sb[..., 0], sb[..., 1])
        return P.sep_sphere_box(ca, sa, cb, Rb, sb)
    if ka == "cylinder":
        P.check_vertical(Ra, f"cylinder-{kb}")
        P.check_vertical(Rb, f"cylinder-{kb}")
        if kb == "cylinder":
            return P.sep_vcyl_vcyl(ca, sa[..., 0], sa[..., 1], cb, sb[..., 0], sb[..., 1])
        return P.sep_vcyl_zbox(ca, sa[..., 0], sa[..., 1], cb, Rb, sb)
    return P.sep_box_box(ca, Ra, sa, cb, Rb, sb)


@dataclass
class _Link:
    index: int  # link index in the model
    prims: list[int]  # primitive indices
    centre: np.ndarray  # bounding sphere centre, link frame (3,)
    radius: float


class BatchedChecker:
    """Vectorised checker of one system (same geometry, same verdicts as the exact one).

    Methods take ``q`` of shape (B, D) in planned coordinates, validated like the exact
    checker's. The ``*_separation`` methods return the signed separation in metres
    (exact distance when apart, penetration measure <= 0 when touching).
    """

    def __init__(self, system: System) -> None:
        self.system = system
        m = system.model
        self.model = m
        self.kinds = [p.kind for p in m.primitives]
        self.sizes = [_size_param(p.kind, p.size) for p in m.primitives]
        by_link: dict[str, list[int]] = {}
        for i, p in enumerate(m.primitives):
            by_link.setdefault(p.link, []).append(i)
        self._links: dict[str, _Link] = {}
        for name, idx in by_link.items():
            centres = np.stack([m.primitives[i].origin[:3, 3] for i in idx])
            c = (centres.min(0) + centres.max(0)) / 2
            r = max(np.linalg.norm(m.primitives[i].origin[:3, 3] - c) + m.primitives[i].bounding_radius for i in idx)
            self._links[name] = _Link(m.link_index[name], idx, c, float(r))
        self._fixed = self._fixed_links()
        if system.family == "offset":
            self._robot = [ln for ln in m.groups["robot_a"] if ln in self._links]
            self._other = [ln for ln in m.groups["robot_b"] if ln in self._links]
        else:
            self._robot = [ln for ln in m.collision_links()]
            self._other = []
        self._self_pairs = m.self_collision_pairs()

    def _fixed_links(self) -> set[str]:
        """Links rigidly attached to the root (their pose never depends on q)."""
        fixed = {self.model.root}
        changed = True
        while changed:
            changed = False
            for j in self.model.joints:
                if j.type == "fixed" and j.parent in fixed and j.child not in fixed:
                    fixed.add(j.child)
                    changed = True
        return fixed

    # ------------------------------------------------------------- geometry
    def _poses(self, q: np.ndarray, offset: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
        T = self.model.link_transforms(self.system.to_urdf(q, offset))
        return T, self.model.primitive_poses(T)

    def _obstacle_prims(self, G: np.ndarray) -> tuple[str, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """kind, centres (N,3), rotations (N,3,3), size params, bounding radii (N,)."""
        N = len(G)
        eye = np.broadcast_to(np.eye(3), (N, 3, 3))
        if self.system.family == "sphere":
            return "sphere", G[:, :3], eye, G[:, 3], G[:, 3]
        if self.system.family == "box":
            h = G[:, 3:6] / 2
            return "box", G[:, :3], eye, h, np.linalg.norm(h, axis=1)
        raise ValueError(f"family {self.system.family!r} has no obstacle primitives")

    def _check_G(self, G) -> np.ndarray:
        G = np.asarray(G, dtype=float)
        if G.ndim == 1:
            G = G[None]
        if G.ndim != 2 or G.shape[1] != self.system.geom_dim:
            raise ValueError(
                f"obstacle vectors for family {self.system.family!r} must have shape "
                f"(N, {self.system.geom_dim}), got {np.shape(G)}"
            )
        if not np.all(np.isfinite(G)):
            raise ValueError("obstacle vectors contain non-finite values")
        return G

    # ---------------------------------------------------------------- queries
    def collide_fixed(self, G) -> np.ndarray:
        """(N, G) -> (N,): obstacles touching the robot's fixed links (collide at every q)."""
        G = self._check_G(G)
        if self.system.family == "offset":
            return np.zeros(len(G), dtype=bool)
        kind, oc, oR, osz, _ = self._obstacle_prims(G)
        T0 = self.model.link_transforms(np.zeros((1, len(self.model.movable_joints))))[0]
        hit = np.zeros(len(G), dtype=bool)
        for name in self._robot:
            if name not in self._fixed:
                continue
            for i in self._links[name].prims:
                Pw = T0[self.model.link_index[name]] @ self.model.primitives[i].origin
                s = pair_sep(self.kinds[i], Pw[:3, 3], Pw[:3, :3], self.sizes[i], kind, oc, oR, osz)
                hit |= s <= 0
        return hit

    def obstacle_separation(self, q, G, cull: bool = True) -> np.ndarray:
        """(B, D) x (N, G) -> (B, N) separation (m) of the robot from each obstacle.

        With ``cull`` (default), pairs whose bounding spheres are apart get ``+inf``
        (they are certainly separated); the verdict ``sep <= 0`` is unaffected.
        """
        q = self.system.check_q(q)
        G = self._check_G(G)
        B, N = len(q), len(G)
        out = np.empty((B, N))
        step = max(1, _CHUNK // max(N, 1))
        for s in range(0, B, step):
            out[s : s + step] = self._obstacle_chunk(q[s : s + step], G, cull)
        return out

    def _obstacle_chunk(self, q: np.ndarray, G: np.ndarray, cull: bool) -> np.ndarray:
        B, N = len(q), len(G)
        sep = np.full((B, N), np.inf)
        if self.system.family == "offset":
            return self._robot_pair_chunk(q, G[:, 0], sep, cull)
        kind, oc, oR, osz, orad = self._obstacle_prims(G)
        T, Pw = self._poses(q)
        fixed_sep = None
        for name in self._robot:
            L = self._links[name]
            if name in self._fixed:
                if fixed_sep is None:
                    fixed_sep = np.full(N, np.inf)
                for i in L.prims:
                    Pf = Pw[0, i]
                    fixed_sep = np.minimum(
                        fixed_sep, pair_sep(self.kinds[i], Pf[:3, 3], Pf[:3, :3], self.sizes[i], kind, oc, oR, osz)
                    )
                continue
            cw = T[:, L.index, :3, :3] @ L.centre + T[:, L.index, :3, 3]  # (B, 3)
            if cull:
                d2 = (cw * cw).sum(1)[:, None] + (oc * oc).sum(1)[None] - 2.0 * cw @ oc.T
                bi, ni = np.nonzero(d2 <= (L.radius + orad[None]) ** 2 + 1e-9)
            else:
                bi, ni = (a.ravel() for a in np.meshgrid(np.arange(B), np.arange(N), indexing="ij"))
            if len(bi) == 0:
                continue
            cur = sep[bi, ni]
            for i in L.prims:
                s = pair_sep(
                    self.kinds[i], Pw[bi, i, :3, 3], Pw[bi, i, :3, :3], self.sizes[i],
                    kind, oc[ni], oR[ni], osz[ni],
                )
                cur = np.minimum(cur, s)
            sep[bi, ni] = cur
        if fixed_sep is not None:
            sep = np.minimum(sep, fixed_sep[None])
        return sep

    def _robot_pair_chunk(self, q: np.ndarray, p: np.ndarray, sep: np.ndarray, cull: bool) -> np.ndarray:
        """System mr: robot a against robot b shifted by each offset p (N,)."""
        B, N = sep.shape
        T, Pw = self._poses(q, 0.0)
        shift = np.zeros((N, 3))
        shift[:, 0] = p
        for na in self._robot:
            La = self._links[na]
            ca = T[:, La.index, :3, :3] @ La.centre + T[:, La.index, :3, 3]
            for nb in self._other:
                Lb = self._links[nb]
                cb = T[:, Lb.index, :3, :3] @ Lb.centre + T[:, Lb.index, :3, 3]
                d = ca - cb
                if cull:
                    d2 = (d[:, :1] - p[None]) ** 2 + (d[:, 1:] ** 2).sum(1)[:, None]
                    bi, ni = np.nonzero(d2 <= (La.radius + Lb.radius) ** 2 + 1e-9)
                else:
                    bi, ni = (a.ravel() for a in np.meshgrid(np.arange(B), np.arange(N), indexing="ij"))
                if len(bi) == 0:
                    continue
                cur = sep[bi, ni]
                for i in La.prims:
                    for j in Lb.prims:
                        s = pair_sep(
                            self.kinds[i], Pw[bi, i, :3, 3], Pw[bi, i, :3, :3], self.sizes[i],
                            self.kinds[j], Pw[bi, j, :3, 3] + shift[ni], Pw[bi, j, :3, :3], self.sizes[j],
                        )
                        cur = np.minimum(cur, s)
                sep[bi, ni] = cur
        return sep

    def self_separation(self, q) -> np.ndarray:
        """(B, D) -> (B,) smallest separation (m) over the SRDF self-collision pairs;
        ``-inf`` where the configuration is kinematically infeasible."""
        q = self.system.check_q(q)
        _, Pw = self._poses(q, 0.0)
        sep = np.full(len(q), np.inf)
        for a, b in self._self_pairs:
            for i in self._links[a].prims:
                for j in self._links[b].prims:
                    s = pair_sep(
                        self.kinds[i], Pw[:, i, :3, 3], Pw[:, i, :3, :3], self.sizes[i],
                        self.kinds[j], Pw[:, j, :3, 3], Pw[:, j, :3, :3], self.sizes[j],
                    )
                    sep = np.minimum(sep, s)
        return np.where(self.system.feasible(q), sep, -np.inf)

    def collide_self(self, q) -> np.ndarray:
        """(B, D) -> (B,) self-collision or kinematic infeasibility."""
        return self.self_separation(q) <= 0

    def collide_obstacles(self, q, G) -> np.ndarray:
        """(B, D) x (N, G) -> (B, N) verdicts, one obstacle at a time (no self-collision)."""
        return self.obstacle_separation(q, G) <= 0

    def in_collision(self, q, world: World) -> np.ndarray:
        """(B, D) -> (B,): obstacle hit, self-collision or kinematic infeasibility."""
        self.system.check_world(world)
        hit = self.collide_self(q)
        G = world.geometry(self.system.family)
        if len(G):
            hit |= self.collide_obstacles(q, G).any(axis=1)
        return hit
