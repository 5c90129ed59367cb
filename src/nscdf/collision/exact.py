"""The exact collision checker: python-fcl on the URDF's collision primitives and the SRDF.

This is the reference ("conventional collision detector" of the paper). Link poses come
from the system's batched forward kinematics; every primitive of the URDF becomes one FCL
object (box, cylinder, sphere), obstacles become FCL spheres / boxes, or, for system mr,
the primitives of robot b at the world's offset. Self-collision checks the link pairs of
:meth:`RobotModel.self_collision_pairs`; configurations that are kinematically infeasible
(wd: A5 outside its limits) count as self-collision.

Every verdict is FCL's narrow phase on a primitive pair. What makes it fast:

- one forward-kinematics call per batch (numpy), primitive poses as FCL quaternions
  (:func:`rotation_to_quaternion`, batched Shepperd) and translations, set with
  ``setQuatRotation`` / ``setTranslation`` and only for objects that are actually tested;
- a broad phase on bounding spheres, batched in numpy: a pair whose bounding spheres are
  apart (by more than :data:`BROADPHASE_MARGIN`) cannot touch, so FCL is not asked; a
  configuration with no pair left is free without any per-configuration Python work.
  The pair sets are the same as always (SRDF pairs, robot x obstacles, robot a x robot b);
  the broad phase only skips pairs that FCL would call free;
- FCL obstacle objects cached per obstacle geometry (and validated worlds per world);
- ``in_collision`` stops at the first colliding pair of a configuration.

FCL's own broad phase (``DynamicAABBTreeCollisionManager``) was measured and not used: its
Python callback costs about 0.6 us per candidate pair plus about 1 us per ``update()``
per configuration, more than the whole numpy broad phase per configuration in a batch.

Example:
    >>> from nscdf import World, systems
    >>> from nscdf.collision import ExactChecker
    >>> s = systems.get("sc3")
    >>> chk = ExactChecker(s)
    >>> w = World("sc3", [{"family": "sphere", "g": [0.35, 0.0, 0.4, 0.05]}])
    >>> bool(chk.in_collision([[0.0, 0.0, 0.0]], w)[0])
    True
"""

from __future__ import annotations

import math

import fcl
import numpy as np

from nscdf.systems.registry import System
from nscdf.world import World

__all__ = ["BROADPHASE_MARGIN", "CONTACT_TOLERANCE", "ExactChecker", "rotation_to_quaternion"]

#: FCL's GJK solver for pairs without a closed-form test (cylinder-box, cylinder-cylinder)
GJK_SOLVER = fcl.GJKSolverType.GST_LIBCCD
#: FCL's GJK-based pairs may call a penetration shallower than this (m) "free"; closer to
#: contact than this the two checkers may disagree (measured: at most 6.5e-6 m, see tests)
CONTACT_TOLERANCE = 1e-5
#: bounding spheres closer than this (m) are handed to FCL; farther apart, the pair is free
BROADPHASE_MARGIN = 1e-6
#: up to this many configurations per call, poses are computed with plain floats (no numpy)
SMALL_BATCH = 16
_CACHE_SIZE = 4096  # cached obstacle objects / worlds (cleared when exceeded)


def rotation_to_quaternion(R) -> np.ndarray:
    """Rotation matrices (..., 3, 3) -> unit quaternions (..., 4) in FCL's order (w, x, y, z).

    Batched Shepperd method: per matrix, the largest of ``trace, R00, R11, R22`` picks the
    branch, so the square root never sees a small argument (rotations near 180 degrees use
    the x, y or z branch). The sign is fixed by the branch (not canonicalised).
    """
    R = np.asarray(R, dtype=float)
    r00, r11, r22 = R[..., 0, 0], R[..., 1, 1], R[..., 2, 2]
    d21, d02, d10 = (
        R[..., 2, 1] - R[..., 1, 2],
        R[..., 0, 2] - R[..., 2, 0],
        R[..., 1, 0] - R[..., 0, 1],
    )
    s01, s02, s12 = (
        R[..., 0, 1] + R[..., 1, 0],
        R[..., 0, 2] + R[..., 2, 0],
        R[..., 1, 2] + R[..., 2, 1],
    )
    tr = r00 + r11 + r22
    diag = np.stack([tr, r00, r11, r22], axis=-1)
    k = np.argmax(diag, axis=-1)
    # 4 * (the branch's largest component)^2 = 1 + 2 * diag[k] - trace
    big = 0.5 * np.sqrt(
        np.maximum(1.0 + 2.0 * np.take_along_axis(diag, k[..., None], -1)[..., 0] - tr, 0.0)
    )
    inv = 0.25 / big
    q = np.empty(R.shape[:-2] + (4,))
    c = [
        (big, d21 * inv, d02 * inv, d10 * inv),  # w largest
        (d21 * inv, big, s01 * inv, s02 * inv),  # x largest
        (d02 * inv, s01 * inv, big, s12 * inv),  # y largest
        (d10 * inv, s02 * inv, s12 * inv, big),  # z largest
    ]
    for a in range(4):
        q[..., a] = np.choose(k, [c[b][a] for b in range(4)])
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    return q


def _geometry(kind: str, size) -> fcl.CollisionGeometry:
    if kind == "sphere":
        return fcl.Sphere(float(size[0]))
    if kind == "box":
        return fcl.Box(*(float(v) for v in size))
    if kind == "cylinder":
        return fcl.Cylinder(float(size[0]), float(size[1]))
    raise ValueError(f"unsupported primitive {kind!r}")


# ------------------------------------------------------- scalar kinematics (small batches)
# 3x3 rotations as row-major 9-tuples of floats: numpy's per-call overhead (about 1 us per
# small op, ~40 ops per batch) dominates a batch of one, plain floats do not.
_I9 = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)


def _mm(A, B):
    a0, a1, a2, a3, a4, a5, a6, a7, a8 = A
    b0, b1, b2, b3, b4, b5, b6, b7, b8 = B
    return (
        a0 * b0 + a1 * b3 + a2 * b6, a0 * b1 + a1 * b4 + a2 * b7, a0 * b2 + a1 * b5 + a2 * b8,
        a3 * b0 + a4 * b3 + a5 * b6, a3 * b1 + a4 * b4 + a5 * b7, a3 * b2 + a4 * b5 + a5 * b8,
        a6 * b0 + a7 * b3 + a8 * b6, a6 * b1 + a7 * b4 + a8 * b7, a6 * b2 + a7 * b5 + a8 * b8,
    )  # fmt: skip


def _mv(A, v, t):
    """A v + t."""
    x, y, z = v
    return (
        A[0] * x + A[1] * y + A[2] * z + t[0],
        A[3] * x + A[4] * y + A[5] * z + t[1],
        A[6] * x + A[7] * y + A[8] * z + t[2],
    )


def _rot(R, kind: int, sign: float, axis, x: float):
    """R @ Rot(axis, x); kind 0/1/2: axis = sign * e_x / e_y / e_z, else Rodrigues."""
    c, s = math.cos(x), sign * math.sin(x)
    r0, r1, r2, r3, r4, r5, r6, r7, r8 = R
    if kind == 2:  # columns 0, 1 rotate
        return (c * r0 + s * r1, c * r1 - s * r0, r2, c * r3 + s * r4, c * r4 - s * r3, r5,
                c * r6 + s * r7, c * r7 - s * r6, r8)  # fmt: skip
    if kind == 1:  # columns 2, 0 rotate
        return (c * r0 - s * r2, r1, s * r0 + c * r2, c * r3 - s * r5, r4, s * r3 + c * r5,
                c * r6 - s * r8, r7, s * r6 + c * r8)  # fmt: skip
    if kind == 0:  # columns 1, 2 rotate
        return (r0, c * r1 + s * r2, c * r2 - s * r1, r3, c * r4 + s * r5, c * r5 - s * r4,
                r6, c * r7 + s * r8, c * r8 - s * r7)  # fmt: skip
    ax, ay, az = axis
    s = math.sin(x)
    C = 1.0 - c
    return _mm(R, (
        c + ax * ax * C, ax * ay * C - az * s, ax * az * C + ay * s,
        ay * ax * C + az * s, c + ay * ay * C, ay * az * C - ax * s,
        az * ax * C - ay * s, az * ay * C + ax * s, c + az * az * C,
    ))  # fmt: skip


def _quat(R) -> list:
    """Scalar Shepperd: row-major 9-tuple -> [w, x, y, z] (same branches as the batched one)."""
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = R
    tr = r00 + r11 + r22
    if tr >= r00 and tr >= r11 and tr >= r22:
        w = 0.5 * math.sqrt(max(1.0 + tr, 0.0))
        f = 0.25 / w
        q = [w, (r21 - r12) * f, (r02 - r20) * f, (r10 - r01) * f]
    elif r00 >= r11 and r00 >= r22:
        x = 0.5 * math.sqrt(max(1.0 + r00 - r11 - r22, 0.0))
        f = 0.25 / x
        q = [(r21 - r12) * f, x, (r01 + r10) * f, (r02 + r20) * f]
    elif r11 >= r22:
        y = 0.5 * math.sqrt(max(1.0 - r00 + r11 - r22, 0.0))
        f = 0.25 / y
        q = [(r02 - r20) * f, (r01 + r10) * f, y, (r12 + r21) * f]
    else:
        z = 0.5 * math.sqrt(max(1.0 - r00 - r11 + r22, 0.0))
        f = 0.25 / z
        q = [(r10 - r01) * f, (r02 + r20) * f, (r12 + r21) * f, z]
    n = 1.0 / math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    return [q[0] * n, q[1] * n, q[2] * n, q[3] * n]


class _Frames:
    """Primitive poses of one batch: quaternions (as nested lists, lazily), translations
    and bounding-sphere centres (both (B, P, 3))."""

    __slots__ = ("_ql", "quat", "t")

    def __init__(self, quat: np.ndarray, t: np.ndarray) -> None:
        self.quat, self.t, self._ql = quat, t, None

    def quat_list(self) -> list:
        if self._ql is None:
            self._ql = self.quat.tolist()
        return self._ql


class ExactChecker:
    """python-fcl checker of one system.

    All methods take configurations ``q`` of shape (B, D) (or (D,)) in planned coordinates;
    they are validated (finite, inside the planned limits) and decided configuration by
    configuration with FCL, which is what makes this checker the reference.
    """

    def __init__(self, system: System) -> None:
        self.system = system
        m = system.model
        self.model = m
        prims = m.primitives
        P = len(prims)
        self._objs = [fcl.CollisionObject(_geometry(p.kind, p.size)) for p in prims]
        self._prims_of: dict[str, list[int]] = {}
        for i, p in enumerate(prims):
            self._prims_of.setdefault(p.link, []).append(i)
        self._self_pairs = [
            (i, j)
            for a, b in m.self_collision_pairs()
            for i in self._prims_of[a]
            for j in self._prims_of[b]
        ]
        if system.family == "offset":
            self._robot = [i for ln in m.groups["robot_a"] for i in self._prims_of.get(ln, [])]
            self._other = [i for ln in m.groups["robot_b"] for i in self._prims_of.get(ln, [])]
        else:
            self._robot = list(range(P))
            self._other = []
        self._cross_pairs = [(i, j) for i in self._robot for j in self._other]
        # primitive poses from link frames: R_p = R_link R_o, t_p = R_link t_o + t_link
        self._plink = np.array([m.link_index[p.link] for p in prims], dtype=int)
        origins = np.stack([p.origin for p in prims]) if P else np.zeros((0, 4, 4))
        self._oR = np.ascontiguousarray(origins[:, :3, :3])
        self._ot = np.ascontiguousarray(origins[:, :3, 3])
        self._radius = np.array([p.bounding_radius for p in prims], dtype=float)
        self._sp = np.array(self._self_pairs, dtype=int).reshape(-1, 2)
        self._cp = np.array(self._cross_pairs, dtype=int).reshape(-1, 2)
        self._sp_reach = (
            self._radius[self._sp[:, 0]] + self._radius[self._sp[:, 1]] + BROADPHASE_MARGIN
        )
        self._cp_reach = (
            self._radius[self._cp[:, 0]] + self._radius[self._cp[:, 1]] + BROADPHASE_MARGIN
        )
        self._robot_arr = np.array(self._robot, dtype=int)
        self._req = fcl.CollisionRequest(gjk_solver_type=GJK_SOLVER)
        self._res = fcl.CollisionResult()
        self._dreq = fcl.DistanceRequest()
        self._obs_cache: dict[tuple, fcl.CollisionObject] = {}
        self._world_cache: dict[World, tuple] = {}
        self._compile_scalar()
        self.n_checks = 0  # configurations checked so far (for benchmarks)

    def _compile_scalar(self) -> None:
        """Joint chain and primitive origins as plain floats for :meth:`_scalar_poses`."""
        m = self.model
        li = m.link_index
        children: dict[str, list] = {}
        for j in m.joints:
            children.setdefault(j.parent, []).append(j)
        order, stack = [], [m.root]
        while stack:  # parents before children
            for j in children.get(stack.pop(), []):
                order.append(j)
                stack.append(j.child)

        def rot9(T):
            R = T[:3, :3]
            return None if np.array_equal(R, np.eye(3)) else tuple(float(v) for v in R.ravel())

        def vec3(T):
            t = T[:3, 3]
            return None if not np.any(t) else tuple(float(v) for v in t)

        self._sj = []
        for j in order:
            kind, sign = -1, 1.0
            nz = np.flatnonzero(j.axis)
            if len(nz) == 1 and abs(abs(j.axis[nz[0]]) - 1.0) < 1e-15:
                kind, sign = int(nz[0]), float(np.sign(j.axis[nz[0]]))
            code = {"fixed": 0, "prismatic": 1}.get(j.type, 2)
            qi = m.joint_index.get(j.name, -1)
            axis = tuple(float(v) for v in j.axis)
            self._sj.append(
                (
                    li[j.parent],
                    li[j.child],
                    code,
                    rot9(j.origin),
                    vec3(j.origin),
                    kind,
                    sign,
                    axis,
                    qi,
                )
            )
        self._sprim = [(li[p.link], rot9(p.origin), vec3(p.origin)) for p in m.primitives]
        self._n_links = len(m.links)
        self._root = li[m.root]
        r = self._radius
        self._s_self = [
            (i, j, float(r[i] + r[j] + BROADPHASE_MARGIN) ** 2) for i, j in self._self_pairs
        ]
        self._s_cross = [
            (i, j, float(r[i] + r[j] + BROADPHASE_MARGIN) ** 2) for i, j in self._cross_pairs
        ]

    # -------------------------------------------------------------- internals
    def _frames(self, q: np.ndarray, offset: float) -> _Frames:
        """One forward kinematics for the batch -> primitive quaternions and translations."""
        Rs, ts = self.model.link_frames(self.system.to_urdf(q, offset))
        idx = self._plink
        Rl = np.stack(Rs, axis=1)[:, idx]  # (B, P, 3, 3)
        tl = np.stack(ts, axis=1)[:, idx]  # (B, P, 3)
        R = Rl @ self._oR
        t = np.einsum("bpij,pj->bpi", Rl, self._ot) + tl
        return _Frames(rotation_to_quaternion(R), np.ascontiguousarray(t))

    def _scalar_poses(self, u: list) -> tuple[list, list]:
        """One configuration's URDF joint values -> primitive rotations (9-tuples) and
        translations (3-tuples), plain floats."""
        L = self._n_links
        R: list = [None] * L
        t: list = [None] * L
        R[self._root], t[self._root] = _I9, (0.0, 0.0, 0.0)
        for par, ch, code, Ro, to, kind, sign, axis, qi in self._sj:
            Rp, tp = R[par], t[par]
            tj = tp if to is None else _mv(Rp, to, tp)
            Rj = Rp if Ro is None else _mm(Rp, Ro)
            if code == 0:
                R[ch], t[ch] = Rj, tj
            elif code == 1:
                x = u[qi]
                R[ch] = Rj
                a = _mv(Rj, axis, (0.0, 0.0, 0.0))
                t[ch] = (tj[0] + x * a[0], tj[1] + x * a[1], tj[2] + x * a[2])
            else:
                R[ch], t[ch] = _rot(Rj, kind, sign, axis, u[qi]), tj
        PR, PT = [], []
        for ln, Ro, to in self._sprim:
            Rl, tl = R[ln], t[ln]
            PR.append(Rl if Ro is None else _mm(Rl, Ro))
            PT.append(tl if to is None else _mv(Rl, to, tl))
        return PR, PT

    def _scalar_one(self, PR, PT, items, pairs) -> bool:
        """FCL verdict of one configuration from :meth:`_scalar_poses` (first hit wins):
        ``items`` are (object, centre, reach^2 per primitive) of the obstacles, ``pairs``
        (i, j, reach^2) primitive pairs."""
        objs, collide, req = self._objs, fcl.collide, self._req
        placed = set()

        def place(i):
            o = objs[i]
            o.setQuatRotation(_quat(PR[i]))
            o.setTranslation(np.array(PT[i]))
            placed.add(i)

        for o, (cx, cy, cz), rr in items:
            for i in self._robot:
                x, y, z = PT[i]
                if (x - cx) ** 2 + (y - cy) ** 2 + (z - cz) ** 2 <= rr[i]:
                    if i not in placed:
                        place(i)
                    if collide(objs[i], o, req, self._res):
                        self._res = fcl.CollisionResult()
                        return True
        for i, j, r2 in pairs:
            a, b = PT[i], PT[j]
            if (a[0] - b[0]) ** 2 + (a[1] - b[1]) ** 2 + (a[2] - b[2]) ** 2 <= r2:
                if i not in placed:
                    place(i)
                if j not in placed:
                    place(j)
                if collide(objs[i], objs[j], req, self._res):
                    self._res = fcl.CollisionResult()
                    return True
        return False

    def _place(self, fr: _Frames, b: int, idx) -> None:
        """Set the FCL transforms of primitives ``idx`` to configuration ``b``."""
        ql, tb = fr.quat_list()[b], fr.t[b]
        objs = self._objs
        for i in idx:
            o = objs[i]
            o.setQuatRotation(ql[i])
            o.setTranslation(tb[i])

    def _obstacle_object(self, family: str, g) -> fcl.CollisionObject:
        key = (family, *(float(v) for v in g))
        o = self._obs_cache.get(key)
        if o is None:
            if len(self._obs_cache) >= _CACHE_SIZE:
                self._obs_cache.clear()
            c = np.array(key[1:4], dtype=float)
            if family == "sphere":
                o = fcl.CollisionObject(fcl.Sphere(key[4]), fcl.Transform(c))
            elif family == "box":
                o = fcl.CollisionObject(fcl.Box(*key[4:7]), fcl.Transform(c))
            else:
                raise ValueError(f"family {family!r} has no FCL obstacle objects")
            self._obs_cache[key] = o
        return o

    def _obstacles(self, G: np.ndarray) -> tuple[list[fcl.CollisionObject], np.ndarray, np.ndarray]:
        """FCL objects, bounding-sphere centres (N, 3) and radii (N,) of obstacle vectors."""
        fam = self.system.family
        objs = [self._obstacle_object(fam, g) for g in G]
        if fam == "sphere":
            r = G[:, 3].copy()
        else:
            r = 0.5 * np.linalg.norm(G[:, 3:6], axis=1)
        return objs, G[:, :3], r

    def _world(self, world: World) -> tuple:
        """Validated world -> (G, obstacle objects, centres, radii, offset, scalar items),
        cached per world (worlds are immutable and hashable)."""
        if not isinstance(world, World):
            self.system.check_world(world)  # raises
        hit = self._world_cache.get(world)
        if hit is None:
            self.system.check_world(world)
            G = world.geometry(self.system.family)
            if self.system.family == "offset":
                hit = (G, [], None, None, self.system.world_offset(world), [])
            else:
                obs, centres, radii = self._obstacles(G)
                items = [
                    (
                        o,
                        tuple(float(v) for v in c),
                        [float(v) ** 2 for v in self._radius + rad + BROADPHASE_MARGIN],
                    )
                    for o, c, rad in zip(obs, centres, radii)
                ]
                hit = (G, obs, centres, radii, 0.0, items)
            if len(self._world_cache) >= _CACHE_SIZE:
                self._world_cache.clear()
            self._world_cache[world] = hit
        return hit

    def _self_candidates(self, fr: _Frames) -> np.ndarray:
        """(B, S) self pairs whose bounding spheres touch."""
        t, sp = fr.t, self._sp
        d = t[:, sp[:, 0]] - t[:, sp[:, 1]]
        return np.einsum("bki,bki->bk", d, d) <= self._sp_reach**2

    def _cross_candidates(self, fr: _Frames) -> np.ndarray:
        """(B, C) robot a x robot b pairs whose bounding spheres touch (mr)."""
        t, cp = fr.t, self._cp
        d = t[:, cp[:, 0]] - t[:, cp[:, 1]]
        return np.einsum("bki,bki->bk", d, d) <= self._cp_reach**2

    def _obstacle_candidates(
        self, fr: _Frames, centres: np.ndarray, radii: np.ndarray
    ) -> np.ndarray:
        """(B, R, N) robot primitive x obstacle pairs whose bounding spheres touch."""
        ra = self._robot_arr
        d = fr.t[:, ra, None, :] - centres[None, None]
        reach = self._radius[ra, None] + radii[None] + BROADPHASE_MARGIN
        return np.einsum("bpni,bpni->bpn", d, d) <= reach**2

    def _decide(
        self, fr: _Frames, cand: np.ndarray, pa, pb, other, group, n_groups: int
    ) -> np.ndarray:
        """FCL on the candidate pairs, configuration by configuration.

        ``cand`` (B, K): pairs to test; pair k is primitive ``pa[k]`` against primitive
        ``pb[k]`` (``other is None``) or against the fixed object ``other[pb[k]]``; it
        belongs to group ``group[k]``. Returns (B, n_groups): a group is True as soon as
        one of its pairs collides (its remaining pairs are skipped).
        """
        B = cand.shape[0]
        out = np.zeros(B * n_groups, dtype=bool)
        rows, cols = np.nonzero(cand)
        if not len(rows):
            return out.reshape(B, n_groups)
        objs, collide, req = self._objs, fcl.collide, self._req
        res = self._res
        ql_all, t_all = fr.quat_list(), fr.t
        stamp = [-1] * len(objs)
        done = set()
        cur, ql, tb = -1, None, None
        for r, c in zip(rows.tolist(), cols.tolist()):
            key = r * n_groups + group[c]
            if key in done:
                continue
            if r != cur:
                cur, ql, tb = r, ql_all[r], t_all[r]
            i = pa[c]
            oi = objs[i]
            if stamp[i] != r:
                oi.setQuatRotation(ql[i])
                oi.setTranslation(tb[i])
                stamp[i] = r
            j = pb[c]
            if other is None:
                oj = objs[j]
                if stamp[j] != r:
                    oj.setQuatRotation(ql[j])
                    oj.setTranslation(tb[j])
                    stamp[j] = r
            else:
                oj = other[j]
            if collide(oi, oj, req, res):
                done.add(key)
                res = self._res = fcl.CollisionResult()  # a used result keeps its contacts
        if done:
            out[np.fromiter(done, dtype=int, count=len(done))] = True
        return out.reshape(B, n_groups)

    def _pairs_obstacles(self, fr, centres, radii, group_by_obstacle: bool):
        cand = self._obstacle_candidates(fr, centres, radii)  # (B, R, N)
        B, Rn, N = cand.shape
        pa = np.repeat(self._robot_arr, N).tolist()
        pb = np.tile(np.arange(N), Rn).tolist()
        group = pb if group_by_obstacle else [0] * (Rn * N)
        return cand.reshape(B, Rn * N), pa, pb, group

    def _in_collision(self, q: np.ndarray, world: World) -> np.ndarray:
        G, obs, centres, radii, offset, items = self._world(world)
        # counted as before: the self check plus one check per obstacle
        self.n_checks += len(q) * (1 + len(G))
        if len(q) <= SMALL_BATCH:
            u = self.system.to_urdf(q, offset).tolist()
            feas = self.system.feasible(q).tolist()
            pairs = self._s_cross + self._s_self
            one = self._scalar_one
            return np.array(
                [not f or one(*self._scalar_poses(x), items, pairs) for x, f in zip(u, feas)],
                dtype=bool,
            )
        fr = self._frames(q, offset)
        feas = self.system.feasible(q)
        hit = ~feas
        S = len(self._self_pairs)
        cs = self._self_candidates(fr)
        sp = self._self_pairs
        if self.system.family == "offset":
            cc = self._cross_candidates(fr)
            cand = np.concatenate([cc, cs], axis=1)
            pairs = self._cross_pairs + sp
            pa, pb = [p[0] for p in pairs], [p[1] for p in pairs]
            res = self._decide(fr, cand & feas[:, None], pa, pb, None, [0] * len(pairs), 1)
        elif len(G):
            co, pa, pb, _ = self._pairs_obstacles(fr, centres, radii, False)
            K = co.shape[1]
            cand = np.concatenate([co, cs], axis=1) & feas[:, None]
            res_o = self._decide(fr, cand[:, :K], pa, pb, obs, [0] * K, 1)[:, 0]
            rest = cand[:, K:] & ~res_o[:, None]
            res_s = self._decide(fr, rest, [p[0] for p in sp], [p[1] for p in sp], None, [0] * S, 1)
            return hit | res_o | res_s[:, 0]
        else:
            cand = cs & feas[:, None]
            res = self._decide(fr, cand, [p[0] for p in sp], [p[1] for p in sp], None, [0] * S, 1)
        return hit | res[:, 0]

    # ---------------------------------------------------------------- queries
    def collide_self(self, q) -> np.ndarray:
        """(B, D) -> (B,) self-collision (SRDF pairs) or kinematic infeasibility."""
        q = self.system.check_q(q)
        self.n_checks += len(q)
        if len(q) <= SMALL_BATCH:
            u = self.system.to_urdf(q, 0.0).tolist()
            feas = self.system.feasible(q).tolist()
            one, sp = self._scalar_one, self._s_self
            return np.array(
                [not f or one(*self._scalar_poses(x), [], sp) for x, f in zip(u, feas)], dtype=bool
            )
        feas = self.system.feasible(q)
        # self pairs never involve robot b's base offset: poses at offset 0 suffice for mr
        fr = self._frames(q, 0.0)
        sp = self._self_pairs
        cand = self._self_candidates(fr) & feas[:, None]
        res = self._decide(fr, cand, [p[0] for p in sp], [p[1] for p in sp], None, [0] * len(sp), 1)
        return ~feas | res[:, 0]

    def collide_obstacles(self, q, G) -> np.ndarray:
        """(B, D) configurations x (N, G) obstacle vectors of the system's family -> (B, N)
        verdicts, one obstacle at a time (self-collision not included)."""
        q = self.system.check_q(q)
        G = np.asarray(G, dtype=float).reshape(-1, self.system.geom_dim)
        out = np.zeros((len(q), len(G)), dtype=bool)
        if self.system.family == "offset":
            cp = self._cross_pairs
            pa, pb = [p[0] for p in cp], [p[1] for p in cp]
            for n, p in enumerate(G[:, 0]):
                fr = self._frames(q, p)
                out[:, n] = self._decide(
                    fr, self._cross_candidates(fr), pa, pb, None, [0] * len(cp), 1
                )[:, 0]
        elif len(G):
            obs, centres, radii = self._obstacles(G)
            fr = self._frames(q, 0.0)
            cand, pa, pb, group = self._pairs_obstacles(fr, centres, radii, True)
            out = self._decide(fr, cand, pa, pb, obs, group, len(G))
        self.n_checks += len(q) * max(len(G), 1)
        return out

    def in_collision(self, q, world: World) -> np.ndarray:
        """(B, D) -> (B,): True where the configuration hits an obstacle of ``world``,
        collides with itself, or is kinematically infeasible."""
        self._world(world)  # validates the world before q, as always
        q = self.system.check_q(q)
        return self._in_collision(q, world)

    def obstacle_distance(self, q, G) -> np.ndarray:
        """(B, D) x (N, G) -> (B, N) FCL distance (m) from the robot to each obstacle
        (-1 where they penetrate, FCL's convention). Spheres and boxes only."""
        q = self.system.check_q(q)
        G = np.asarray(G, dtype=float).reshape(-1, self.system.geom_dim)
        obs = [self._obstacle_object(self.system.family, g) for g in G]
        fr = self._frames(q, 0.0)
        out = np.empty((len(q), len(G)))
        dist, dreq = fcl.distance, self._dreq
        for b in range(len(q)):
            self._place(fr, b, self._robot)
            for n, o in enumerate(obs):
                out[b, n] = min(
                    dist(self._objs[i], o, dreq, fcl.DistanceResult()) for i in self._robot
                )
        return out

    def clearance(self, q, world: World) -> np.ndarray:
        """(B, D) -> (B,) workspace distance (m) from the robot to the nearest obstacle of
        ``world`` or self-collision pair; 0 where the configuration is in collision."""
        _, obs, _, _, offset, _ = self._world(world)
        q = self.system.check_q(q)
        colliding = self._in_collision(q, world)
        fr = self._frames(q, offset)
        objs, dist, dreq = self._objs, fcl.distance, self._dreq
        out = np.zeros(len(q))
        for b in np.flatnonzero(~colliding):
            self._place(fr, b, range(len(objs)))
            d = [dist(objs[i], objs[j], dreq, fcl.DistanceResult()) for i, j in self._self_pairs]
            if self.system.family == "offset":
                d += [
                    dist(objs[i], objs[j], dreq, fcl.DistanceResult()) for i, j in self._cross_pairs
                ]
            else:
                d += [
                    dist(objs[i], o, dreq, fcl.DistanceResult()) for i in self._robot for o in obs
                ]
            out[b] = max(min(d), 0.0) if d else np.inf
        return out
