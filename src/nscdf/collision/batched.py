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

import os
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np

from nscdf.collision import primitives as P
from nscdf.systems.registry import System
from nscdf.world import World

__all__ = ["BatchedChecker"]

_ORDER = {"sphere": 0, "cylinder": 1, "box": 2}
_CHUNK = 1 << 16  # (configuration x obstacle) pairs per chunk: small enough to stay in cache
_POOLS: dict[int, ThreadPoolExecutor] = {}


def _pool(n: int) -> ThreadPoolExecutor:
    """A shared thread pool (numpy releases the GIL inside its kernels)."""
    if n not in _POOLS:
        _POOLS[n] = ThreadPoolExecutor(max_workers=n, thread_name_prefix="nscdf-check")
    return _POOLS[n]


def check_obstacle_vectors(system: System, G) -> np.ndarray:
    """Obstacle vectors of ``system``'s family as a float (N, G) array ((G,) is one
    obstacle); ``ValueError`` for a wrong shape or non-finite entries."""
    G = np.asarray(G, dtype=float)
    if G.ndim == 1:
        G = G[None]
    if G.ndim != 2 or G.shape[1] != system.geom_dim:
        raise ValueError(
            f"obstacle vectors for family {system.family!r} must have shape "
            f"(N, {system.geom_dim}), got {np.shape(G)}"
        )
    if not np.all(np.isfinite(G)):
        raise ValueError("obstacle vectors contain non-finite values")
    return G


def _size_param(kind: str, size) -> np.ndarray:
    if kind == "sphere":
        return np.array(size[0], dtype=float)
    if kind == "cylinder":
        return np.array([size[0], size[1] / 2.0])
    return np.asarray(size, dtype=float) / 2.0


def pair_sep(ka: str, ca, Ra, sa, kb: str, cb, Rb, sb) -> np.ndarray:
    """Separation of two primitives of kinds ``ka``, ``kb`` (broadcast over batch axes).

    ``c`` are centres; ``R`` are zero-argument callables returning the rotations (only
    boxes need them, so the gather is skipped otherwise); ``s`` is the size parameter:
    sphere radius, cylinder (radius, half length) with a trailing axis of 2, box half
    extents with a trailing axis of 3. Cylinders must be vertical (the caller checks it
    once per batch with :func:`primitives.check_vertical`).
    """
    if _ORDER[ka] > _ORDER[kb]:
        ka, ca, Ra, sa, kb, cb, Rb, sb = kb, cb, Rb, sb, ka, ca, Ra, sa
    if ka == "sphere":
        if kb == "sphere":
            return P.sep_sphere_sphere(ca, sa, cb, sb)
        if kb == "cylinder":
            return P.sep_sphere_vcyl(ca, sa, cb, sb[..., 0], sb[..., 1])
        return P.sep_sphere_box(ca, sa, cb, Rb(), sb)
    if ka == "cylinder":
        if kb == "cylinder":
            return P.sep_vcyl_vcyl(ca, sa[..., 0], sa[..., 1], cb, sb[..., 0], sb[..., 1])
        return P.sep_vcyl_zbox(ca, sa[..., 0], sa[..., 1], cb, Rb(), sb)
    return P.sep_box_box(ca, Ra(), sa, cb, Rb(), sb)


@dataclass
class _Link:
    index: int  # link index in the model
    prims: list[int]  # primitive indices
    centre: np.ndarray  # bounding sphere centre, link frame (3,)
    radius: float


class _Poses:
    """World poses of one batch: link frames from forward kinematics, primitive centres
    and rotations computed lazily (rotations only for the primitives that need them)."""

    def __init__(self, chk: BatchedChecker, q: np.ndarray, offset: float) -> None:
        self.chk = chk
        self.R, self.t = chk.model.link_frames(chk.system.to_urdf(q, offset))
        self._c: dict[int, np.ndarray] = {}
        self._Rp: dict[int, np.ndarray] = {}
        self._col: dict[tuple, np.ndarray] = {}

    def link_point(self, L: _Link) -> np.ndarray:
        key = ("p", L.index)
        if key not in self._col:
            self._col[key] = self.R[L.index] @ L.centre + self.t[L.index]
        return self._col[key]

    def link_z_range(self, L: _Link) -> tuple[np.ndarray, np.ndarray]:
        """(B,), (B,) lowest and highest world z of a link's primitives."""
        lo, hi = None, None
        for i in L.prims:
            c = self.centre(i)[:, 2]
            kind, size = self.chk.kinds[i], self.chk.sizes[i]
            if kind == "sphere":
                e = size
            elif kind == "cylinder":
                e = size[1]  # vertical cylinder: half length
            else:
                e = np.abs(self.rot(i)[:, 2, :]) @ size
            lo = c - e if lo is None else np.minimum(lo, c - e)
            hi = c + e if hi is None else np.maximum(hi, c + e)
        return lo, hi

    def centre(self, i: int) -> np.ndarray:
        if i not in self._c:
            o = self.chk.model.primitives[i].origin
            k = self.chk.prim_link[i]
            self._c[i] = self.R[k] @ o[:3, 3] + self.t[k] if np.any(o[:3, 3]) else self.t[k]
            if self.chk.kinds[i] == "cylinder":
                P.check_vertical(self.rot(i), f"cylinder {self.chk.model.primitives[i].name!r}")
        return self._c[i]

    def rot(self, i: int) -> np.ndarray:
        if i not in self._Rp:
            o = self.chk.model.primitives[i].origin[:3, :3]
            Rk = self.R[self.chk.prim_link[i]]
            self._Rp[i] = Rk if np.array_equal(o, np.eye(3)) else Rk @ o
        return self._Rp[i]

    def centre_col(self, i: int, a: int) -> np.ndarray:
        """Contiguous (B,) column a of primitive i's centre."""
        key = ("c", i, a)
        if key not in self._col:
            self._col[key] = np.ascontiguousarray(self.centre(i)[:, a])
        return self._col[key]

    def rot_col(self, i: int, a: int, b: int) -> np.ndarray:
        """Contiguous (B,) entry (a, b) of primitive i's rotation."""
        key = ("R", i, a, b)
        if key not in self._col:
            self._col[key] = np.ascontiguousarray(self.rot(i)[:, a, b])
        return self._col[key]

    def link_col(self, k: int, what: str, a: int, b: int = 0) -> np.ndarray:
        key = ("L", k, what, a, b)
        if key not in self._col:
            src = self.t[k][:, a] if what == "t" else self.R[k][:, a, b]
            self._col[key] = np.ascontiguousarray(src)
        return self._col[key]


class BatchedChecker:
    """Vectorised checker of one system (same geometry, same verdicts as the exact one).

    Methods take ``q`` of shape (B, D) in planned coordinates, validated like the exact
    checker's. Large batches are split into cache-sized chunks run on ``n_threads``
    threads (default: all cores). The ``*_separation`` methods return the signed separation in metres
    (exact distance when apart, penetration measure <= 0 when touching).
    """

    def __init__(self, system: System, n_threads: int | None = None) -> None:
        self.system = system
        self.n_threads = n_threads or min(os.cpu_count() or 1, 8)
        m = system.model
        self.model = m
        self.kinds = [p.kind for p in m.primitives]
        self.sizes = [_size_param(p.kind, p.size) for p in m.primitives]
        self.prim_link = [m.link_index[p.link] for p in m.primitives]
        self.bound = np.array([p.bounding_radius for p in m.primitives])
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
    def _poses(self, q: np.ndarray, offset: float = 0.0) -> _Poses:
        return _Poses(self, q, offset)

    def _obstacle_prims(self, G: np.ndarray):
        """kind, centres (N,3), rotation getter, size params, bounding radii (N,)."""
        N = len(G)
        if self.system.family == "sphere":
            return "sphere", G[:, :3], None, G[:, 3], G[:, 3]
        if self.system.family == "box":
            h = G[:, 3:6] / 2
            eye = np.broadcast_to(np.eye(3), (N, 3, 3))
            return "box", G[:, :3], eye, h, np.linalg.norm(h, axis=1)
        raise ValueError(f"family {self.system.family!r} has no obstacle primitives")

    def _check_G(self, G) -> np.ndarray:
        return check_obstacle_vectors(self.system, G)

    # ---------------------------------------------------------------- queries
    def collide_fixed(self, G) -> np.ndarray:
        """(N, G) -> (N,): obstacles touching the robot's fixed links (collide at every q)."""
        G = self._check_G(G)
        if self.system.family == "offset":
            return np.zeros(len(G), dtype=bool)
        return self._fixed_sep(G) <= 0

    def _fixed_sep(self, G: np.ndarray) -> np.ndarray:
        kind, oc, oR, osz, _ = self._obstacle_prims(G)
        T0 = self.model.link_transforms(np.zeros((1, len(self.model.movable_joints))))[0]
        sep = np.full(len(G), np.inf)
        for name in self._robot:
            if name not in self._fixed:
                continue
            for i in self._links[name].prims:
                Pw = T0[self.model.link_index[name]] @ self.model.primitives[i].origin
                s = pair_sep(
                    self.kinds[i], Pw[:3, 3], lambda: Pw[:3, :3], self.sizes[i], kind, oc, lambda: oR, osz
                )
                sep = np.minimum(sep, s)
        return sep

    def obstacle_separation(self, q, G, cull: bool = True) -> np.ndarray:
        """(B, D) x (N, G) -> (B, N) separation (m) of the robot from each obstacle.

        With ``cull`` (default), links whose bounding sphere misses the obstacle are not
        evaluated: the verdict ``sep <= 0`` and every non-positive value are exact, while a
        positive value is only an upper bound of the separation (``+inf`` if no link was
        near). ``cull=False`` evaluates every primitive pair (exact distance for sphere and
        vertical-cylinder pairs, SAT lower bound for box-box pairs).
        """
        q = self.system.check_q(q)
        G = self._check_G(G)
        B, N = len(q), len(G)
        out = np.empty((B, N))
        fixed = None if self.system.family == "offset" else self._fixed_sep(G)
        step = max(1, _CHUNK // max(N, 1))
        starts = range(0, B, step)

        def run(s: int) -> None:
            out[s : s + step] = self._obstacle_chunk(q[s : s + step], G, cull, fixed)

        if len(starts) > 1 and self.n_threads > 1:
            list(_pool(self.n_threads).map(run, starts))
        else:
            for s in starts:
                run(s)
        return out

    def _pairs(self, d2: np.ndarray | None, bound, B: int, N: int):
        if d2 is None:
            return (a.ravel() for a in np.meshgrid(np.arange(B), np.arange(N), indexing="ij"))
        return np.nonzero(d2 <= bound)

    def _link_pairs(self, ps: _Poses, oc, oc2, orad, B: int, N: int, cull: bool):
        """Yield ``(link, flat pair indices)`` for every moving robot link: the
        (configuration, obstacle) pairs whose bounding spheres meet (all without ``cull``)."""
        for name in self._robot:
            if name in self._fixed:
                continue
            L = self._links[name]
            if cull:
                # |c - p|^2 <= (rho + r)^2  <=>  c.p + ((rho + r)^2 - |p|^2) / 2 >= |c|^2 / 2
                cw = ps.link_point(L)
                k = 0.5 * ((L.radius + orad) ** 2 + 1e-9 - oc2)
                M = np.concatenate([cw, np.ones((B, 1))], axis=1) @ np.concatenate([oc, k[:, None]], axis=1).T
                flat = np.flatnonzero(M >= 0.5 * (cw * cw).sum(1)[:, None])
            else:
                flat = np.arange(B * N)
            if len(flat):
                yield L, flat

    def _sphere_chunk(self, q, G, cull: bool, fixed_sep) -> np.ndarray:
        """Sphere obstacles: each surviving sphere centre is moved into the link frame once,
        where the link's primitives are constant, so a primitive test needs no gather."""
        B, N = len(q), len(G)
        sep = np.full((B, N), np.inf)
        ps = self._poses(q)
        oc, orad = G[:, :3], G[:, 3]
        ox, oy, oz = (np.ascontiguousarray(oc[:, j]) for j in range(3))
        oc2 = (oc * oc).sum(1)
        for L, flat in self._link_pairs(ps, oc, oc2, orad, B, N, cull):
            bi = flat // N
            ni = flat - bi * N
            # sphere centres in the link frame, l = R^T (p - t), on contiguous 1-D columns
            dx = np.take(ox, ni) - np.take(ps.link_col(L.index, "t", 0), bi)
            dy = np.take(oy, ni) - np.take(ps.link_col(L.index, "t", 1), bi)
            dz = np.take(oz, ni) - np.take(ps.link_col(L.index, "t", 2), bi)
            Rc = [[np.take(ps.link_col(L.index, "R", a, b), bi) for b in range(3)] for a in range(3)]
            lx = Rc[0][0] * dx + Rc[1][0] * dy + Rc[2][0] * dz
            ly = Rc[0][1] * dx + Rc[1][1] * dy + Rc[2][1] * dz
            lz = Rc[0][2] * dx + Rc[1][2] * dy + Rc[2][2] * dz
            r = np.take(orad, ni)
            cur = np.full(len(flat), np.inf)
            for i in L.prims:
                pr = self.model.primitives[i]
                c, A = pr.origin[:3, 3], pr.origin[:3, :3]
                vx, vy, vz = lx - c[0], ly - c[1], lz - c[2]
                if pr.kind == "sphere":
                    si = np.sqrt(vx * vx + vy * vy + vz * vz) - pr.size[0]
                elif pr.kind == "cylinder":
                    along = vx * A[0, 2] + vy * A[1, 2] + vz * A[2, 2]
                    radial = np.sqrt(np.maximum(vx * vx + vy * vy + vz * vz - along * along, 0.0))
                    si = P.combine(radial - pr.size[0], np.abs(along) - pr.size[1] / 2)
                else:
                    out2, umax = 0.0, None
                    for j in range(3):
                        u = np.abs(vx * A[0, j] + vy * A[1, j] + vz * A[2, j]) - pr.size[j] / 2
                        out2 = out2 + np.maximum(u, 0.0) ** 2
                        umax = u if umax is None else np.maximum(umax, u)
                    si = np.sqrt(out2) + np.minimum(umax, 0.0)
                np.minimum(cur, si - r, out=cur)
            sflat = sep.reshape(-1)
            sflat[flat] = np.minimum(sflat[flat], cur)
        return np.minimum(sep, fixed_sep[None])

    def _box_chunk(self, q, G, cull: bool, fixed_sep) -> np.ndarray:
        """Axis-aligned box obstacles against sphere and box primitives, on 1-D columns."""
        B, N = len(q), len(G)
        if any(self.kinds[i] == "cylinder" for n in self._robot if n not in self._fixed for i in self._links[n].prims):
            return self._generic_chunk(q, G, cull, fixed_sep)
        sep = np.full((B, N), np.inf)
        ps = self._poses(q)
        oc, h = G[:, :3], G[:, 3:6] / 2
        orad = np.linalg.norm(h, axis=1)
        ocol = [np.ascontiguousarray(oc[:, j]) for j in range(3)]
        hcol = [np.ascontiguousarray(h[:, j]) for j in range(3)]
        oc2 = (oc * oc).sum(1)
        for L, flat in self._link_pairs(ps, oc, oc2, orad, B, N, cull):
            bi = flat // N
            ni = flat - bi * N
            b = [np.take(col, ni) for col in ocol]
            hb = [np.take(col, ni) for col in hcol]
            cur = np.full(len(flat), np.inf)
            for i in L.prims:
                c = [np.take(ps.centre_col(i, a), bi) for a in range(3)]
                if self.kinds[i] == "sphere":
                    out2, umax = 0.0, None
                    for a in range(3):
                        u = np.abs(c[a] - b[a]) - hb[a]
                        out2 = out2 + np.maximum(u, 0.0) ** 2
                        umax = u if umax is None else np.maximum(umax, u)
                    si = np.sqrt(out2) + np.minimum(umax, 0.0) - self.sizes[i]
                    np.minimum(cur, si, out=cur)
                    continue
                # box primitive: bounding-sphere cull first, SAT on the near pairs only
                near = (c[0] - b[0]) ** 2 + (c[1] - b[1]) ** 2 + (c[2] - b[2]) ** 2 <= (
                    self.bound[i] + np.take(orad, ni)
                ) ** 2 + 1e-9
                k = np.flatnonzero(near) if cull else np.arange(len(flat))
                if len(k) == 0:
                    continue
                bk = bi[k]
                R = [[np.take(ps.rot_col(i, a, j), bk) for j in range(3)] for a in range(3)]
                si = P.sep_obb_aabb([x[k] for x in c], R, self.sizes[i], [x[k] for x in b], [x[k] for x in hb])
                cur[k] = np.minimum(cur[k], si)
            sflat = sep.reshape(-1)
            sflat[flat] = np.minimum(sflat[flat], cur)
        return np.minimum(sep, fixed_sep[None])

    def _obstacle_chunk(self, q, G, cull: bool, fixed_sep) -> np.ndarray:
        if self.system.family == "sphere":
            return self._sphere_chunk(q, G, cull, fixed_sep)
        if self.system.family == "box":
            return self._box_chunk(q, G, cull, fixed_sep)
        return self._generic_chunk(q, G, cull, fixed_sep)

    def _generic_chunk(self, q, G, cull: bool, fixed_sep) -> np.ndarray:
        B, N = len(q), len(G)
        sep = np.full((B, N), np.inf)
        if self.system.family == "offset":
            return self._robot_pair_chunk(q, G[:, 0], sep, cull)
        kind, oc, oR, osz, orad = self._obstacle_prims(G)
        ps = self._poses(q)
        oc2 = (oc * oc).sum(1)
        for name in self._robot:
            if name in self._fixed:
                continue
            L = self._links[name]
            cw = ps.link_point(L)
            if cull:
                # |c - p|^2 <= (rho + r)^2  <=>  c.p + ((rho + r)^2 - |p|^2) / 2 >= |c|^2 / 2
                k = 0.5 * ((L.radius + orad) ** 2 + 1e-9 - oc2)
                M = np.concatenate([cw, np.ones((B, 1))], axis=1) @ np.concatenate([oc, k[:, None]], axis=1).T
                bi, ni = np.nonzero(M >= 0.5 * (cw * cw).sum(1)[:, None])
            else:
                bi, ni = self._pairs(None, None, B, N)
            if len(bi) == 0:
                continue
            cur = sep[bi, ni]
            oci, oszi, oradi = oc[ni], osz[ni], orad[ni]
            for i in L.prims:
                ci = ps.centre(i)[bi]
                if cull and (kind == "box" or self.kinds[i] == "box"):
                    # box tests cost ~15x a bound test: cull per primitive first
                    d = ci - oci
                    k = np.nonzero((d * d).sum(1) <= (self.bound[i] + oradi) ** 2 + 1e-9)[0]
                    if len(k) == 0:
                        continue
                    bk, nk = bi[k], ni[k]
                    s = pair_sep(
                        self.kinds[i], ci[k], lambda i=i, bk=bk: ps.rot(i)[bk], self.sizes[i],
                        kind, oci[k], lambda nk=nk: oR[nk], oszi[k],
                    )
                    cur[k] = np.minimum(cur[k], s)
                else:
                    s = pair_sep(
                        self.kinds[i], ci, lambda i=i: ps.rot(i)[bi], self.sizes[i],
                        kind, oci, lambda: oR[ni], oszi,
                    )
                    np.minimum(cur, s, out=cur)
            sep[bi, ni] = cur
        return np.minimum(sep, fixed_sep[None])

    def _robot_pair_chunk(self, q: np.ndarray, p: np.ndarray, sep: np.ndarray, cull: bool) -> np.ndarray:
        """System mr: robot a against robot b shifted by each offset p (N,)."""
        B, N = sep.shape
        ps = self._poses(q, 0.0)
        shift = np.zeros((N, 3))
        shift[:, 0] = p
        zr = {n: ps.link_z_range(self._links[n]) for n in self._robot + self._other}
        for na in self._robot:
            La = self._links[na]
            ca = ps.link_point(La)
            for nb in self._other:
                Lb = self._links[nb]
                if cull:
                    # the offset only shifts x: links whose height ranges are apart never meet
                    rows = np.nonzero((zr[na][0] <= zr[nb][1] + 1e-9) & (zr[nb][0] <= zr[na][1] + 1e-9))[0]
                    if len(rows) == 0:
                        continue
                    d = ca[rows] - ps.link_point(Lb)[rows]
                    d2 = (d[:, :1] - p[None]) ** 2 + (d[:, 1:] ** 2).sum(1)[:, None]
                    bi, ni = np.nonzero(d2 <= (La.radius + Lb.radius) ** 2 + 1e-9)
                    bi = rows[bi]
                else:
                    bi, ni = self._pairs(None, None, B, N)
                if len(bi) == 0:
                    continue
                cur = sep[bi, ni]
                sh = shift[ni]
                for i in La.prims:
                    ci = ps.centre(i)[bi]
                    for j in Lb.prims:
                        cj = ps.centre(j)[bi] + sh
                        # primitive-level cull inside the surviving link pairs
                        d = ci - cj
                        near = (d * d).sum(1) <= (self.bound[i] + self.bound[j]) ** 2 + 1e-9
                        k = np.nonzero(near)[0] if cull else np.arange(len(ci))
                        if len(k) == 0:
                            continue
                        bk = bi[k]
                        s = pair_sep(
                            self.kinds[i], ci[k], lambda i=i, bk=bk: ps.rot(i)[bk], self.sizes[i],
                            self.kinds[j], cj[k], lambda j=j, bk=bk: ps.rot(j)[bk], self.sizes[j],
                        )
                        cur[k] = np.minimum(cur[k], s)
                sep[bi, ni] = cur
        return sep

    def self_separation(self, q, cull: bool = True) -> np.ndarray:
        """(B, D) -> (B,) smallest separation (m) over the SRDF self-collision pairs;
        ``-inf`` where the configuration is kinematically infeasible. With ``cull``, link
        pairs whose bounding spheres are apart are skipped (same semantics as
        :meth:`obstacle_separation`: verdicts and non-positive values exact)."""
        q = self.system.check_q(q)
        step = 8192
        if len(q) > step:
            out = np.empty(len(q))

            def run(s: int) -> None:
                out[s : s + step] = self._self_chunk(q[s : s + step], cull)

            starts = range(0, len(q), step)
            if self.n_threads > 1:
                list(_pool(self.n_threads).map(run, starts))
            else:
                for s in starts:
                    run(s)
            return out
        return self._self_chunk(q, cull)

    def _self_chunk(self, q: np.ndarray, cull: bool) -> np.ndarray:
        B = len(q)
        ps = self._poses(q, 0.0)
        sep = np.full(B, np.inf)
        for a, b in self._self_pairs:
            La, Lb = self._links[a], self._links[b]
            if cull:
                d = ps.link_point(La) - ps.link_point(Lb)
                rows = np.flatnonzero((d * d).sum(1) <= (La.radius + Lb.radius) ** 2 + 1e-9)
                if len(rows) == 0:
                    continue
            else:
                rows = np.arange(B)
            cur = sep[rows]
            for i in La.prims:
                for j in Lb.prims:
                    if self.kinds[i] == "box" and self.kinds[j] == "box":
                        s = self._box_box_rows(ps, i, j, rows)
                    else:
                        s = pair_sep(
                            self.kinds[i], np.take(ps.centre(i), rows, axis=0), lambda i=i: np.take(ps.rot(i), rows, axis=0), self.sizes[i],
                            self.kinds[j], np.take(ps.centre(j), rows, axis=0), lambda j=j: np.take(ps.rot(j), rows, axis=0), self.sizes[j],
                        )
                    np.minimum(cur, s, out=cur)
            sep[rows] = cur
        return np.where(self.system.feasible(q), sep, -np.inf)

    def _box_box_rows(self, ps: _Poses, i: int, j: int, rows: np.ndarray) -> np.ndarray:
        """OBB-OBB SAT on 1-D columns: box j expressed in box i's frame, then the
        axis-aligned-vs-oriented test of :func:`primitives.sep_obb_aabb`."""
        r1 = [[np.take(ps.rot_col(i, a, b), rows) for b in range(3)] for a in range(3)]
        r2 = [[np.take(ps.rot_col(j, a, b), rows) for b in range(3)] for a in range(3)]
        dc = [np.take(ps.centre_col(j, a), rows) - np.take(ps.centre_col(i, a), rows) for a in range(3)]
        t = [r1[0][k] * dc[0] + r1[1][k] * dc[1] + r1[2][k] * dc[2] for k in range(3)]  # R1^T d
        C = [[r1[0][k] * r2[0][m] + r1[1][k] * r2[1][m] + r1[2][k] * r2[2][m] for m in range(3)] for k in range(3)]
        zero = np.zeros(len(rows))
        h1 = self.sizes[i]
        return P.sep_obb_aabb(t, C, self.sizes[j], [zero, zero, zero], [np.full(len(rows), h1[a]) for a in range(3)])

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
