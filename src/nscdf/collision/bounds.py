"""Conservative bounding capsules of a link's collision primitives (the compiled checker's cull).

A capsule is a segment ``e0 -> e1`` (link frame) swept by a ball of radius ``radius``. For an
elongated link (a SCARA arm, a quill) it is several times tighter than the link's bounding
sphere: the quill of sc3, a cylinder of radius 0.012 m and length 0.42 m, has a bounding
sphere of radius 0.21 m but a capsule of radius 0.012 m.

Containment is exact, not sampled: the distance to a segment is a convex function, so its
maximum over a box is attained at one of the 8 corners and its maximum over a cylinder at a
vertex of the circumscribed prism (the rims replaced by regular polygons circumscribing them,
which contain the cylinder); a sphere's farthest point lies at its centre's distance plus its
radius. The segment is chosen among a few candidate axes and lengths to minimise the volume
of the capsule grown by a typical obstacle radius (what the cull's false candidates scale
with).

Example:
    >>> import numpy as np
    >>> from nscdf.systems.urdf import Primitive
    >>> cyl = Primitive("quill", "q", "cylinder", (0.012, 0.42), np.eye(4))
    >>> e0, e1, r = link_capsule([cyl])
    >>> round(r, 4), round(float(np.linalg.norm(e1 - e0)), 3)
    (0.0121, 0.42)
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence

import numpy as np

from nscdf.systems.urdf import Primitive

__all__ = ["capsule_distance", "link_capsule", "motion_coefficients", "primitive_hull_points"]

#: sides of the polygons circumscribing a cylinder's rims
_RIM_SIDES = 32
#: relative growth of a fitted radius (floating-point slack of the containment)
_SLACK = 1e-9


def primitive_hull_points(p: Primitive) -> tuple[np.ndarray, np.ndarray]:
    """Points ``(K, 3)`` (link frame) and radii ``(K,)`` whose balls' convex hull contains
    the primitive: box corners and circumscribed-prism vertices (radius 0), or a sphere's
    centre (its radius)."""
    R, t = p.origin[:3, :3], p.origin[:3, 3]
    if p.kind == "sphere":
        return t[None].copy(), np.array([float(p.size[0])])
    if p.kind == "box":
        h = np.asarray(p.size, dtype=float) / 2
        local = np.array(list(itertools.product(*[(-x, x) for x in h])))
    elif p.kind == "cylinder":
        r, hl = float(p.size[0]), float(p.size[1]) / 2
        rc = r / math.cos(math.pi / _RIM_SIDES)  # the polygon circumscribes the rim
        a = 2 * math.pi * np.arange(_RIM_SIDES) / _RIM_SIDES
        ring = np.stack([rc * np.cos(a), rc * np.sin(a)], axis=1)
        local = np.concatenate([np.column_stack([ring, np.full(len(a), z)]) for z in (-hl, hl)])
    else:
        raise ValueError(f"primitive {p.name!r}: unknown kind {p.kind!r}")
    return local @ R.T + t, np.zeros(len(local))


def capsule_distance(points: np.ndarray, e0: np.ndarray, e1: np.ndarray) -> np.ndarray:
    """Distance of ``points`` (K, 3) to the segment ``e0 -> e1``."""
    d = e1 - e0
    dd = float(d @ d)
    t = np.zeros(len(points)) if dd == 0 else np.clip((points - e0) @ d / dd, 0.0, 1.0)
    return np.linalg.norm(points - (e0 + t[:, None] * d), axis=1)


def link_capsule(
    prims: Sequence[Primitive], obstacle_radius: float = 0.05, steps: int = 41
) -> tuple[np.ndarray, np.ndarray, float]:
    """A capsule ``(e0, e1, radius)`` in the link frame containing every primitive.

    Candidate axes: the link frame's three axes, the principal axis of the hull points and
    the axis of each cylinder; the line runs through the middle of the points' extent across
    it. Along it the segment ends are searched on a grid (``steps`` x ``steps``). The kept
    capsule minimises the volume of the capsule grown by ``obstacle_radius``.

    The search costs about 10 ms per link; results are cached by the primitives' kinds,
    sizes and origins (every checker of a system builds the same capsules).
    """
    if not prims:
        raise ValueError("a capsule needs at least one primitive")
    key = (float(obstacle_radius), int(steps),
           tuple((p.kind, tuple(float(x) for x in p.size), np.asarray(p.origin, dtype=float).tobytes())
                 for p in prims))
    hit = _CAPSULES.get(key)
    if hit is None:
        hit = _link_capsule(prims, obstacle_radius, steps)
        if len(_CAPSULES) >= 512:
            _CAPSULES.clear()
        _CAPSULES[key] = hit
    e0, e1, radius = hit
    return e0.copy(), e1.copy(), radius


#: link_capsule results by the primitives' (kind, size, origin)
_CAPSULES: dict[tuple, tuple[np.ndarray, np.ndarray, float]] = {}


def _link_capsule(prims: Sequence[Primitive], obstacle_radius: float, steps: int):
    """:func:`link_capsule` without the cache."""
    pts, rad = map(np.concatenate, zip(*(primitive_hull_points(p) for p in prims)))
    axes = [np.eye(3)[i] for i in range(3)]
    centred = pts - pts.mean(axis=0)
    if len(pts) > 1 and np.any(centred):
        axes.append(np.linalg.svd(centred, full_matrices=False)[2][0])
    axes += [p.origin[:3, 2] for p in prims if p.kind == "cylinder"]
    best = None
    for u in axes:
        u = u / np.linalg.norm(u)
        # two unit vectors across u: the line passes through the middle of the extent
        v = np.cross(u, np.eye(3)[int(np.argmin(np.abs(u)))])
        v /= np.linalg.norm(v)
        w = np.cross(u, v)
        across = np.stack([pts @ v, pts @ w], axis=1)
        mid = (across.min(axis=0) + across.max(axis=0)) / 2
        s = pts @ u
        perp2 = ((across - mid) ** 2).sum(axis=1)
        grid = np.linspace(s.min(), s.max(), steps)
        a, b = np.meshgrid(grid, grid, indexing="ij")
        ok = a <= b
        a, b = a[ok], b[ok]
        # distance of every point to every candidate segment [a, b] on the line
        gap = np.maximum(np.maximum(a[:, None] - s[None], s[None] - b[:, None]), 0.0)
        r = (np.sqrt(perp2[None] + gap**2) + rad[None]).max(axis=1)
        ro = r + obstacle_radius
        vol = math.pi * ro**2 * (b - a) + 4.0 / 3.0 * math.pi * ro**3
        k = int(np.argmin(vol))
        if best is None or vol[k] < best[0]:
            base = mid[0] * v + mid[1] * w
            best = (vol[k], base + a[k] * u, base + b[k] * u)
    _, e0, e1 = best
    radius = float((capsule_distance(pts, e0, e1) + rad).max())  # recomputed, exact
    return e0, e1, radius * (1.0 + _SLACK) + 1e-12


def motion_coefficients(jpar: np.ndarray, jchild: np.ndarray, jkind: np.ndarray, jT: np.ndarray,
                        jR: np.ndarray, jax: np.ndarray, jq: np.ndarray, travel: np.ndarray,
                        balls: Sequence[tuple[np.ndarray, np.ndarray]], root: int,
                        pair_a: np.ndarray, pair_b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """How far a link's bounding volumes can move when the joints move: ``(pairs, links)``,
    ``(P, J)`` and ``(L, J)`` with ``J`` joint values, such that a change ``dv`` of the joint
    values moves every point of link ``k``'s volumes by at most ``links[k] @ |dv|`` in the
    world, and changes the distance between points of self pair ``p``'s two links by at
    most ``pairs[p] @ |dv|``.

    The joints move one after the other (forward kinematics depends only on the final
    values): a prismatic joint moves the points below it by ``|dv_j|``; a revolute joint by
    at most ``rho |dv_j|`` (a chord ``2 r sin(theta / 2) <= r theta`` for a point at
    distance ``r`` from the axis), where ``rho`` bounds that distance in every configuration
    of the joints below: the origins below it and the volumes, each counted by its part
    across the axis as long as every joint in between keeps the axis' direction (a
    revolute joint about a parallel axis, a prismatic or fixed one), else by its length (a
    prismatic joint's by its largest travel). For a pair, the joints above the two links'
    common ancestor move both rigidly and do not count.

    Args:
        jpar, jchild: (T,) parent and child link of each joint of the tree (topological order).
        jkind: (T,) 0 fixed (or held constant), 1 revolute, 2 prismatic.
        jT, jR: (T, 3) and (T, 3, 3) joint origins (in the parent's frame).
        jax: (T, 3) joint axes (in the joint's frame).
        jq: (T,) the joint value each joint reads (-1: none).
        travel: (J,) largest ``|value|`` of each joint value over the joint limits.
        balls: per link, ``(centres (K, 3), radii (K,))`` in its frame whose union's convex
            hull contains its volumes (empty for a link without any).
        root: the root link.
        pair_a, pair_b: (P,) the two links of each self pair.
    """
    L, J = len(balls), len(travel)
    up = {int(c): k for k, c in enumerate(jchild)}  # the joint above each link

    def chain(k: int) -> list[int]:  # joints from the root down to link k
        out = []
        while k != root and k in up:
            j = up[k]
            out.append(j)
            k = int(jpar[j])
        return out[::-1]

    def across(v: np.ndarray, a: np.ndarray | None) -> float:  # v's part across the axis
        return float(np.linalg.norm(v if a is None else np.cross(v, a)))

    def rho(j: int, below: list[int], k: int) -> float:
        a = np.asarray(jax[j], dtype=float)
        a = a / np.linalg.norm(a)  # the axis in joint j's (child) frame
        total = 0.0
        for i in below:
            total += across(jT[i], a)
            a = None if a is None else jR[i].T @ a  # the axis in joint i's frame
            if jkind[i] == 2 and jq[i] >= 0:
                u = np.asarray(jax[i], dtype=float) / np.linalg.norm(jax[i])
                total += float(travel[jq[i]]) * across(u, a)
            elif jkind[i] == 1 and a is not None and np.linalg.norm(np.cross(jax[i], a)) > 1e-12:
                a = None  # a rotation about another axis: lengths from here on
        centres, radii = balls[k]
        if len(radii):
            total += max(across(c, a) + r for c, r in zip(centres, radii))
        return total

    def coefficients(k: int, joints: list[int]) -> np.ndarray:
        row = np.zeros(J)
        path = chain(k)
        for pos, j in enumerate(path):
            if j not in joints or jkind[j] == 0 or jq[j] < 0:
                continue
            row[jq[j]] += 1.0 if jkind[j] == 2 else rho(j, path[pos + 1:], k)
        return row

    links = np.array([coefficients(k, chain(k)) for k in range(L)], dtype=float).reshape(L, J)
    pairs = np.zeros((len(pair_a), J))
    for p, (a, b) in enumerate(zip(pair_a, pair_b)):
        ca, cb = chain(int(a)), chain(int(b))
        shared = set(ca) & set(cb)
        pairs[p] = (coefficients(int(a), [j for j in ca if j not in shared])
                    + coefficients(int(b), [j for j in cb if j not in shared]))
    return pairs, links
