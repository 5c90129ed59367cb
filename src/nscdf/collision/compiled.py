"""The compiled collision checker: one fused numba kernel per call.

:class:`CompiledChecker` answers the verdict queries of :class:`~nscdf.collision.ExactChecker`
(``in_collision``, ``collide_obstacles``, ``collide_self``, and :meth:`CompiledChecker.segments_valid`
for whole densified segments) from the same URDF primitives and SRDF pairs as the other two
checkers, with the closed-form tests of :mod:`nscdf.collision.primitives` written out as
scalar code. Per configuration the kernel runs forward kinematics once and shares it
between the self-collision pairs and every obstacle; each moving link's bounding sphere is
tested against all obstacles in a branch-free loop over contiguous columns; with many
obstacles (at least ``_MASK_MIN_N`` per call and ``_MASK_MIN_CHECKS`` configuration x
obstacle pairs) a link's candidates come instead from per-axis interval masks of the
obstacles' boxes (:func:`_interval_masks`: six table lookups for the link's box as a
world-aligned box, whatever the number of obstacles; against 64 obstacles, one thread,
paired: wd 1.6x, arm6 1.46x, sc3 1.36x, sc4 1.32x faster), then face that box and the
link's sphere exactly. Sphere obstacles the link meets are tested against its bounding
capsule (:mod:`.bounds`), and only
the obstacles left go on to the link's primitives, whose world poses are computed on first
use; self pairs (and mr's robot pairs) are culled by link spheres, then capsules; a (configuration, obstacle) test stops at the first touching primitive pair, and
``in_collision`` at the first hit of the configuration. Links that never move are decided
once per obstacle set. Along a checked segment (:meth:`CompiledChecker.segments_valid`), a
self pair, a link against the obstacles or a pair of mr's robots that one state proves
apart by a margin stays certified at the neighbouring states its motion bound allows
(:func:`_certify`): it is not tested there, and a state certified for everything needs no
kinematics; the verdicts stay those of every state. There is no per-call array work beyond
input validation, so it is fast for one configuration (about 10 us, most of it Python) and
for millions (cache-sized chunks on ``n_threads`` threads; the kernel releases the GIL).

Compared with :class:`~nscdf.collision.BatchedChecker` (numpy), which runs about 1,500 array
operations per call whatever the batch size, this removes the per-call overhead (1-3 ms) and
the temporary arrays of the culled pairs. The verdicts are the same formulas, so the tests
hold it to the same standard: identical to the numpy checker and to python-fcl away from
contact (``tests/test_collision.py``).

The kernel is compiled on first use and cached on disk by numba (``cache=True``), so only
the first process that uses it pays the compilation (a few seconds).

Example:
    >>> import numpy as np
    >>> from nscdf import World, systems
    >>> from nscdf.collision import CompiledChecker
    >>> s = systems.get("sc3"); chk = CompiledChecker(s)
    >>> w = World("sc3", [{"family": "sphere", "g": [0.35, 0.0, 0.4, 0.05]}])
    >>> bool(chk.in_collision([[0.0, 0.0, 0.0]], w)[0])
    True
"""

from __future__ import annotations

import itertools
import math
import os

import numpy as np
from numba import njit

from nscdf._boxed import box_borrowed, compiled_entry
from nscdf._stack import empty1, zeros1, zeros2, zeros3
from nscdf.collision.batched import _pool, check_obstacle_vectors
from nscdf.collision.bounds import link_capsule, motion_coefficients
from nscdf.collision.primitives import VERTICAL_TOL
from nscdf.systems.registry import System
from nscdf.systems.urdf import _axis_angle
from nscdf.world import World

__all__ = ["CompiledChecker"]

_SPHERE, _CYL, _BOX = 0, 1, 2
_KIND = {"sphere": _SPHERE, "cylinder": _CYL, "box": _BOX}
_FAMILY = {"sphere": 0, "box": 1, "offset": 2}
_JOINT = {"fixed": 0, "revolute": 1, "continuous": 1, "prismatic": 2}
#: kernel modes: any hit per configuration (obstacles and self), per obstacle, self only
_IN_COLLISION, _PER_OBSTACLE, _SELF = 0, 1, 2
_EPS_CULL = 1e-9  # bounding-sphere slack, as in the numpy checker
#: configurations per kernel call when a batch is split over threads
_CHUNK = 2048
#: interval masks of the obstacles' boxes (:func:`_interval_masks`) in kernel calls with at least
#: ``_MASK_MIN_N`` obstacles and ``_MASK_MIN_CHECKS`` configuration x obstacle pairs (below,
#: building them cost more than they saved: wd, one thread, paired)
_MASK_MIN_N, _MASK_MIN_CHECKS = 8, 4096
#: bins per axis of the interval masks
_MASK_BINS = 128
#: certified motion along a segment (:func:`_segments_kernel`): the gap a certificate must
#: keep (m)
_CA_SLACK = 1e-9


# ------------------------------------------------------------------ scalar geometry
# The tests take scalars only. Passing arrays (or row views) into a helper with branches
# leaves numba's reference counting in the hot loop and made every test 10-15x slower
# (measured 35-50 ns against 3-5 ns per primitive pair). The two helpers that do take
# arrays, once or a few times per configuration (_fk, _pose), are inlined by numba
# (``inline="always"``), which takes the reference counting of their array arguments out
# of the loop: in_collision per configuration 5-16 % faster on every system (paired).
_JIT = {"cache": True, "nogil": True}


@njit(**_JIT)
def _combine(radial, axial):
    """Distance to a disc x interval from the two separations (as primitives.combine)."""
    a = max(radial, 0.0)
    b = max(axial, 0.0)
    return math.sqrt(a * a + b * b) + min(max(radial, axial), 0.0)


@njit(**_JIT)
def _box_point(vx, vy, vz, r00, r01, r02, r10, r11, r12, r20, r21, r22, h0, h1, h2):
    """Signed distance of the offset v from an oriented box's centre to the box."""
    u0 = abs(vx * r00 + vy * r10 + vz * r20) - h0
    u1 = abs(vx * r01 + vy * r11 + vz * r21) - h1
    u2 = abs(vx * r02 + vy * r12 + vz * r22) - h2
    a0, a1, a2 = max(u0, 0.0), max(u1, 0.0), max(u2, 0.0)
    return math.sqrt(a0 * a0 + a1 * a1 + a2 * a2) + min(max(u0, max(u1, u2)), 0.0)


@njit(**_JIT)
def _prim_vs_sphere(k, cx, cy, cz, r00, r01, r02, r10, r11, r12, r20, r21, r22, s0, s1, s2, x, y, z, r):
    """Primitive (kind k, world centre c, rotation r, size s) against a sphere (x, y, z, r)."""
    vx, vy, vz = x - cx, y - cy, z - cz
    if k == _SPHERE:
        return math.sqrt(vx * vx + vy * vy + vz * vz) - s0 - r
    if k == _CYL:  # any orientation: radial and axial parts about the cylinder's z axis
        along = vx * r02 + vy * r12 + vz * r22
        radial = math.sqrt(max(vx * vx + vy * vy + vz * vz - along * along, 0.0))
        return _combine(radial - s0, abs(along) - s1) - r
    return _box_point(vx, vy, vz, r00, r01, r02, r10, r11, r12, r20, r21, r22, s0, s1, s2) - r


@njit(**_JIT)
def _edge(best, proj, reach, rij):
    """One edge-edge axis of the SAT: the larger of ``best`` and the axis' separation."""
    norm2 = 1.0 - rij * rij
    if norm2 <= 1e-12:  # parallel edges: the axis is degenerate
        return best
    return max(best, (abs(proj) - reach) / math.sqrt(norm2))


@njit(**_JIT)
def _obb_aabb(t0, t1, t2, r00, r01, r02, r10, r11, r12, r20, r21, r22, ha0, ha1, ha2, hb0, hb1, hb2):
    """SAT of an oriented box (rotation r, half extents ha) against an axis-aligned box
    (half extents hb), ``t`` the offset from the oriented box to the aligned one
    (primitives.sep_obb_aabb: the 9 edge axes only when the 6 face axes do not separate).
    Positive exactly when the boxes are apart."""
    # a separating face axis ends the test (the verdict needs only the sign; the value
    # returned for separated boxes is then a positive lower bound, not the largest one)
    best = abs(t0) - hb0 - (ha0 * abs(r00) + ha1 * abs(r01) + ha2 * abs(r02))
    if best > 0.0:
        return best
    best = max(best, abs(t1) - hb1 - (ha0 * abs(r10) + ha1 * abs(r11) + ha2 * abs(r12)))
    if best > 0.0:
        return best
    best = max(best, abs(t2) - hb2 - (ha0 * abs(r20) + ha1 * abs(r21) + ha2 * abs(r22)))
    if best > 0.0:
        return best
    best = max(best, abs(t0 * r00 + t1 * r10 + t2 * r20) - ha0 - (hb0 * abs(r00) + hb1 * abs(r10) + hb2 * abs(r20)))
    best = max(best, abs(t0 * r01 + t1 * r11 + t2 * r21) - ha1 - (hb0 * abs(r01) + hb1 * abs(r11) + hb2 * abs(r21)))
    best = max(best, abs(t0 * r02 + t1 * r12 + t2 * r22) - ha2 - (hb0 * abs(r02) + hb1 * abs(r12) + hb2 * abs(r22)))
    if best > 0.0:
        return best
    best = _edge(best, t2 * r10 - t1 * r20, hb1 * abs(r20) + hb2 * abs(r10) + ha1 * abs(r02) + ha2 * abs(r01), r00)
    best = _edge(best, t2 * r11 - t1 * r21, hb1 * abs(r21) + hb2 * abs(r11) + ha2 * abs(r00) + ha0 * abs(r02), r01)
    best = _edge(best, t2 * r12 - t1 * r22, hb1 * abs(r22) + hb2 * abs(r12) + ha0 * abs(r01) + ha1 * abs(r00), r02)
    best = _edge(best, t0 * r20 - t2 * r00, hb2 * abs(r00) + hb0 * abs(r20) + ha1 * abs(r12) + ha2 * abs(r11), r10)
    best = _edge(best, t0 * r21 - t2 * r01, hb2 * abs(r01) + hb0 * abs(r21) + ha2 * abs(r10) + ha0 * abs(r12), r11)
    best = _edge(best, t0 * r22 - t2 * r02, hb2 * abs(r02) + hb0 * abs(r22) + ha0 * abs(r11) + ha1 * abs(r10), r12)
    best = _edge(best, t1 * r00 - t0 * r10, hb0 * abs(r10) + hb1 * abs(r00) + ha1 * abs(r22) + ha2 * abs(r21), r20)
    best = _edge(best, t1 * r01 - t0 * r11, hb0 * abs(r11) + hb1 * abs(r01) + ha2 * abs(r20) + ha0 * abs(r22), r21)
    best = _edge(best, t1 * r02 - t0 * r12, hb0 * abs(r12) + hb1 * abs(r02) + ha0 * abs(r21) + ha1 * abs(r20), r22)
    return best


@njit(**_JIT)
def _obb_aabb_faces(t0, t1, t2, r00, r01, r02, r10, r11, r12, r20, r21, r22, ha0, ha1, ha2, hb0, hb1, hb2):
    """The largest separation of an oriented box and an aligned one (as :func:`_obb_aabb`)
    along the six face axes: a lower bound of their distance when positive (any axis'
    separation is), larger than the first separating axis that :func:`_obb_aabb` returns."""
    best = abs(t0) - hb0 - (ha0 * abs(r00) + ha1 * abs(r01) + ha2 * abs(r02))
    best = max(best, abs(t1) - hb1 - (ha0 * abs(r10) + ha1 * abs(r11) + ha2 * abs(r12)))
    best = max(best, abs(t2) - hb2 - (ha0 * abs(r20) + ha1 * abs(r21) + ha2 * abs(r22)))
    best = max(best, abs(t0 * r00 + t1 * r10 + t2 * r20) - ha0 - (hb0 * abs(r00) + hb1 * abs(r10) + hb2 * abs(r20)))
    best = max(best, abs(t0 * r01 + t1 * r11 + t2 * r21) - ha1 - (hb0 * abs(r01) + hb1 * abs(r11) + hb2 * abs(r21)))
    return max(best, abs(t0 * r02 + t1 * r12 + t2 * r22) - ha2 - (hb0 * abs(r02) + hb1 * abs(r12) + hb2 * abs(r22)))


@njit(**_JIT)
def _vcyl_zbox(cx, cy, cz, cr, chh, bx, by, bz, r00, r10, r01, r11, hx, hy, hz):
    """Vertical cylinder (centre c) against a box with a vertical z axis whose first two
    axes are (r00, r10) and (r01, r11) in the plane (primitives.sep_vcyl_zbox)."""
    dx, dy, dz = cx - bx, cy - by, cz - bz
    lx = dx * r00 + dy * r10
    ly = dx * r01 + dy * r11
    qx, qy = abs(lx) - hx, abs(ly) - hy
    a, b = max(qx, 0.0), max(qy, 0.0)
    d2 = math.sqrt(a * a + b * b) + min(max(qx, qy), 0.0)
    return _combine(d2 - cr, abs(dz) - chh - hz)


@njit(**_JIT)
def _prim_vs_aabb(k, cx, cy, cz, r00, r01, r02, r10, r11, r12, r20, r21, r22, s0, s1, s2, bx, by, bz, hx, hy, hz):
    """Primitive against an axis-aligned box (centre b, half extents h); NaN for a
    cylinder that is not vertical."""
    if k == _SPHERE:
        return _box_point(cx - bx, cy - by, cz - bz, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0, hx, hy, hz) - s0
    if k == _BOX:
        return _obb_aabb(bx - cx, by - cy, bz - cz, r00, r01, r02, r10, r11, r12, r20, r21, r22, s0, s1, s2, hx, hy, hz)
    if abs(r22) < 1.0 - VERTICAL_TOL:
        return np.nan
    return _vcyl_zbox(cx, cy, cz, s0, s1, bx, by, bz, 1.0, 0.0, 0.0, 1.0, hx, hy, hz)


@njit(**_JIT)
def _interval_masks(lo, hi, nb, slack):
    """Per-axis interval masks of N boxes (``lo``, ``hi``: (N, 3) world bounds): a grid of
    ``nb`` bins per axis over the boxes' extent, bin k of axis a from ``start(k) = origin[a]
    + k w`` to ``start(k + 1)``, and for every axis, bin and 64-box word

    - ``left[a, k, w]``: the boxes whose upper bound on axis a is below ``start(k) - slack``,
    - ``right[a, k, w]``: the boxes whose lower bound is above ``start(k + 1) + slack``

    (bit ``n % 64`` of word ``n // 64`` is box n). A world-aligned box whose axis-a interval
    has its lower end in bin k0 and its upper end in bin k1 can only overlap boxes outside
    ``left[a, k0] | right[a, k1]`` on that axis, so three axes give a superset of the boxes
    it overlaps in 6 lookups, whatever the number of boxes (bins are clamped at the grid's
    ends, which keeps the superset; ``slack`` covers the rounding of a coordinate's bin).
    Returns ``(left, right, origin (3,), inverse bin width (3,))``. Each box marks the first
    bin of ``left`` (the last of ``right``) it belongs to, then a prefix (suffix) OR over the
    bins: O(N + nb N / 64)."""
    N = lo.shape[0]
    W = (N + 63) // 64
    left = np.zeros((3, nb, W), dtype=np.uint64)
    right = np.zeros((3, nb, W), dtype=np.uint64)
    g0, inv = np.zeros(3), np.zeros(3)
    one = np.uint64(1)
    for a in range(3):
        a0, a1 = lo[0, a], hi[0, a]
        for n in range(N):
            a0, a1 = min(a0, lo[n, a]), max(a1, hi[n, a])
        width = max((a1 - a0) / nb, 1e-9)
        g0[a], inv[a] = a0, 1.0 / width
        for n in range(N):
            bit = one << np.uint64(n % 64)
            # left: the first k with hi < start(k) - slack (the estimate, then exact)
            k = int(min(max(math.floor((hi[n, a] + slack - a0) * inv[a]) + 1.0, 0.0), float(nb)))
            while k > 0 and hi[n, a] < a0 + (k - 1) * width - slack:
                k -= 1
            while k < nb and not hi[n, a] < a0 + k * width - slack:
                k += 1
            if k < nb:
                left[a, k, n // 64] |= bit
            # right: the last k with lo > start(k + 1) + slack
            k = int(min(max(math.floor((lo[n, a] - slack - a0) * inv[a]) - 1.0, -1.0), nb - 1.0))
            while k < nb - 1 and lo[n, a] > a0 + (k + 2) * width + slack:
                k += 1
            while k >= 0 and not lo[n, a] > a0 + (k + 1) * width + slack:
                k -= 1
            if k >= 0:
                right[a, k, n // 64] |= bit
        for k in range(1, nb):
            for w in range(W):
                left[a, k, w] |= left[a, k - 1, w]
        for k in range(nb - 2, -1, -1):
            for w in range(W):
                right[a, k, w] |= right[a, k + 1, w]
    return left, right, g0, inv


#: de Bruijn sequence and table: the index of a word's lowest set bit in two operations
_DEBRUIJN = np.uint64(0x03F79D71B4CB0A89)
_DEBRUIJN_INDEX = np.zeros(64, dtype=np.int64)
for _i in range(64):
    _DEBRUIJN_INDEX[((1 << _i) * 0x03F79D71B4CB0A89 % (1 << 64)) >> 58] = _i


@njit(inline="always", **_JIT)
def _bin(x, g0, inv, nb):
    """The interval-mask bin of coordinate x (clamped to the grid)."""
    return int(min(max((x - g0) * inv, 0.0), nb - 1.0))


@njit(**_JIT)
def _segment_gap2(p1x, p1y, p1z, d1x, d1y, d1z, p2x, p2y, p2z, d2x, d2y, d2z):
    """Squared distance between the segments ``p1 -> p1 + d1`` and ``p2 -> p2 + d2``
    (scalars only: array arguments cost reference counting in the hot loops)."""
    rx, ry, rz = p1x - p2x, p1y - p2y, p1z - p2z
    a = d1x * d1x + d1y * d1y + d1z * d1z
    e = d2x * d2x + d2y * d2y + d2z * d2z
    f = d2x * rx + d2y * ry + d2z * rz
    # closest points p1 + s d1 and p2 + t d2, s and t in [0, 1]
    if a <= 1e-24 and e <= 1e-24:
        s = t = 0.0
    elif a <= 1e-24:
        s, t = 0.0, min(max(f / e, 0.0), 1.0)
    else:
        c = d1x * rx + d1y * ry + d1z * rz
        if e <= 1e-24:
            s, t = min(max(-c / a, 0.0), 1.0), 0.0
        else:
            bb = d1x * d2x + d1y * d2y + d1z * d2z
            den = a * e - bb * bb
            s = min(max((bb * f - c * e) / den, 0.0), 1.0) if den > 1e-24 else 0.0
            t = (bb * s + f) / e
            if t < 0.0:
                s, t = min(max(-c / a, 0.0), 1.0), 0.0
            elif t > 1.0:
                s, t = min(max((bb - c) / a, 0.0), 1.0), 1.0
    dx = rx + s * d1x - t * d2x
    dy = ry + s * d1y - t * d2y
    dz = rz + s * d1z - t * d2z
    return dx * dx + dy * dy + dz * dz


@njit(**_JIT)
def _pair(
    ka, ax, ay, az, a00, a01, a02, a10, a11, a12, a20, a21, a22, sa0, sa1, sa2,
    kb, bx, by, bz, b00, b01, b02, b10, b11, b12, b20, b21, b22, sb0, sb1, sb2,
):
    """Separation of two primitives a and b (primitives.pair_sep); NaN for a cylinder pair
    (cylinder-cylinder, cylinder-box) whose axes are not vertical."""
    if ka == _SPHERE:
        return _prim_vs_sphere(kb, bx, by, bz, b00, b01, b02, b10, b11, b12, b20, b21, b22, sb0, sb1, sb2, ax, ay, az, sa0)
    if kb == _SPHERE:
        return _prim_vs_sphere(ka, ax, ay, az, a00, a01, a02, a10, a11, a12, a20, a21, a22, sa0, sa1, sa2, bx, by, bz, sb0)
    if ka == _CYL or kb == _CYL:
        if abs(a22) < 1.0 - VERTICAL_TOL or abs(b22) < 1.0 - VERTICAL_TOL:
            return np.nan
        if ka == _CYL and kb == _CYL:
            dx, dy = ax - bx, ay - by
            return _combine(math.sqrt(dx * dx + dy * dy) - sa0 - sb0, abs(az - bz) - sa1 - sb1)
        if ka == _CYL:
            return _vcyl_zbox(ax, ay, az, sa0, sa1, bx, by, bz, b00, b10, b01, b11, sb0, sb1, sb2)
        return _vcyl_zbox(bx, by, bz, sb0, sb1, ax, ay, az, a00, a10, a01, a11, sa0, sa1, sa2)
    # box-box: box b in box a's frame (t = A^T (b - a), C = A^T B), then oriented vs aligned
    dx, dy, dz = bx - ax, by - ay, bz - az
    t0 = a00 * dx + a10 * dy + a20 * dz
    t1 = a01 * dx + a11 * dy + a21 * dz
    t2 = a02 * dx + a12 * dy + a22 * dz
    c00, c01, c02 = a00 * b00 + a10 * b10 + a20 * b20, a00 * b01 + a10 * b11 + a20 * b21, a00 * b02 + a10 * b12 + a20 * b22
    c10, c11, c12 = a01 * b00 + a11 * b10 + a21 * b20, a01 * b01 + a11 * b11 + a21 * b21, a01 * b02 + a11 * b12 + a21 * b22
    c20, c21, c22 = a02 * b00 + a12 * b10 + a22 * b20, a02 * b01 + a12 * b11 + a22 * b21, a02 * b02 + a12 * b12 + a22 * b22
    return _obb_aabb(-t0, -t1, -t2, c00, c01, c02, c10, c11, c12, c20, c21, c22, sb0, sb1, sb2, sa0, sa1, sa2)


# --------------------------------------------------------------------- kinematics
# pi / 2 in three parts of 33, 33 and 53 bits (k * part exact for |k| < 2**20), and the
# Taylor coefficients of sin and cos to degree 17 and 16: on |r| <= pi / 4 the truncation
# is below 3e-18 (cos; 1e-19 sin), so the error is the rounding of Horner's scheme
_TWO_OVER_PI = 0.6366197723675814
_PIO2_1, _PIO2_2, _PIO2_3 = 1.5707963267341256, 6.077100506303966e-11, 2.0222662487959506e-21


@njit(inline="always", **_JIT)
def _sincos(x):
    """``(cos x, sin x)`` within an ulp of libm's (tested), branch-free: libm's ``sincos``
    took 20-25 ns per joint and a fifth of arm6's forward kinematics; this one, about 10
    (measured in a loop). Reduction by ``k pi / 2`` (Cody-Waite, exact for |x| < 1e5; libm
    beyond), polynomials on ``[-pi / 4, pi / 4]``, the quadrant by selects."""
    if not abs(x) < 1e5:
        return math.cos(x), math.sin(x)
    k = math.floor(x * _TWO_OVER_PI + 0.5)
    r = ((x - k * _PIO2_1) - k * _PIO2_2) - k * _PIO2_3
    z = r * r
    s = r + r * z * (-0.16666666666666666 + z * (0.008333333333333333 + z * (-0.0001984126984126984 + z * (
        2.7557319223985893e-06 + z * (-2.505210838544172e-08 + z * (1.6059043836821613e-10 + z * (
            -7.647163731819816e-13 + z * 2.8114572543455206e-15)))))))
    c = 1.0 + z * (-0.5 + z * (0.041666666666666664 + z * (-0.001388888888888889 + z * (2.48015873015873e-05 + z * (
        -2.755731922398589e-07 + z * (2.08767569878681e-09 + z * (-1.1470745597729725e-11 + z * 4.779477332387385e-14)))))))
    n = int(k) & 3  # the quadrant: cos, sin = (c, s), (-s, c), (-c, -s), (s, -c)
    odd = (n & 1) == 1
    cc = s if odd else c
    ss = c if odd else s
    return (-cc if ((n + 1) & 2) != 0 else cc), (-ss if (n & 2) != 0 else ss)


@njit(inline="always", **_JIT)
def _spin(t0, t1, t2, unit, cs, s, A00, A01, A02, A10, A11, A12, A20, A21, A22):
    """Row ``(t0, t1, t2)`` of a frame times a revolute joint's rotation: about the unit
    axis ``unit`` (0 x, 1 y, 2 z; ``s`` the sine times the axis' sign), else the
    Rodrigues matrix ``A``."""
    if unit == 0:
        return t0, t1 * cs + t2 * s, t1 * -s + t2 * cs
    if unit == 1:
        return t0 * cs + t2 * -s, t1, t0 * s + t2 * cs
    if unit == 2:
        return t0 * cs + t1 * s, t0 * -s + t1 * cs, t2
    return (t0 * A00 + t1 * A10 + t2 * A20, t0 * A01 + t1 * A11 + t2 * A21,
            t0 * A02 + t1 * A12 + t2 * A22)


@njit(inline="always", **_JIT)
def _fk(jv, jpar, jchild, jtype, jR, jT, jax, jq, LR, Lt):
    """Link frames for URDF joint values ``jv`` (J,) (root frame preset to the identity).
    ``jtype``: 0 fixed, 1 revolute, 2 prismatic; plus 3 where the joint's origin has no
    rotation (the parent's rotation is copied, not multiplied); plus 6 (x), 12 (y) or 18
    (z) for a revolute joint about a unit axis (``jax[k]`` is +-1 there: the rotation's
    zero entries are not multiplied, its entry 1 is exact where the general formula's
    ``cos + (1 - cos)`` may round by an ulp; arm6 FK 3 % faster). Each joint reads its
    parent's frame into scalars and writes its child's frame once: computed through the
    arrays (which may alias), every product waited on the stores before it (FK alone, per
    configuration: sc3 113 -> 58 ns, wd 172 -> 108 ns, arm6 187 -> 181 ns; the same floats,
    bit for bit)."""
    for k in range(jpar.shape[0]):
        p, ch = jpar[k], jchild[k]
        ty = jtype[k]
        unit = ty // 6 - 1  # the unit axis of a revolute joint, -1: a general axis
        ty -= 6 * (unit + 1)
        p00, p01, p02 = LR[p, 0, 0], LR[p, 0, 1], LR[p, 0, 2]
        p10, p11, p12 = LR[p, 1, 0], LR[p, 1, 1], LR[p, 1, 2]
        p20, p21, p22 = LR[p, 2, 0], LR[p, 2, 1], LR[p, 2, 2]
        o0, o1, o2 = jT[k, 0], jT[k, 1], jT[k, 2]
        x0 = Lt[p, 0] + p00 * o0 + p01 * o1 + p02 * o2
        x1 = Lt[p, 1] + p10 * o0 + p11 * o1 + p12 * o2
        x2 = Lt[p, 2] + p20 * o0 + p21 * o1 + p22 * o2
        if ty >= 3:  # the joint's origin has no rotation: the parent's frame, moved
            ty -= 3
            r00, r01, r02, r10, r11, r12, r20, r21, r22 = p00, p01, p02, p10, p11, p12, p20, p21, p22
        else:
            j00, j01, j02 = jR[k, 0, 0], jR[k, 0, 1], jR[k, 0, 2]
            j10, j11, j12 = jR[k, 1, 0], jR[k, 1, 1], jR[k, 1, 2]
            j20, j21, j22 = jR[k, 2, 0], jR[k, 2, 1], jR[k, 2, 2]
            r00, r01, r02 = p00 * j00 + p01 * j10 + p02 * j20, p00 * j01 + p01 * j11 + p02 * j21, p00 * j02 + p01 * j12 + p02 * j22
            r10, r11, r12 = p10 * j00 + p11 * j10 + p12 * j20, p10 * j01 + p11 * j11 + p12 * j21, p10 * j02 + p11 * j12 + p12 * j22
            r20, r21, r22 = p20 * j00 + p21 * j10 + p22 * j20, p20 * j01 + p21 * j11 + p22 * j21, p20 * j02 + p21 * j12 + p22 * j22
        if ty == 2:  # prismatic: translate along the rotated axis
            x = jv[jq[k]]
            ux, uy, uz = jax[k, 0], jax[k, 1], jax[k, 2]
            x0 += x * (r00 * ux + r01 * uy + r02 * uz)
            x1 += x * (r10 * ux + r11 * uy + r12 * uz)
            x2 += x * (r20 * ux + r21 * uy + r22 * uz)
        elif ty == 1:  # revolute: R_joint @ Rodrigues(axis, x)
            ux, uy, uz = jax[k, 0], jax[k, 1], jax[k, 2]
            cs, sn = _sincos(jv[jq[k]])
            if unit >= 0:
                s = (ux if unit == 0 else (uy if unit == 1 else uz)) * sn
                A00 = A01 = A02 = A10 = A11 = A12 = A20 = A21 = A22 = 0.0
            else:
                s = sn
                C = 1.0 - cs
                A00, A01, A02 = cs + ux * ux * C, ux * uy * C - uz * sn, ux * uz * C + uy * sn
                A10, A11, A12 = uy * ux * C + uz * sn, cs + uy * uy * C, uy * uz * C - ux * sn
                A20, A21, A22 = uz * ux * C - uy * sn, uz * uy * C + ux * sn, cs + uz * uz * C
            r00, r01, r02 = _spin(r00, r01, r02, unit, cs, s, A00, A01, A02, A10, A11, A12, A20, A21, A22)
            r10, r11, r12 = _spin(r10, r11, r12, unit, cs, s, A00, A01, A02, A10, A11, A12, A20, A21, A22)
            r20, r21, r22 = _spin(r20, r21, r22, unit, cs, s, A00, A01, A02, A10, A11, A12, A20, A21, A22)
        LR[ch, 0, 0], LR[ch, 0, 1], LR[ch, 0, 2] = r00, r01, r02
        LR[ch, 1, 0], LR[ch, 1, 1], LR[ch, 1, 2] = r10, r11, r12
        LR[ch, 2, 0], LR[ch, 2, 1], LR[ch, 2, 2] = r20, r21, r22
        Lt[ch, 0], Lt[ch, 1], Lt[ch, 2] = x0, x1, x2


@njit(inline="always", **_JIT)
def _pose(i, pl, pR, pT, pid, LR, Lt, W):
    """World pose row of primitive i: centre (3) then rotation (9, row-major); ``pid[i]``:
    the primitive is not rotated in its link's frame (every primitive of the five robots),
    so its rotation is the link's, copied."""
    lk = pl[i]
    for a in range(3):
        W[i, a] = LR[lk, a, 0] * pT[i, 0] + LR[lk, a, 1] * pT[i, 1] + LR[lk, a, 2] * pT[i, 2] + Lt[lk, a]
        if pid[i]:
            for c in range(3):
                W[i, 3 + 3 * a + c] = LR[lk, a, c]
            continue
        for c in range(3):
            W[i, 3 + 3 * a + c] = LR[lk, a, 0] * pR[i, 0, c] + LR[lk, a, 1] * pR[i, 1, c] + LR[lk, a, 2] * pR[i, 2, c]


# ---------------------------------------------------------- certified segment motion
# Along a segment the kernel skips work that an earlier state of the same segment proves
# unnecessary (conservative advancement): a unit (a self pair, a link against all obstacles,
# a pair of mr's two robots) whose bounding volumes are ``g`` apart at state ``i`` of ``m``
# (for a link against the obstacles, the obstacles that reach its primitives count by the
# primitives' separations, or their bounding spheres' where those cull) stays apart at
# every state ``j`` with ``g - v |j - i| / m > 0``, ``v`` the unit's motion bound over the
# whole segment (:func:`nscdf.collision.bounds.motion_coefficients` times the
# joint values' change). Those states are marked certified for the unit; a state certified
# for every unit is free without forward kinematics. The verdicts are those of checking
# every state: only separations proven with a margin (``_CA_SLACK``) are skipped.
@njit(inline="always", **_JIT)
def _certify(u, i, g, v, m, cert, cnt):
    """Mark the states of the segment (``m`` steps) around state ``i`` that unit ``u``'s gap
    ``g`` at ``i`` proves apart (motion bound ``v``); ``cnt[j]``: units certified at ``j``."""
    if not g > _CA_SLACK:
        return
    x = (g - _CA_SLACK) * m / v if v > 0.0 else m + 1.0
    r = m if x > m else math.ceil(x) - 1  # the largest |j - i| with v |j - i| / m < g - slack
    for j in range(max(0, i - r), min(m, i + r) + 1):
        if not cert[u, j]:
            cert[u, j] = True
            cnt[j] += 1


@njit(inline="always", **_JIT)
def _capsule(lk, LR, Lt, ce0, ced, capw):
    """Link ``lk``'s bounding capsule in the world (start, direction) into ``capw[lk]``."""
    for a in range(3):
        capw[lk, a] = LR[lk, a, 0] * ce0[lk, 0] + LR[lk, a, 1] * ce0[lk, 1] + LR[lk, a, 2] * ce0[lk, 2] + Lt[lk, a]
        capw[lk, 3 + a] = LR[lk, a, 0] * ced[lk, 0] + LR[lk, a, 1] * ced[lk, 1] + LR[lk, a, 2] * ced[lk, 2]


# ------------------------------------------------------------------------- kernel
def _make_kernel(family_id: int, certified: bool):
    """The kernel with the obstacle family a compile-time constant: each family's machine
    code carries only its own branches (one shared kernel ran the box family 5-15 % slower
    once the capsule culls of the other families were added, measured). Likewise
    ``certified`` (the segment kernel's certified motion, :func:`_certify`): compiled into
    the batch kernel its bookkeeping made every row 2-10 % slower (paired, in one process)."""

    @njit(**_JIT)
    def kernel(q, feasible, G, mode, M, robot, fixed_hit, out, err, stop_first, sidx, vpair, vlink):
        """Verdicts of configurations ``q`` (B, D); ``out`` (B, 1) or (B, N). The URDF joint
        values are the affine map ``Aq q + cq`` of the planned coordinates.

        With ``stop_first`` (mode ``_IN_COLLISION``) the rows are checked in order up to the
        first colliding one, whose index is returned (-1: all free; rows after it are not
        evaluated). Otherwise returns -1.

        ``robot`` are the links tested against the obstacles (sphere and box families);
        ``fixed_hit`` (N,) marks obstacles already known to touch a link that never moves.

        ``sidx`` (B,), non-empty in mode ``_IN_COLLISION`` only: the rows are the ``B``
        states ``a + (i / m) (b - a)`` of one segment, ``m = B - 1``, row ``k`` being state
        ``sidx[k]``; ``vpair`` (self pairs) and ``vlink`` (links) bound their volumes'
        motion over the segment (see :func:`_certify`): work an earlier row proves
        unnecessary is skipped.

        The scratch arrays live in this call's stack frame (:mod:`nscdf._stack`): from the
        heap they cost about 2 us per call, and passed in by a caller checking many segments
        they made every row slower (arguments may alias, so loads are not hoisted;
        docs/design.md)."""
        family = family_id
        (jpar, jchild, jtype, jR, jT, jax, jq, root, lc, lrad, lps, lpe,
         K, pl, pR, pT, S, pbound, _, other, sa, sb, Aq, cq, ce0, ced, crad, cinv, lbc, lbh, pid,
         _mp, _ml) = M
        B = q.shape[0]
        J, D = Aq.shape
        N = G.shape[0]
        L = lc.shape[0]
        P = K.shape[0]
        jv = zeros1(J, np.float64)
        LR = zeros3(L, 3, 3, np.float64)
        Lt = zeros2(L, 3, np.float64)
        for a in range(3):
            LR[root, a, a] = 1.0
        cw = zeros2(L, 3, np.float64)
        capw = zeros2(L, 6, np.float64)
        W = zeros2(P, 12, np.float64)
        have = zeros1(P, np.bool_)
        # obstacle columns: centre, bounding radius, half extents (boxes)
        hits = zeros1(N, np.bool_)
        near = zeros1(N, np.float64)
        cand = zeros1(N, np.int64)
        gx, gy, gz, gr = (zeros1(N, np.float64), zeros1(N, np.float64), zeros1(N, np.float64),
                          zeros1(N, np.float64))
        ghx, ghy, ghz = zeros1(N, np.float64), zeros1(N, np.float64), zeros1(N, np.float64)
        for n in range(N):
            if family == 0:
                gx[n], gy[n], gz[n], gr[n] = G[n, 0], G[n, 1], G[n, 2], G[n, 3]
            elif family == 1:
                gx[n], gy[n], gz[n] = G[n, 0], G[n, 1], G[n, 2]
                ghx[n], ghy[n], ghz[n] = 0.5 * G[n, 3], 0.5 * G[n, 4], 0.5 * G[n, 5]
                gr[n] = math.sqrt(ghx[n] * ghx[n] + ghy[n] * ghy[n] + ghz[n] * ghz[n])
        # many obstacles: each link's candidates from the interval masks of the obstacles'
        # boxes (a few lookups) instead of a pass over every obstacle
        masks = family != 2 and N >= _MASK_MIN_N and B * N >= _MASK_MIN_CHECKS
        nb = _MASK_BINS if masks else 1
        NW = (N + 63) // 64
        if masks:
            blo, bhi = np.empty((N, 3)), np.empty((N, 3))
            for n in range(N):
                if family == 0:
                    hx = hy = hz = gr[n]
                else:
                    hx, hy, hz = ghx[n], ghy[n], ghz[n]
                blo[n, 0], blo[n, 1], blo[n, 2] = gx[n] - hx, gy[n] - hy, gz[n] - hz
                bhi[n, 0], bhi[n, 1], bhi[n, 2] = gx[n] + hx, gy[n] + hy, gz[n] + hz
            mleft, mright, m0, minv = _interval_masks(blo, bhi, nb, 1e-9)
        else:  # unused placeholders, on the stack (four heap arrays per call before)
            mleft = mright = zeros3(3, 1, 1, np.uint64)
            m0, minv = zeros1(3, np.float64), zeros1(3, np.float64)
        # certified motion (segments): units are the self pairs, then the links against the
        # obstacles (sphere and box families, without interval masks) or mr's robot pairs
        ca = certified and sidx.shape[0] > 0 and mode == _IN_COLLISION
        NP, R, O = sa.shape[0], robot.shape[0], other.shape[0]
        ca_obs = ca and family != 2 and not masks
        ca_cross = ca and family == 2 and N == 1
        U = (NP + (R if family != 2 else R * O)) if ca else 0
        ms = B - 1  # the segment's steps
        cert = zeros2(U, B if ca else 0, np.bool_)
        cnt = zeros1(B if ca else 0, np.int64)
        capd = zeros1(L, np.bool_)  # capsules computed at this row (certified motion)
        vu = empty1(U, np.float64)
        if ca:
            for m in range(NP):
                vu[m] = vpair[m]
            if family != 2:
                for m in range(R):
                    vu[NP + m] = vlink[robot[m]]
            else:
                for m in range(R):
                    for m2 in range(O):
                        vu[NP + m * O + m2] = vlink[robot[m]] + vlink[other[m2]]
            # a whole row needs the obstacle units too (not certified with masks)
            whole = U if N == 0 or (ca_obs if family != 2 else ca_cross) else -1
        else:
            whole = -1
        fixw = zeros1(NW, np.uint64)  # decided obstacles as mask words
        hitw = zeros1(NW, np.uint64)
        for n in range(N):
            if fixed_hit[n]:
                fixw[n // 64] |= np.uint64(1) << np.uint64(n % 64)
        for b in range(B):
            if stop_first and b > 0 and out[b - 1, 0]:
                return b - 1
            si = sidx[b] if ca else 0
            if ca and cnt[si] == whole and feasible[b]:  # every unit certified: free, no kinematics
                out[b, 0] = False
                continue
            for j in range(J):
                v = cq[j]
                for d in range(D):
                    v += Aq[j, d] * q[b, d]
                jv[j] = v
            _fk(jv, jpar, jchild, jtype, jR, jT, jax, jq, LR, Lt)
            for lk in range(L):
                if lpe[lk] == lps[lk]:
                    continue
                for a in range(3):
                    cw[lk, a] = LR[lk, a, 0] * lc[lk, 0] + LR[lk, a, 1] * lc[lk, 1] + LR[lk, a, 2] * lc[lk, 2] + Lt[lk, a]
            if ca:
                for lk in range(L):
                    capd[lk] = False
            elif family != 1 and (mode != _PER_OBSTACLE or family == 2):  # self / robot pairs:
                for lk in range(L):  # every link's capsule in the world (start, direction)
                    for a in range(3):
                        capw[lk, a] = (LR[lk, a, 0] * ce0[lk, 0] + LR[lk, a, 1] * ce0[lk, 1]
                                       + LR[lk, a, 2] * ce0[lk, 2] + Lt[lk, a])
                        capw[lk, 3 + a] = LR[lk, a, 0] * ced[lk, 0] + LR[lk, a, 1] * ced[lk, 1] + LR[lk, a, 2] * ced[lk, 2]
            for i in range(P):
                have[i] = False
            hit_any = False
            if mode != _PER_OBSTACLE:
                hit = not feasible[b]
                for m in range(sa.shape[0]):
                    if hit:
                        break
                    if ca and cert[m, si]:
                        continue
                    la, lb = sa[m], sb[m]
                    dx, dy, dz = cw[la, 0] - cw[lb, 0], cw[la, 1] - cw[lb, 1], cw[la, 2] - cw[lb, 2]
                    rr = lrad[la] + lrad[lb]
                    d2 = dx * dx + dy * dy + dz * dz
                    if d2 > rr * rr + _EPS_CULL:
                        if ca:
                            _certify(m, si, math.sqrt(d2) - rr, vu[m], ms, cert, cnt)
                        continue
                    if family != 1 or ca:  # capsules (boxes' robots: no gain per state, measured)
                        if ca:
                            for lk in (la, lb):
                                if not capd[lk]:
                                    _capsule(lk, LR, Lt, ce0, ced, capw)
                                    capd[lk] = True
                        rr = crad[la] + crad[lb]
                        g2 = _segment_gap2(capw[la, 0], capw[la, 1], capw[la, 2], capw[la, 3], capw[la, 4], capw[la, 5],
                                           capw[lb, 0], capw[lb, 1], capw[lb, 2], capw[lb, 3], capw[lb, 4], capw[lb, 5])
                        if g2 > rr * rr + _EPS_CULL:
                            if ca:
                                _certify(m, si, math.sqrt(g2) - rr, vu[m], ms, cert, cnt)
                            continue
                    for i in range(lps[la], lpe[la]):
                        if not have[i]:
                            _pose(i, pl, pR, pT, pid, LR, Lt, W)
                            have[i] = True
                        for j in range(lps[lb], lpe[lb]):
                            if not have[j]:
                                _pose(j, pl, pR, pT, pid, LR, Lt, W)
                                have[j] = True
                            # the primitives' bounding spheres first, as for mr's robot
                            # pairs (box-box and cylinder tests cost several times more)
                            dx, dy, dz = W[i, 0] - W[j, 0], W[i, 1] - W[j, 1], W[i, 2] - W[j, 2]
                            rr = pbound[i] + pbound[j]
                            if dx * dx + dy * dy + dz * dz > rr * rr + _EPS_CULL:
                                continue
                            s = _pair(
                                K[i], W[i, 0], W[i, 1], W[i, 2], W[i, 3], W[i, 4], W[i, 5], W[i, 6], W[i, 7],
                                W[i, 8], W[i, 9], W[i, 10], W[i, 11], S[i, 0], S[i, 1], S[i, 2],
                                K[j], W[j, 0], W[j, 1], W[j, 2], W[j, 3], W[j, 4], W[j, 5], W[j, 6], W[j, 7],
                                W[j, 8], W[j, 9], W[j, 10], W[j, 11], S[j, 0], S[j, 1], S[j, 2],
                            )
                            if s <= 0.0:
                                hit = True
                                break
                            if math.isnan(s):
                                err[0] = 1
                        if hit:
                            break
                out[b, 0] = hit
                if mode == _SELF or hit:
                    continue
            if family != 2:
                # link-major: a link's bounding sphere against every obstacle still free (a
                # tight loop over contiguous obstacle columns), primitives only where it meets
                n_hit = 0
                for n in range(N):
                    hits[n] = fixed_hit[n]
                    n_hit += fixed_hit[n]
                if masks:
                    for w in range(NW):
                        hitw[w] = fixw[w]
                for m in range(robot.shape[0]):
                    if ca_obs and cert[NP + m, si]:
                        continue
                    lk = robot[m]
                    lx, ly, lz, lr = cw[lk, 0], cw[lk, 1], cw[lk, 2], lrad[lk]
                    if masks:
                        # the link's box as a world-aligned box: its bins on each axis give
                        # the boxes it may overlap, which then face that box and the link's
                        # bounding sphere exactly (both are bounds: a box meets the link only
                        # where it passes both)
                        ox = LR[lk, 0, 0] * lbc[lk, 0] + LR[lk, 0, 1] * lbc[lk, 1] + LR[lk, 0, 2] * lbc[lk, 2] + Lt[lk, 0]
                        oy = LR[lk, 1, 0] * lbc[lk, 0] + LR[lk, 1, 1] * lbc[lk, 1] + LR[lk, 1, 2] * lbc[lk, 2] + Lt[lk, 1]
                        oz = LR[lk, 2, 0] * lbc[lk, 0] + LR[lk, 2, 1] * lbc[lk, 1] + LR[lk, 2, 2] * lbc[lk, 2] + Lt[lk, 2]
                        ex = abs(LR[lk, 0, 0]) * lbh[lk, 0] + abs(LR[lk, 0, 1]) * lbh[lk, 1] + abs(LR[lk, 0, 2]) * lbh[lk, 2] + _EPS_CULL
                        ey = abs(LR[lk, 1, 0]) * lbh[lk, 0] + abs(LR[lk, 1, 1]) * lbh[lk, 1] + abs(LR[lk, 1, 2]) * lbh[lk, 2] + _EPS_CULL
                        ez = abs(LR[lk, 2, 0]) * lbh[lk, 0] + abs(LR[lk, 2, 1]) * lbh[lk, 1] + abs(LR[lk, 2, 2]) * lbh[lk, 2] + _EPS_CULL
                        kx0, kx1 = _bin(ox - ex, m0[0], minv[0], nb), _bin(ox + ex, m0[0], minv[0], nb)
                        ky0, ky1 = _bin(oy - ey, m0[1], minv[1], nb), _bin(oy + ey, m0[1], minv[1], nb)
                        kz0, kz1 = _bin(oz - ez, m0[2], minv[2], nb), _bin(oz + ez, m0[2], minv[2], nb)
                        lim = lr * lr + _EPS_CULL
                        nc = 0
                        for w in range(NW):
                            word = ~(mleft[0, kx0, w] | mright[0, kx1, w] | mleft[1, ky0, w] | mright[1, ky1, w]
                                     | mleft[2, kz0, w] | mright[2, kz1, w] | hitw[w])
                            if w == NW - 1 and N % 64:
                                word &= (np.uint64(1) << np.uint64(N % 64)) - np.uint64(1)
                            while word:
                                low = word & (~word + np.uint64(1))
                                word ^= low
                                n = w * 64 + _DEBRUIJN_INDEX[(low * _DEBRUIJN) >> np.uint64(58)]
                                if family == 0:  # spheres: the link's sphere and box
                                    dx, dy, dz = lx - gx[n], ly - gy[n], lz - gz[n]
                                    rr = lr + gr[n]
                                    r = gr[n]
                                    ok = ((dx * dx + dy * dy + dz * dz <= rr * rr + _EPS_CULL) & (abs(ox - gx[n]) <= ex + r)
                                          & (abs(oy - gy[n]) <= ey + r) & (abs(oz - gz[n]) <= ez + r))
                                else:
                                    dx = max(abs(lx - gx[n]) - ghx[n], 0.0)
                                    dy = max(abs(ly - gy[n]) - ghy[n], 0.0)
                                    dz = max(abs(lz - gz[n]) - ghz[n], 0.0)
                                    ok = ((dx * dx + dy * dy + dz * dz <= lim) & (abs(ox - gx[n]) <= ex + ghx[n])
                                          & (abs(oy - gy[n]) <= ey + ghy[n]) & (abs(oz - gz[n]) <= ez + ghz[n]))
                                cand[nc] = n
                                nc += ok
                        if nc == 0:
                            continue
                    # pass 1, branch-free over contiguous columns (SIMD): how far each
                    # obstacle is inside the link's bounding sphere (>= 0: they meet)
                    n_near = 0
                    if masks:
                        pass
                    elif family == 0:
                        for n in range(N):
                            dx, dy, dz = lx - gx[n], ly - gy[n], lz - gz[n]
                            rr = lr + gr[n]
                            v = rr * rr + _EPS_CULL - (dx * dx + dy * dy + dz * dz)
                            near[n] = v
                            n_near += v >= 0.0
                    else:  # the link's bounding sphere against the box itself
                        lim = lr * lr + _EPS_CULL
                        for n in range(N):
                            dx = max(abs(lx - gx[n]) - ghx[n], 0.0)
                            dy = max(abs(ly - gy[n]) - ghy[n], 0.0)
                            dz = max(abs(lz - gz[n]) - ghz[n], 0.0)
                            v = lim - (dx * dx + dy * dy + dz * dz)
                            near[n] = v
                            n_near += v >= 0.0
                    gl = np.inf  # certified motion: the link's gap to the obstacles it does not meet
                    if ca_obs:
                        for n in range(N):
                            if near[n] < 0.0:
                                if family == 0:
                                    dx, dy, dz = lx - gx[n], ly - gy[n], lz - gz[n]
                                    gl = min(gl, math.sqrt(dx * dx + dy * dy + dz * dz) - lr - gr[n])
                                else:
                                    dx = max(abs(lx - gx[n]) - ghx[n], 0.0)
                                    dy = max(abs(ly - gy[n]) - ghy[n], 0.0)
                                    dz = max(abs(lz - gz[n]) - ghz[n], 0.0)
                                    gl = min(gl, math.sqrt(dx * dx + dy * dy + dz * dz) - lr)
                    if not masks:
                        if n_near == 0:  # the link meets no obstacle (the common case): no compaction
                            if ca_obs:
                                _certify(NP + m, si, gl, vu[NP + m], ms, cert, cnt)
                            continue
                        # compact the obstacles that meet the link and are not decided yet
                        nc = 0
                        for n in range(N):
                            cand[nc] = n
                            nc += (near[n] >= 0.0) & (not hits[n])
                    if family == 0:
                        # pass 1b, the candidates against the link's bounding capsule (several
                        # times tighter than its sphere for an elongated link): the distance of
                        # the sphere's centre to the capsule's segment a -> a + e
                        ax = LR[lk, 0, 0] * ce0[lk, 0] + LR[lk, 0, 1] * ce0[lk, 1] + LR[lk, 0, 2] * ce0[lk, 2] + Lt[lk, 0]
                        ay = LR[lk, 1, 0] * ce0[lk, 0] + LR[lk, 1, 1] * ce0[lk, 1] + LR[lk, 1, 2] * ce0[lk, 2] + Lt[lk, 1]
                        az = LR[lk, 2, 0] * ce0[lk, 0] + LR[lk, 2, 1] * ce0[lk, 1] + LR[lk, 2, 2] * ce0[lk, 2] + Lt[lk, 2]
                        ex = LR[lk, 0, 0] * ced[lk, 0] + LR[lk, 0, 1] * ced[lk, 1] + LR[lk, 0, 2] * ced[lk, 2]
                        ey = LR[lk, 1, 0] * ced[lk, 0] + LR[lk, 1, 1] * ced[lk, 1] + LR[lk, 1, 2] * ced[lk, 2]
                        ez = LR[lk, 2, 0] * ced[lk, 0] + LR[lk, 2, 1] * ced[lk, 1] + LR[lk, 2, 2] * ced[lk, 2]
                        cr, inv = crad[lk], cinv[lk]
                        keep = 0
                        for c in range(nc):
                            n = cand[c]
                            wx, wy, wz = gx[n] - ax, gy[n] - ay, gz[n] - az
                            sc = min(max((wx * ex + wy * ey + wz * ez) * inv, 0.0), 1.0)
                            dx, dy, dz = wx - sc * ex, wy - sc * ey, wz - sc * ez
                            rr = cr + gr[n]
                            d2 = dx * dx + dy * dy + dz * dz
                            cand[keep] = n
                            keep += d2 <= rr * rr + _EPS_CULL
                            if ca_obs and d2 > rr * rr + _EPS_CULL:
                                gl = min(gl, math.sqrt(d2) - rr)
                        nc = keep
                    elif ca_obs:
                        # certified motion, boxes: the candidates against the link's bounding
                        # box (a separating face axis bounds the distance from below; a box
                        # the face axes do not separate goes on to the primitives)
                        ox = LR[lk, 0, 0] * lbc[lk, 0] + LR[lk, 0, 1] * lbc[lk, 1] + LR[lk, 0, 2] * lbc[lk, 2] + Lt[lk, 0]
                        oy = LR[lk, 1, 0] * lbc[lk, 0] + LR[lk, 1, 1] * lbc[lk, 1] + LR[lk, 1, 2] * lbc[lk, 2] + Lt[lk, 1]
                        oz = LR[lk, 2, 0] * lbc[lk, 0] + LR[lk, 2, 1] * lbc[lk, 1] + LR[lk, 2, 2] * lbc[lk, 2] + Lt[lk, 2]
                        keep = 0
                        for c in range(nc):
                            n = cand[c]
                            sep = _obb_aabb_faces(gx[n] - ox, gy[n] - oy, gz[n] - oz,
                                            LR[lk, 0, 0], LR[lk, 0, 1], LR[lk, 0, 2], LR[lk, 1, 0], LR[lk, 1, 1],
                                            LR[lk, 1, 2], LR[lk, 2, 0], LR[lk, 2, 1], LR[lk, 2, 2],
                                            lbh[lk, 0], lbh[lk, 1], lbh[lk, 2], ghx[n], ghy[n], ghz[n])
                            if sep > _CA_SLACK:
                                gl = min(gl, sep)
                            else:
                                cand[keep] = n
                                keep += 1
                        nc = keep
                    if ca_obs and nc == 0:
                        _certify(NP + m, si, gl, vu[NP + m], ms, cert, cnt)
                        continue
                    # pass 2, primitive-major: one primitive's pose in registers against the
                    # candidate obstacles, a touching primitive decides the obstacle (with
                    # certified motion, the separations also bound the link's gap: every
                    # primitive against every candidate, culled pairs by their bounds)
                    n_hit0 = n_hit
                    for i in range(lps[lk], lpe[lk]):
                        if nc == 0:
                            break
                        if not have[i]:
                            _pose(i, pl, pR, pT, pid, LR, Lt, W)
                            have[i] = True
                        ki, bi = K[i], pbound[i]
                        cx, cy, cz = W[i, 0], W[i, 1], W[i, 2]
                        r00, r01, r02, r10, r11, r12 = W[i, 3], W[i, 4], W[i, 5], W[i, 6], W[i, 7], W[i, 8]
                        r20, r21, r22 = W[i, 9], W[i, 10], W[i, 11]
                        s0, s1, s2 = S[i, 0], S[i, 1], S[i, 2]
                        keep = 0
                        for c in range(nc):
                            n = cand[c]
                            x, y, z = gx[n], gy[n], gz[n]
                            if family == 0:
                                r = gr[n]
                                dx, dy, dz = cx - x, cy - y, cz - z
                                rr = bi + r
                                if dx * dx + dy * dy + dz * dz > rr * rr + _EPS_CULL:
                                    s = math.sqrt(dx * dx + dy * dy + dz * dz) - rr if ca_obs else 1.0
                                else:
                                    s = _prim_vs_sphere(ki, cx, cy, cz, r00, r01, r02, r10, r11, r12, r20, r21, r22, s0, s1, s2, x, y, z, r)
                            else:
                                hx, hy, hz = ghx[n], ghy[n], ghz[n]
                                dx = max(abs(cx - x) - hx, 0.0)
                                dy = max(abs(cy - y) - hy, 0.0)
                                dz = max(abs(cz - z) - hz, 0.0)
                                if dx * dx + dy * dy + dz * dz > bi * bi + _EPS_CULL:
                                    s = math.sqrt(dx * dx + dy * dy + dz * dz) - bi if ca_obs else 1.0
                                else:
                                    s = _prim_vs_aabb(ki, cx, cy, cz, r00, r01, r02, r10, r11, r12, r20, r21, r22, s0, s1, s2, x, y, z, hx, hy, hz)
                                    if math.isnan(s):
                                        err[0] = 1
                            if s <= 0.0:
                                hits[n] = True
                                n_hit += 1
                                if masks:
                                    hitw[n // 64] |= np.uint64(1) << np.uint64(n % 64)
                            else:
                                cand[keep] = n
                                keep += 1
                                if ca_obs:
                                    gl = min(gl, s)
                        nc = keep
                        if mode == _IN_COLLISION and n_hit:
                            break
                    if mode == _IN_COLLISION and n_hit:
                        break
                    if ca_obs and n_hit == n_hit0:
                        _certify(NP + m, si, gl, vu[NP + m], ms, cert, cnt)
                if mode == _PER_OBSTACLE:
                    for n in range(N):
                        out[b, n] = hits[n]
                else:
                    out[b, 0] = n_hit > 0
                continue
            # system mr: the other robot, shifted by p along x. The primitive-pair loop below
            # repeats the self-pair loop above with a shift and a primitive cull on purpose:
            # as a shared numba helper taking the pose arrays it made this loop 3x slower
            # (118 -> 320-370 ns per configuration x offset pair, measured), the self loop not.
            for n in range(N):
                hit = False
                p = G[n, 0]
                for m in range(robot.shape[0]):
                    la = robot[m]
                    for m2 in range(other.shape[0]):
                        u = NP + m * O + m2
                        if ca_cross and cert[u, si]:
                            continue
                        lb = other[m2]
                        dx, dy, dz = cw[la, 0] - cw[lb, 0] - p, cw[la, 1] - cw[lb, 1], cw[la, 2] - cw[lb, 2]
                        rr = lrad[la] + lrad[lb]
                        d2 = dx * dx + dy * dy + dz * dz
                        if d2 > rr * rr + _EPS_CULL:
                            if ca_cross:
                                _certify(u, si, math.sqrt(d2) - rr, vu[u], ms, cert, cnt)
                            continue
                        if ca:
                            for lk in (la, lb):
                                if not capd[lk]:
                                    _capsule(lk, LR, Lt, ce0, ced, capw)
                                    capd[lk] = True
                        rr = crad[la] + crad[lb]
                        g2 = _segment_gap2(capw[la, 0], capw[la, 1], capw[la, 2], capw[la, 3], capw[la, 4], capw[la, 5],
                                           capw[lb, 0] + p, capw[lb, 1], capw[lb, 2], capw[lb, 3], capw[lb, 4], capw[lb, 5])
                        if g2 > rr * rr + _EPS_CULL:
                            if ca_cross:
                                _certify(u, si, math.sqrt(g2) - rr, vu[u], ms, cert, cnt)
                            continue
                        for i in range(lps[la], lpe[la]):
                            if not have[i]:
                                _pose(i, pl, pR, pT, pid, LR, Lt, W)
                                have[i] = True
                            for j in range(lps[lb], lpe[lb]):
                                if not have[j]:
                                    _pose(j, pl, pR, pT, pid, LR, Lt, W)
                                    have[j] = True
                                bx, by, bz = W[j, 0] + p, W[j, 1], W[j, 2]
                                dx, dy, dz = W[i, 0] - bx, W[i, 1] - by, W[i, 2] - bz
                                rr = pbound[i] + pbound[j]
                                if dx * dx + dy * dy + dz * dz > rr * rr + _EPS_CULL:
                                    continue
                                s = _pair(
                                    K[i], W[i, 0], W[i, 1], W[i, 2], W[i, 3], W[i, 4], W[i, 5], W[i, 6], W[i, 7],
                                    W[i, 8], W[i, 9], W[i, 10], W[i, 11], S[i, 0], S[i, 1], S[i, 2],
                                    K[j], bx, by, bz, W[j, 3], W[j, 4], W[j, 5], W[j, 6], W[j, 7],
                                    W[j, 8], W[j, 9], W[j, 10], W[j, 11], S[j, 0], S[j, 1], S[j, 2],
                                )
                                if s <= 0.0:
                                    hit = True
                                    break
                                if math.isnan(s):
                                    err[0] = 1
                            if hit:
                                break
                        if hit:
                            break
                    if hit:
                        break
                if mode == _PER_OBSTACLE:
                    out[b, n] = hit
                elif hit:
                    hit_any = True
                    break
            if mode == _IN_COLLISION:
                out[b, 0] = hit_any
        if stop_first and B > 0 and out[B - 1, 0]:
            return B - 1
        return -1

    return kernel


_KERNELS = tuple(_make_kernel(f, False) for f in range(3))
_kernel_sphere, _kernel_box, _kernel_offset = _KERNELS
_CERTIFIED = tuple(_make_kernel(f, True) for f in range(3))
_certified_sphere, _certified_box, _certified_offset = _CERTIFIED
#: no certified motion (the rows are not one segment's states)
_NO_STATES, _NO_MOTION = np.zeros(0, dtype=np.int64), np.zeros(0)


@njit(**_JIT)
def _kernel(q, feasible, G, family, mode, M, robot, fixed_hit, out, err, stop_first):
    """Verdicts of configurations ``q`` for the obstacle ``family`` (see :func:`_make_kernel`)."""
    if family == 0:
        return _kernel_sphere(q, feasible, G, mode, M, robot, fixed_hit, out, err, stop_first,
                              _NO_STATES, _NO_MOTION, _NO_MOTION)
    if family == 1:
        return _kernel_box(q, feasible, G, mode, M, robot, fixed_hit, out, err, stop_first,
                           _NO_STATES, _NO_MOTION, _NO_MOTION)
    return _kernel_offset(q, feasible, G, mode, M, robot, fixed_hit, out, err, stop_first,
                          _NO_STATES, _NO_MOTION, _NO_MOTION)


@njit(**_JIT)
def _segment_rows(q, feasible, G, family, M, robot, fixed_hit, out, err, sidx, vpair, vlink):
    """The states ``q`` of one segment (mode ``_IN_COLLISION``, up to the first colliding
    one) with their certified motion (:func:`_make_kernel`; ``sidx`` empty: none)."""
    if family == 0:
        return _certified_sphere(q, feasible, G, _IN_COLLISION, M, robot, fixed_hit, out, err, True,
                                 sidx, vpair, vlink)
    if family == 1:
        return _certified_box(q, feasible, G, _IN_COLLISION, M, robot, fixed_hit, out, err, True,
                              sidx, vpair, vlink)
    return _certified_offset(q, feasible, G, _IN_COLLISION, M, robot, fixed_hit, out, err, True,
                             sidx, vpair, vlink)


@njit(**_JIT)
def _seg_workspace(M, rows, D):
    """Scratch of :func:`_segments_ws` for segments of up to ``rows`` states (states,
    feasibility, verdicts, order, certified motion), allocated once by a caller checking
    many segments."""
    J, NP, L = M[22].shape[0], M[31].shape[0], M[32].shape[0]
    return (np.empty((rows, D)), np.empty(rows, dtype=np.bool_),
            np.zeros((rows, 1), dtype=np.bool_), np.empty(rows, dtype=np.int64),
            np.zeros(rows, dtype=np.bool_), np.empty(rows, dtype=np.int64), np.empty(J),
            np.empty(NP), np.empty(L))


@njit(inline="always", **_JIT)
def _seg_workspace_stack(M, rows, D):
    """:func:`_seg_workspace` in the frame of the function it is inlined into
    (:mod:`nscdf._stack`: only at a function's top level, never in a loop)."""
    J, NP, L = M[22].shape[0], M[31].shape[0], M[32].shape[0]
    return (zeros2(rows, D, np.float64), empty1(rows, np.bool_), zeros2(rows, 1, np.bool_),
            empty1(rows, np.int64), zeros1(rows, np.bool_), empty1(rows, np.int64),
            empty1(J, np.float64), empty1(NP, np.float64), empty1(L, np.float64))


@njit(**_JIT)
def _segments_kernel(A, Bq, res, first_only, fmask, flo, fhi, G, family, M, robot, fixed_hit, err, free):
    """``free[k]``: every state of segment ``A[k] -> Bq[k]`` at ``t = i / m``, ``i = 0..m``,
    ``m = max(1, ceil(|b - a| / res))`` (the states of ``densify``, the last one ``b``
    exactly) is collision-free. The states are made here and checked coarse to fine, the
    two ends last; each segment stops at its first colliding state; with ``first_only`` the
    segments after the first free one are not checked. Kinematic feasibility: URDF joints ``fmask`` inside
    ``[flo, fhi]``.

    The states of a segment go to the kernel with its certified motion (:func:`_certify`):
    the joint values change by ``|Aq (b - a)|`` per unit of ``t``, so the bounds of
    :func:`nscdf.collision.bounds.motion_coefficients` (``M[31]``, ``M[32]``) give each
    unit's motion (none when an obstacle touches a link that never moves: every state
    collides)."""
    S, D = A.shape
    rows = 2
    for k in range(S):
        L2 = 0.0
        for d in range(D):
            L2 += (Bq[k, d] - A[k, d]) ** 2
        rows = max(rows, max(1, math.ceil(math.sqrt(L2) / res)) + 1)
    _segments_ws(A, Bq, res, first_only, fmask, flo, fhi, G, family, M, robot, fixed_hit, err, free,
                 _seg_workspace_stack(M, rows, D))


@njit(cache=True, nogil=True)
def _segments_bound(A, Bq, first_only, bound):
    """:func:`_segments_kernel` with one world's arguments boxed once
    (:func:`nscdf._boxed.box_borrowed` of :meth:`CompiledChecker.kernel_bundle`'s tuple; from
    Python, typing and unboxing the 33 arrays of a model tuple on every call took about
    11 us): ``(code, free)``, code 0 checked, 1 a row outside the limits with the
    checker's tolerance or of another dimension (not checked), 2 the kernel's error flag
    set."""
    res, fmask, flo, fhi, G, family, M, robot, fixed_hit, err, lo, hi = bound.args
    free = np.zeros(A.shape[0], dtype=np.bool_)
    if A.shape[1] != lo.shape[0] or not _rows_inside(A, Bq, lo, hi):
        return 1, free
    _segments_kernel(A, Bq, res, first_only, fmask, flo, fhi, G, family, M, robot, fixed_hit,
                     err, free)
    return (2 if err[0] else 0), free


def _plain_rows(x) -> bool:
    """Whether ``x`` has the exact type of :func:`_segments_bound`'s entry point: a 2-D
    float64 array, C-contiguous, aligned and writeable."""
    if type(x) is not np.ndarray or x.dtype != np.float64 or x.ndim != 2:
        return False
    f = x.flags
    return f.c_contiguous and f.aligned and f.writeable


@njit(**_JIT)
def _segments_ws(A, Bq, res, first_only, fmask, flo, fhi, G, family, M, robot, fixed_hit, err, free, sw):
    """:func:`_segments_kernel` with its scratch ``sw`` (:func:`_seg_workspace`; a segment
    with more states than it holds gets its own)."""
    S, D = A.shape
    Aq, cq = M[22], M[23]
    mpair, mlink = M[31], M[32]
    J = Aq.shape[0]
    ca = True
    for n in range(fixed_hit.shape[0]):
        if fixed_hit[n]:
            ca = False
    for k in range(S):
        L2 = 0.0
        for d in range(D):
            L2 += (Bq[k, d] - A[k, d]) ** 2
        m = max(1, math.ceil(math.sqrt(L2) / res))
        if m + 1 > sw[0].shape[0]:
            sw = _seg_workspace(M, m + 1, D)
        buf, feas, out, order, seen, sidx, dj, vpair, vlink = sw
        if ca:
            for j in range(J):
                v = 0.0
                for d in range(D):
                    v += Aq[j, d] * (Bq[k, d] - A[k, d])
                dj[j] = abs(v)
            for u in range(mpair.shape[0]):
                v = 0.0
                for j in range(J):
                    v += mpair[u, j] * dj[j]
                vpair[u] = v
            for u in range(mlink.shape[0]):
                v = 0.0
                for j in range(J):
                    v += mlink[u, j] * dj[j]
                vlink[u] = v
        # coarse to fine (halves, quarters, ...; both ends last: they are usually path
        # vertices, known to be free): the same states, but a colliding segment usually
        # shows it within the first few (the ends last: hybrid shortcuts 2-4 % faster)
        step = 1
        while step * 2 <= m:
            step *= 2
        seen[: m + 1] = False
        seen[0] = seen[m] = True
        n = 0
        while step >= 1:
            for i in range(step, m, step):
                if not seen[i]:
                    seen[i] = True
                    order[n] = i
                    n += 1
            step //= 2
        order[n], order[n + 1] = 0, m
        for r in range(m + 1):
            i = order[r]
            t = i / m
            sidx[r] = i
            for d in range(D):
                buf[r, d] = Bq[k, d] if i == m else A[k, d] + t * (Bq[k, d] - A[k, d])
            ok = True
            for j in range(J):
                if fmask[j]:
                    v = cq[j]
                    for d in range(D):
                        v += Aq[j, d] * buf[r, d]
                    if v < flo[j] or v > fhi[j]:
                        ok = False
            feas[r] = ok
        hit = _segment_rows(buf[: m + 1], feas[: m + 1], G, family, M, robot, fixed_hit,
                            out[: m + 1], err, sidx[: m + 1] if ca else sidx[:0], vpair, vlink)
        free[k] = hit < 0
        if first_only and free[k]:
            return


@njit(**_JIT)
def _rows_inside(a, b, lo, hi):
    """Whether every row of ``a`` and ``b`` (same shape, (S, D)) lies in ``[lo, hi]`` (NaN
    fails)."""
    for k in range(a.shape[0]):
        for d in range(a.shape[1]):
            if not (lo[d] <= a[k, d] <= hi[d] and lo[d] <= b[k, d] <= hi[d]):
                return False
    return True


@njit(**_JIT)
def _shortcut_kernel(P, res, fmask, flo, fhi, G, family, M, robot, fixed_hit, err, keep):
    """:func:`nscdf.plan.result.greedy_shortcut` of the polyline ``P`` (n, D) in the kernel: from each kept
    vertex ``i`` the furthest later vertex ``j >= i + 2`` whose segment
    :func:`_segments_kernel` proves free (candidates furthest first, the check ends at the
    first free one), else ``i + 1``.
    Writes the kept indices to ``keep`` (first 0, last n - 1) and returns ``(number kept,
    segments checked)``; stops early if ``err`` is set."""
    n, D = P.shape
    keep[0] = 0
    nk, checked, i = 1, 0, 0
    total = 0.0  # no candidate segment is longer than the path
    for k in range(n - 1):
        L2 = 0.0
        for d in range(D):
            L2 += (P[k + 1, d] - P[k, d]) ** 2
        total += math.sqrt(L2)
    sw = _seg_workspace_stack(M, math.ceil(total / res) + 2, D)
    A = np.empty((max(n - 2, 1), D))
    B = np.empty((max(n - 2, 1), D))
    free = np.zeros(max(n - 2, 1), dtype=np.bool_)
    while i < n - 2:
        cnt = n - 2 - i  # candidates j = n - 1, n - 2, ..., i + 2
        for r in range(cnt):
            for d in range(D):
                A[r, d] = P[i, d]
                B[r, d] = P[n - 1 - r, d]
            free[r] = False
        _segments_ws(A[:cnt], B[:cnt], res, True, fmask, flo, fhi, G, family, M, robot,
                     fixed_hit, err, free[:cnt], sw)
        if err[0]:
            return nk, checked
        nxt, used = i + 1, cnt
        for r in range(cnt):
            if free[r]:
                nxt, used = n - 1 - r, r + 1
                break
        checked += used
        i = nxt
        keep[nk] = i
        nk += 1
    if keep[nk - 1] != n - 1:
        keep[nk] = n - 1
        nk += 1
    return nk, checked


# -------------------------------------------------------------------------- class
class CompiledChecker:
    """Fused, compiled verdicts of one system (same geometry and pairs as the other checkers).

    Methods take ``q`` of shape (B, D) or (D,) in planned coordinates, validated like the
    exact checker's. Batches larger than a chunk run on ``n_threads`` threads (default:
    all cores, at most 8); ``n_threads=1`` keeps every call on the calling thread.
    """

    def __init__(self, system: System, n_threads: int | None = None) -> None:
        self.system = system
        self.n_threads = n_threads or min(os.cpu_count() or 1, 8)
        m = system.model
        order = m._order  # joints in topological order
        jpar = np.array([m.link_index[j.parent] for j in order], dtype=np.int64)
        jchild = np.array([m.link_index[j.child] for j in order], dtype=np.int64)
        try:
            jtype = np.array([_JOINT[j.type] for j in order], dtype=np.int64)
        except KeyError as exc:
            raise NotImplementedError(f"{system.id}: joint type {exc.args[0]!r} is not supported") from None
        jR = np.array([j.origin[:3, :3] for j in order], dtype=float).reshape(-1, 3, 3)
        jT = np.array([j.origin[:3, 3] for j in order], dtype=float).reshape(-1, 3)
        jax = np.array([j.axis for j in order], dtype=float).reshape(-1, 3)
        jq = np.array([m.joint_index.get(j.name, -1) for j in order], dtype=np.int64)
        Aq, cq = self._affine_urdf_map(system)
        for k in range(len(order)):  # joints held constant by the system (sc3's a_j3, wd's
            # A4 and A6, mr's base offset, set to 0 here): folded into the fixed origin
            if jtype[k] == 0 or np.any(Aq[jq[k]]):
                continue
            x = cq[jq[k]]
            if jtype[k] == 1:
                jR[k] = jR[k] @ _axis_angle(jax[k], np.array([x]))[0]
            else:
                jT[k] = jT[k] + x * (jR[k] @ jax[k])
            jtype[k] = 0
        jkind = jtype.copy()  # 0 fixed or held constant, 1 revolute, 2 prismatic
        for k in range(len(order)):  # an unrotated origin: _fk copies the parent's rotation
            if np.array_equal(jR[k], np.eye(3)):  # (every wd joint: FK 338 -> 292 ns)
                jtype[k] += 3
            unit = np.flatnonzero(np.abs(jax[k]) == 1.0)  # a revolute joint about x, y or z
            if jtype[k] % 3 == 1 and len(unit) == 1 and np.count_nonzero(jax[k]) == 1:
                jtype[k] += 6 * (int(unit[0]) + 1)
        # primitives grouped by link, so a link's primitives are a contiguous range
        L = len(m.links)
        prims = sorted(range(len(m.primitives)), key=lambda i: m.link_index[m.primitives[i].link])
        lps, lpe = np.zeros(L, dtype=np.int64), np.zeros(L, dtype=np.int64)
        lc, lrad = np.zeros((L, 3)), np.zeros(L)
        pk, pl = [], []
        pR, pT, psz, pbound = [], [], [], []
        for pos, i in enumerate(prims):
            pr = m.primitives[i]
            lk = m.link_index[pr.link]
            if pos == 0 or pl[-1] != lk:
                lps[lk] = pos
            lpe[lk] = pos + 1
            pk.append(_KIND[pr.kind])
            pl.append(lk)
            pR.append(pr.origin[:3, :3])
            pT.append(pr.origin[:3, 3])
            if pr.kind == "sphere":
                psz.append([pr.size[0], 0.0, 0.0])
            elif pr.kind == "cylinder":
                psz.append([pr.size[0], pr.size[1] / 2.0, 0.0])
            else:
                psz.append([s / 2.0 for s in pr.size])
            pbound.append(pr.bounding_radius)
        pT_arr = np.array(pT, dtype=float).reshape(-1, 3)
        pbound_arr = np.array(pbound, dtype=float)
        for lk in range(L):
            if lpe[lk] > lps[lk]:  # bounding sphere of the link's primitives (link frame)
                c = pT_arr[lps[lk] : lpe[lk]]
                centre = (c.min(0) + c.max(0)) / 2
                lc[lk] = centre
                lrad[lk] = max(np.linalg.norm(c - centre, axis=1) + pbound_arr[lps[lk] : lpe[lk]])
        # bounding capsule of each link (the obstacle cull): start, direction, radius and
        # 1 / |direction|^2 (0 for a ball)
        ce0, ced, crad, cinv = np.zeros((L, 3)), np.zeros((L, 3)), np.zeros(L), np.zeros(L)
        names = {v: k for k, v in m.link_index.items()}
        for lk in range(L):
            if lpe[lk] > lps[lk]:
                e0, e1, crad[lk] = link_capsule([p for p in m.primitives if p.link == names[lk]])
                ce0[lk], ced[lk] = e0, e1 - e0
                dd = float(ced[lk] @ ced[lk])
                cinv[lk] = 1.0 / dd if dd > 0 else 0.0
        # bounding box of each link's primitives in the link frame (centre, half extents):
        # each primitive's own box (a sphere's cube, a cylinder's box) moved to the link frame
        lbc, lbh = np.zeros((L, 3)), np.zeros((L, 3))
        for lk in range(L):
            if lpe[lk] > lps[lk]:
                lo, hi = np.full(3, np.inf), np.full(3, -np.inf)
                for pos in range(lps[lk], lpe[lk]):
                    e = np.array(psz[pos], dtype=float)
                    if pk[pos] == _SPHERE:
                        e = np.full(3, e[0])
                    elif pk[pos] == _CYL:
                        e = np.array([e[0], e[0], e[1]])
                    reach = np.abs(pR[pos]) @ e
                    lo, hi = np.minimum(lo, pT_arr[pos] - reach), np.maximum(hi, pT_arr[pos] + reach)
                lbc[lk], lbh[lk] = (lo + hi) / 2, (hi - lo) / 2
        have = set(m.collision_links())
        if system.family == "offset":
            robot = [m.link_index[n] for n in m.groups["robot_a"] if n in have]
            other = [m.link_index[n] for n in m.groups["robot_b"] if n in have]
        else:
            robot = [m.link_index[n] for n in m.collision_links()]
            other = []
        pairs = m.self_collision_pairs()
        i64 = np.int64
        # certified segment motion: how far each link's volumes (bounding sphere, capsule,
        # box) can move per change of the joint values (bounds.motion_coefficients)
        balls = []  # each link's sphere, capsule ends and box corners (link frame)
        for lk in range(L):
            if lpe[lk] == lps[lk]:
                balls.append((np.zeros((0, 3)), np.zeros(0)))
                continue
            corners = np.array(list(itertools.product((-1.0, 1.0), repeat=3))) * lbh[lk] + lbc[lk]
            balls.append((np.vstack([lc[lk], ce0[lk], ce0[lk] + ced[lk], corners]),
                          np.concatenate([[lrad[lk], crad[lk], crad[lk]], np.zeros(8)])))
        if self._affine:  # the joint values' largest magnitudes over the planned limits
            lo_j = cq + np.minimum(Aq * system.lower, Aq * system.upper).sum(axis=1)
            hi_j = cq + np.maximum(Aq * system.lower, Aq * system.upper).sum(axis=1)
            travel = np.maximum(np.abs(lo_j), np.abs(hi_j))
        else:  # no segment kernel (states go through system.to_urdf): unused
            travel = np.full(len(cq), np.inf)
        mpair, mlink = motion_coefficients(
            jpar, jchild, jkind, jT, jR, jax, jq, travel, balls, m.link_index[m.root],
            np.array([m.link_index[a] for a, _ in pairs], dtype=i64),
            np.array([m.link_index[b] for _, b in pairs], dtype=i64))
        self._model = (
            jpar, jchild, jtype, jR, jT, jax, jq, i64(m.link_index[m.root]), lc, lrad, lps, lpe,
            np.array(pk, dtype=i64), np.array(pl, dtype=i64), np.array(pR, dtype=float).reshape(-1, 3, 3),
            pT_arr, np.array(psz, dtype=float).reshape(-1, 3), pbound_arr,
            np.array(robot, dtype=i64), np.array(other, dtype=i64),
            np.array([m.link_index[a] for a, _ in pairs], dtype=i64),
            np.array([m.link_index[b] for _, b in pairs], dtype=i64),
            Aq, cq, ce0, ced, crad, cinv, lbc, lbh,
            np.array([np.array_equal(r, np.eye(3)) for r in pR], dtype=np.bool_),
            np.ascontiguousarray(mpair), np.ascontiguousarray(mlink),
        )
        self._family = _FAMILY[system.family]
        self._empty_G = np.zeros((0, system.geom_dim))
        # links rigidly attached to the root: their verdict per obstacle is the same at every
        # configuration, so it is computed once per obstacle set (and cached)
        fixed = {m.root}
        changed = True
        while changed:
            changed = False
            for j in m.joints:
                if j.type == "fixed" and j.parent in fixed and j.child not in fixed:
                    fixed.add(j.child)
                    changed = True
        fixed_idx = {m.link_index[n] for n in fixed}
        if system.family == "offset":  # robot b's base moves with the offset: no shortcut
            self._fixed_links = np.zeros(0, dtype=i64)
            self._moving_links = self._model[18]
        else:
            self._fixed_links = np.array([k for k in robot if k in fixed_idx], dtype=i64)
            self._moving_links = np.array([k for k in robot if k not in fixed_idx], dtype=i64)
        self._q_any = self._kernel_input(((system.lower + system.upper) / 2)[None])
        self._fixed_cache: dict[bytes, np.ndarray] = {}
        self._worlds: dict[World, np.ndarray] = {}  # validated worlds (immutable, hashable)
        self._seg_feasibility = self._feasibility_as_limits(system, Aq, cq)

    def _affine_urdf_map(self, system: System) -> tuple[np.ndarray, np.ndarray]:
        """``(A, c)`` with ``to_urdf(q) = q A^T + c`` (every system maps planned to URDF
        joints affinely: copies, constants, wd's A5 = pi/2 - A2 - A3), verified on random
        configurations; ``None`` entries if the map is not affine (then ``_run`` maps in numpy)."""
        D = system.dof
        c = system.to_urdf(np.zeros((1, D)), 0.0)[0]
        A = (system.to_urdf(np.eye(D), 0.0) - c).T
        q = system.sample_uniform(64, np.random.default_rng(0))
        self._affine = bool(np.allclose(q @ A.T + c, system.to_urdf(q, 0.0), rtol=0, atol=1e-12))
        if not self._affine:
            J = len(c)
            return np.eye(J), np.zeros(J)
        return np.ascontiguousarray(A), np.ascontiguousarray(c)

    def _segments_valid_slow(self, a, b, world, resolution, first_only) -> np.ndarray:
        """:meth:`segments_valid` one segment per call (systems whose feasibility or URDF
        map the kernel cannot evaluate)."""
        from nscdf.plan.ompl_adapters import densify

        free = np.zeros(len(a), dtype=np.bool_)
        for k in range(len(a)):
            free[k] = not self.in_collision(densify(np.stack([a[k], b[k]]), resolution), world).any()
            if first_only and free[k]:
                break
        return free

    def _feasibility_as_limits(self, system: System, Aq: np.ndarray, cq: np.ndarray):
        """``(mask, lower, upper)`` such that ``system.feasible(q)`` is "every URDF joint in
        ``mask`` within its URDF limits" (wd: the derived A5), checked on random
        configurations and on configurations pushed onto each limit; ``None`` if no such
        test matches (then :meth:`segments_valid` is unavailable)."""
        if not self._affine:
            return None
        m = system.model
        lo, hi = m.lower.astype(float), m.upper.astype(float)
        unit = (np.count_nonzero(Aq, axis=1) == 1) & (np.abs(Aq).max(axis=1) == 1.0) & (cq == 0.0)
        mask = ~unit  # derived or constant joints; copies of a planned joint stay in limits
        rng = np.random.default_rng(0)
        q = system.sample_uniform(4000, rng)
        jv = q @ Aq.T + cq
        want = system.feasible(q)
        got = np.all((jv[:, mask] >= lo[mask]) & (jv[:, mask] <= hi[mask]), axis=1)
        if not np.array_equal(got, want):
            return None
        return mask, lo, hi

    # ---------------------------------------------------------------- plumbing
    def _check_G(self, G) -> np.ndarray:
        return np.ascontiguousarray(check_obstacle_vectors(self.system, G))

    def _fixed_hit(self, G: np.ndarray, err: np.ndarray) -> np.ndarray:
        """(N,) obstacles touching a link that never moves (cached per obstacle set)."""
        if len(self._fixed_links) == 0 or len(G) == 0:
            return np.zeros(len(G), dtype=np.bool_)
        key = G.tobytes()
        hit = self._fixed_cache.get(key)
        if hit is None:
            out = np.zeros((1, len(G)), dtype=np.bool_)
            no = np.zeros(len(G), dtype=np.bool_)
            _kernel(self._q_any, np.ones(1, dtype=np.bool_), G, self._family, _PER_OBSTACLE,
                    self._model, self._fixed_links, no, out, err, False)
            hit = out[0]
            if len(self._fixed_cache) >= 64:
                self._fixed_cache.clear()
            self._fixed_cache[key] = hit
        return hit

    def _raise_on(self, err: np.ndarray) -> None:
        if err[0]:
            raise NotImplementedError(
                f"{self.system.id}: the compiled checker supports cylinder-cylinder and "
                "cylinder-box pairs only with the cylinder axis (and one box axis) along world z"
            )

    def _kernel_input(self, q: np.ndarray) -> np.ndarray:
        if self._affine:
            return np.ascontiguousarray(q, dtype=float)
        return np.ascontiguousarray(self.system.to_urdf(q, 0.0), dtype=float)

    def _run(self, q: np.ndarray, G: np.ndarray, mode: int) -> np.ndarray:
        s = self.system
        jv = self._kernel_input(q)
        feasible = np.ones(len(q), dtype=np.bool_) if s._feasible is None else s.feasible(q)
        B = len(q)
        out = np.zeros((B, len(G) if mode == _PER_OBSTACLE else 1), dtype=np.bool_)
        err = np.zeros(1, dtype=np.int64)
        fam, M, links = self._family, self._model, self._moving_links
        fixed = self._fixed_hit(G, err) if mode != _SELF else np.zeros(0, dtype=np.bool_)
        if B <= _CHUNK or self.n_threads == 1:
            _kernel(jv, feasible, G, fam, mode, M, links, fixed, out, err, False)
        else:
            step = max(256, min(_CHUNK, -(-B // (4 * self.n_threads))))

            def run(a: int) -> None:
                _kernel(jv[a : a + step], feasible[a : a + step], G, fam, mode, M, links, fixed,
                        out[a : a + step], err, False)

            list(_pool(self.n_threads).map(run, range(0, B, step)))
        self._raise_on(err)
        return out

    # ---------------------------------------------------------------- queries
    def in_collision(self, q, world: World) -> np.ndarray:
        """(B, D) -> (B,): obstacle hit, self-collision or kinematic infeasibility."""
        return self._run(self.system.check_q(q), self._world_G(world), _IN_COLLISION)[:, 0]

    def _world_G(self, world: World) -> np.ndarray:
        """The validated obstacle matrix of a world (cached per world)."""
        G = self._worlds.get(world) if isinstance(world, World) else None
        if G is None:
            self.system.check_world(world)
            G = world.geometry(self.system.family)
            G = self._check_G(G) if len(G) else self._empty_G
            if len(self._worlds) >= 64:
                self._worlds.clear()
            self._worlds[world] = G
        return G

    def segments_valid(self, a, b, world: World, resolution: float, first_only: bool = False) -> np.ndarray:
        """(S,) True where the straight segment ``a[k] -> b[k]`` is collision-free at the
        states of :func:`nscdf.plan.ompl_adapters.densify` (``t = i / m``, ``i = 0..m``,
        ``m = max(1, ceil(|b - a| / resolution))``). Each segment stops at its first
        colliding state. With ``first_only``, segments are checked in order and the check
        ends at the first free one (later entries stay False).

        Args:
            a, b: (S, D) segment ends inside the joint limits.
            world: the world.
            resolution: largest distance between checked states (planned units).
        """
        a, b = self.system.check_q(a, "a"), self.system.check_q(b, "b")
        if a.shape != b.shape:
            raise ValueError(f"a and b must have the same shape, got {a.shape} and {b.shape}")
        if not (resolution > 0 and math.isfinite(resolution)):
            raise ValueError(f"resolution must be a positive finite number, got {resolution}")
        G = self._world_G(world)
        free = np.zeros(len(a), dtype=np.bool_)
        err = np.zeros(1, dtype=np.int64)
        fixed = self._fixed_hit(G, err)
        if self._seg_feasibility is None:  # states must go through system.to_urdf/feasible
            return self._segments_valid_slow(a, b, world, resolution, first_only)
        fmask, flo, fhi = self._seg_feasibility
        _segments_kernel(a, b, float(resolution), bool(first_only), fmask, flo, fhi, G, self._family,
                         self._model, self._moving_links, fixed, err, free)
        self._raise_on(err)
        return free

    def _bound_world(self, world: World, resolution: float):
        """The kernels' world arguments of a bound validator: ``(G, err, fixed_hit,
        feasibility, limits with tolerance, resolution)``, or None when states must go
        through ``system.to_urdf`` (no compiled segment form)."""
        if not (resolution > 0 and math.isfinite(resolution)):
            raise ValueError(f"resolution must be a positive finite number, got {resolution}")
        if self._seg_feasibility is None:
            return None
        G = self._world_G(world)
        err = np.zeros(1, dtype=np.int64)
        return (G, err, self._fixed_hit(G, err), self._seg_feasibility, self.system._limits_tol,
                float(resolution))

    def kernel_bundle(self, world: World, resolution: float) -> tuple | None:
        """The segment and shortcut kernels' arguments for one world and resolution, for a
        planner calling them from its own compiled code (:mod:`nscdf.plan._fused`):
        ``(resolution, fmask, flo, fhi, G, family, model, moving links, fixed hits, err,
        lower, upper)`` (the last two the joint limits with the checker's tolerance: rows
        outside them must go through :meth:`segments_valid`; ``err[0]`` set after a call:
        :meth:`segments_valid` raises), or None without a compiled segment form."""
        bound = self._bound_world(world, resolution)
        if bound is None:
            return None
        G, err, fixed, (fmask, flo, fhi), (lo, hi), res = bound
        return (res, fmask, flo, fhi, G, self._family, self._model, self._moving_links, fixed,
                err, lo, hi)

    def segments_validator(self, world: World, resolution: float):
        """:meth:`segments_valid` for one world and resolution, with the kernel's world
        arguments bound: ``f(a, b, first_only=False) -> (S,) bool``. For callers checking a
        few short segments per call (a planner's query links), where validation and set-up
        cost more than the states; inputs are still checked (in one compiled pass; anything
        unusual goes through :meth:`segments_valid`, which names the problem)."""
        bound = self._bound_world(world, resolution)
        if bound is None:
            return lambda a, b, first_only=False: self.segments_valid(a, b, world, resolution, first_only)
        G, err, fixed, (fmask, flo, fhi), (lo, hi), res = bound
        boxed = box_borrowed((res, fmask, flo, fhi, G, self._family, self._model,
                              self._moving_links, fixed, err, lo, hi))
        entry = []  # the compiled overload's entry point (past numba's dispatch), once known

        def valid(a, b, first_only: bool = False) -> np.ndarray:
            if not (_plain_rows(a) and _plain_rows(b) and a.shape == b.shape):
                return self.segments_valid(a, b, world, resolution, first_only)
            args = (a, b, bool(first_only), boxed)
            if entry:
                code, free = entry[0](*args)
            else:
                code, free = _segments_bound(*args)
                e = compiled_entry(_segments_bound, args)
                if e is not None:
                    entry.append(e)
            if code == 1:  # outside the limits or of another dimension: named there
                return self.segments_valid(a, b, world, resolution, first_only)
            if code == 2:
                self._raise_on(err)
            return free

        return valid

    def shortcut(self, path, world: World, resolution: float) -> tuple[np.ndarray, int]:
        """Greedy shortcuts of a polyline in one call: from each kept vertex, the furthest
        later vertex whose straight segment is free at the states of :meth:`segments_valid`
        (candidates furthest first, each check ending at the first free one), else the next
        vertex. The same result as :func:`nscdf.plan.result.greedy_shortcut` over :meth:`segments_valid` with
        ``first_only``, without a Python call per kept vertex.

        Args:
            path: (n, D) vertices inside the joint limits.
            world: the world.
            resolution: largest distance between checked states (planned units).

        Returns:
            ``(kept vertex indices, increasing, first 0 and last n - 1; segments checked)``.
        """
        P = np.ascontiguousarray(self.system.check_q(path, "path"), dtype=float)
        if not (resolution > 0 and math.isfinite(resolution)):
            raise ValueError(f"resolution must be a positive finite number, got {resolution}")
        n = len(P)
        if n < 3:
            return np.arange(n, dtype=np.int64), 0
        if self._seg_feasibility is None:  # states go through system.to_urdf: Python loop
            from nscdf.plan.result import greedy_shortcut

            return greedy_shortcut(P, lambda a, b: self.segments_valid(a, b, world, resolution,
                                                                        first_only=True))
        G = self._world_G(world)
        err = np.zeros(1, dtype=np.int64)
        fixed = self._fixed_hit(G, err)
        fmask, flo, fhi = self._seg_feasibility
        keep = np.empty(n, dtype=np.int64)
        nk, checked = _shortcut_kernel(P, float(resolution), fmask, flo, fhi, G, self._family,
                                       self._model, self._moving_links, fixed, err, keep)
        self._raise_on(err)
        return keep[:nk], int(checked)

    def shortcut_validator(self, world: World, resolution: float):
        """:meth:`shortcut` for one world and resolution with the kernel's world arguments
        bound: ``f(path) -> (kept indices, segments checked)``, for a planner shortening a
        few short paths per query. Inputs are still checked (one compiled pass; anything
        unusual goes through :meth:`shortcut`, which names the problem)."""
        bound = self._bound_world(world, resolution)
        if bound is None:
            return lambda path: self.shortcut(path, world, resolution)
        G, err, fixed, (fmask, flo, fhi), (lo, hi), res = bound
        dof, family, model, moving = self.system.dof, self._family, self._model, self._moving_links

        def short(path) -> tuple[np.ndarray, int]:
            if (type(path) is not np.ndarray or path.dtype != np.float64 or path.ndim != 2
                    or path.shape[1] != dof or not path.flags.c_contiguous
                    or not _rows_inside(path, path, lo, hi)):
                return self.shortcut(path, world, resolution)
            n = len(path)
            if n < 3:
                return np.arange(n, dtype=np.int64), 0
            keep = np.empty(n, dtype=np.int64)
            nk, checked = _shortcut_kernel(path, res, fmask, flo, fhi, G, family, model, moving,
                                           fixed, err, keep)
            self._raise_on(err)
            return keep[:nk], int(checked)

        return short

    def collide_self(self, q) -> np.ndarray:
        """(B, D) -> (B,) self-collision or kinematic infeasibility."""
        q = self.system.check_q(q)
        return self._run(q, self._empty_G, _SELF)[:, 0]

    def collide_obstacles(self, q, G) -> np.ndarray:
        """(B, D) x (N, G) -> (B, N) verdicts, one obstacle at a time (no self-collision)."""
        q = self.system.check_q(q)
        return self._run(q, self._check_G(G), _PER_OBSTACLE)

    def validity(self, world: World):
        """A validity function ``q (B, D) -> (B,) collision-free`` in ``world``."""
        self.system.check_world(world)
        return lambda q: ~self.in_collision(q, world)
