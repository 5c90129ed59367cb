"""Closed-form separation of primitive pairs, vectorised over any broadcastable batch shape.

Each function returns ``sep``: the Euclidean distance between the two solids when they are
apart (exact), and a non-positive penetration measure when they touch or overlap. The
verdict is ``sep <= 0``. Box-box uses the separating axis theorem (15 axes; ``sep`` is the
largest separation along a unit axis, a lower bound on the distance that is positive
exactly when the boxes are apart).

Cylinders must be *vertical* (axis along world z): every cylinder of the SCARA models
only rotates about z. Then a cylinder is a disc times an interval, and its tests with
spheres, other vertical cylinders and boxes with a vertical axis reduce to exact 2-D tests
plus an interval gap. :func:`check_vertical` enforces the assumption at run time.

Conventions: centres ``c`` (..., 3); rotations ``R`` (..., 3, 3) whose columns are the
primitive's axes in the world; boxes by half extents ``h`` (3,) or (..., 3); cylinders by
radius and half length.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "check_vertical",
    "combine",
    "sep_box_box",
    "sep_obb_aabb",
    "sep_sphere_box",
    "sep_sphere_sphere",
    "sep_sphere_vcyl",
    "sep_vcyl_vcyl",
    "sep_vcyl_zbox",
]

VERTICAL_TOL = 1e-9


def check_vertical(R: np.ndarray, what: str) -> None:
    """Raise if the local z axis of rotations ``R`` (..., 3, 3) is not world-vertical."""
    if R.size and np.any(np.abs(R[..., 2, 2]) < 1.0 - VERTICAL_TOL):
        raise NotImplementedError(
            f"{what}: the batched checker supports cylinders and cylinder-box pairs only with "
            "the cylinder axis (and one box axis) along world z"
        )


def combine(radial: np.ndarray, axial: np.ndarray) -> np.ndarray:
    """Distance to a product set (disc x interval) from the two separations: exact when
    apart, max of the two (non-positive) when overlapping."""
    return np.sqrt(np.maximum(radial, 0) ** 2 + np.maximum(axial, 0) ** 2) + np.minimum(np.maximum(radial, axial), 0)


def sep_sphere_sphere(c1, r1, c2, r2) -> np.ndarray:
    d = c1 - c2
    return np.sqrt(np.einsum("...i,...i->...", d, d)) - r1 - r2


def sep_sphere_box(c, r, bc, bR, bh) -> np.ndarray:
    """Sphere (c, r) against an oriented box (bc, bR, half extents bh)."""
    d = c - bc
    d0, d1, d2 = d[..., 0], d[..., 1], d[..., 2]
    bh = np.broadcast_to(bh, d.shape)
    out2 = 0.0
    qmax = None
    for i in range(3):  # coordinate along box axis i, minus the half extent
        qi = np.abs(d0 * bR[..., 0, i] + d1 * bR[..., 1, i] + d2 * bR[..., 2, i]) - bh[..., i]
        out2 = out2 + np.maximum(qi, 0) ** 2
        qmax = qi if qmax is None else np.maximum(qmax, qi)
    return np.sqrt(out2) + np.minimum(qmax, 0) - r


def sep_sphere_vcyl(c, r, cc, cr, chh) -> np.ndarray:
    """Sphere (c, r) against a vertical cylinder (centre cc, radius cr, half length chh)."""
    d = c - cc
    radial = np.hypot(d[..., 0], d[..., 1]) - cr
    axial = np.abs(d[..., 2]) - chh
    return combine(radial, axial) - r


def sep_vcyl_vcyl(c1, r1, h1, c2, r2, h2) -> np.ndarray:
    """Two vertical cylinders: disc-disc in the plane and interval gap along z."""
    d = c1 - c2
    return combine(np.hypot(d[..., 0], d[..., 1]) - r1 - r2, np.abs(d[..., 2]) - h1 - h2)


def sep_vcyl_zbox(cc, cr, chh, bc, bR, bh) -> np.ndarray:
    """Vertical cylinder against a box whose local z axis is vertical: disc-rectangle in
    the plane (exact) and interval gap along z."""
    d = cc - bc
    lx = d[..., 0] * bR[..., 0, 0] + d[..., 1] * bR[..., 1, 0]
    ly = d[..., 0] * bR[..., 0, 1] + d[..., 1] * bR[..., 1, 1]
    qx, qy = np.abs(lx) - bh[..., 0], np.abs(ly) - bh[..., 1]
    d2 = np.hypot(np.maximum(qx, 0), np.maximum(qy, 0)) + np.minimum(np.maximum(qx, qy), 0)
    return combine(d2 - cr, np.abs(d[..., 2]) - chh - bh[..., 2])


def sep_box_box(c1, R1, h1, c2, R2, h2) -> np.ndarray:
    """Oriented boxes by the separating axis theorem (Gottschalk's 15 axes)."""
    C = np.swapaxes(R1, -1, -2) @ R2  # C_ij = A_i . B_j
    A = np.abs(C)
    t = (np.swapaxes(R1, -1, -2) @ (c2 - c1)[..., None])[..., 0]  # centre offset in box-1 frame
    h1 = np.broadcast_to(h1, t.shape)
    h2 = np.broadcast_to(h2, t.shape)
    seps = []
    for i in range(3):  # axes of box 1
        seps.append(np.abs(t[..., i]) - h1[..., i] - np.einsum("...j,...j->...", h2, A[..., i, :]))
    for j in range(3):  # axes of box 2
        proj = np.einsum("...i,...i->...", t, C[..., :, j])
        seps.append(np.abs(proj) - h2[..., j] - np.einsum("...i,...i->...", h1, A[..., :, j]))
    for i in range(3):  # edge-edge axes A_i x B_j
        i1, i2 = (i + 1) % 3, (i + 2) % 3
        for j in range(3):
            j1, j2 = (j + 1) % 3, (j + 2) % 3
            norm2 = 1.0 - C[..., i, j] ** 2
            ok = norm2 > 1e-12
            num = (
                np.abs(t[..., i2] * C[..., i1, j] - t[..., i1] * C[..., i2, j])
                - h1[..., i1] * A[..., i2, j]
                - h1[..., i2] * A[..., i1, j]
                - h2[..., j1] * A[..., i, j2]
                - h2[..., j2] * A[..., i, j1]
            )
            seps.append(np.where(ok, num / np.sqrt(np.where(ok, norm2, 1.0)), -np.inf))
    return np.max(np.stack(seps, axis=-1), axis=-1)


def sep_obb_aabb(c, R, ha, b, hb) -> np.ndarray:
    """Oriented box (centre columns ``c = (cx, cy, cz)``, rotation columns ``R[i][j]``,
    half extents ``ha`` (3 scalars)) against axis-aligned boxes (centre columns ``b``, half
    extent columns ``hb``): the separating axis theorem on 1-D arrays, as
    :func:`sep_box_box` with box 1 axis-aligned. The 9 edge-edge axes are only evaluated
    where the 6 face axes do not already separate the boxes, so for separated boxes the
    value is the largest separation found (a lower bound of the distance, positive
    exactly when the boxes are apart)."""
    t = [b[0] - c[0], b[1] - c[1], b[2] - c[2]]  # offset in the AABB frame (the world)
    A = [[np.abs(R[i][j]) for j in range(3)] for i in range(3)]
    best = None
    for i in range(3):  # world axes
        s = np.abs(t[i]) - hb[i] - (ha[0] * A[i][0] + ha[1] * A[i][1] + ha[2] * A[i][2])
        best = s if best is None else np.maximum(best, s)
    for j in range(3):  # box axes
        proj = t[0] * R[0][j] + t[1] * R[1][j] + t[2] * R[2][j]
        s = np.abs(proj) - ha[j] - (hb[0] * A[0][j] + hb[1] * A[1][j] + hb[2] * A[2][j])
        best = np.maximum(best, s)
    k = np.flatnonzero(best <= 0)
    if len(k) == 0:
        return best
    tk = [x[k] for x in t]
    Rk = [[R[i][j][k] for j in range(3)] for i in range(3)]
    Ak = [[A[i][j][k] for j in range(3)] for i in range(3)]
    hbk = [x[k] for x in hb]
    cross = best[k]
    for i in range(3):
        i1, i2 = (i + 1) % 3, (i + 2) % 3
        for j in range(3):
            j1, j2 = (j + 1) % 3, (j + 2) % 3
            norm2 = 1.0 - Rk[i][j] ** 2
            ok = norm2 > 1e-12
            num = (
                np.abs(tk[i2] * Rk[i1][j] - tk[i1] * Rk[i2][j])
                - hbk[i1] * Ak[i2][j]
                - hbk[i2] * Ak[i1][j]
                - ha[j1] * Ak[i][j2]
                - ha[j2] * Ak[i][j1]
            )
            cross = np.maximum(cross, np.where(ok, num / np.sqrt(np.where(ok, norm2, 1.0)), -np.inf))
    best[k] = cross
    return best
