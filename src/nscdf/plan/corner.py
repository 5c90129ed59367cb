"""PBRM*'s corner cuts (:func:`nscdf.plan.result.corner_cut`) by the compiled checker in
one call: :func:`corner_cut_validator` binds a :class:`~nscdf.collision.CompiledChecker` and a
world, and the kernel checks each cut segment with the checker's segment kernel (the states
of :meth:`~nscdf.collision.CompiledChecker.segments_valid`: coarse to fine, stopping at the
first colliding one). The result is the same as :func:`~nscdf.plan.result.corner_cut` over
``segments_valid`` with the same ``resolution`` (the same arithmetic in the same order;
tested); the one-call query
(:mod:`nscdf.plan._fused`) calls the same kernel.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from nscdf._stack import zeros1, zeros2
from nscdf.collision.compiled import _rows_inside, _seg_workspace_stack, _segments_ws
from nscdf.plan.result import check_corner_cut, corner_cut

__all__ = ["compiled_corner_cut", "corner_cut_validator"]


@njit(cache=True, nogil=True)
def _corner_cut_kernel(P, passes, frac, min_excess, full, res, fmask, flo, fhi, G, family, M,
                       robot, fixed_hit, err):
    """:func:`nscdf.plan.result.corner_cut` of the polyline ``P`` (n, D) in compiled code
    with ``resolution=res`` (cut points on the segments' states), each cut segment checked
    by the compiled checker's segment kernel (its world arguments from
    :meth:`~nscdf.collision.CompiledChecker.kernel_bundle`). Returns ``(path, segments
    checked)``; stops early if ``err`` is set."""
    n, D = P.shape
    cur = P.copy()
    checked = 0
    A = zeros2(1, D, np.float64)  # scratch on the stack (nscdf._stack)
    B = zeros2(1, D, np.float64)
    free = zeros1(1, np.bool_)
    longest = 0.0  # a cut joins two of the path's segments: at most twice the longest
    for i in range(n - 1):
        L2 = 0.0
        for d in range(D):
            L2 += (P[i + 1, d] - P[i, d]) ** 2
        longest = max(longest, math.sqrt(L2))
    sw = _seg_workspace_stack(M, math.ceil(2.0 * longest / res) + 2, D)
    for _ in range(passes):
        if n < 3:
            break
        out = np.empty((2 * n - 2, D))
        out[0] = cur[0]
        no, cut = 1, False
        for i in range(1, n - 1):
            luv = lvw = luw = 0.0
            for d in range(D):
                luv += (out[no - 1, d] - cur[i, d]) ** 2
                lvw += (cur[i + 1, d] - cur[i, d]) ** 2
                luw += (cur[i + 1, d] - out[no - 1, d]) ** 2
            luv, lvw, luw = math.sqrt(luv), math.sqrt(lvw), math.sqrt(luw)
            if luv <= 0.0 or lvw <= 0.0 or luw <= 0.0 or luv + lvw - luw <= min_excess * luw:
                out[no] = cur[i]
                no += 1
                continue
            done = False
            m_uv, m_vw = max(1, math.ceil(luv / res)), max(1, math.ceil(lvw / res))
            for k in range(0 if full else 1, 3):  # the whole corner (full), a cut, half of it
                step = (1.0 if k == 0 else (frac if k == 1 else 0.5 * frac)) * max(luv, lvw)
                fa, fb = min(1.0, step / luv), min(1.0, step / lvw)
                # the nearest states of the two segments at the resolution (result._grid_point)
                ia = min(max(math.floor((1.0 - fa) * m_uv + 0.5), 0), m_uv - 1)
                ib = min(max(math.floor(fb * m_vw + 0.5), 1), m_vw)
                ta, tb = ia / m_uv, ib / m_vw
                fa = 1.0 if ia == 0 else 1.0 - ta
                fb = 1.0 if ib == m_vw else tb
                for d in range(D):
                    u_d, v_d, w_d = out[no - 1, d], cur[i, d], cur[i + 1, d]
                    A[0, d] = u_d if ia == 0 else u_d + ta * (v_d - u_d)
                    B[0, d] = w_d if ib == m_vw else v_d + tb * (w_d - v_d)
                free[0] = False
                _segments_ws(A, B, res, True, fmask, flo, fhi, G, family, M, robot,
                             fixed_hit, err, free, sw)
                checked += 1
                if err[0]:
                    return cur[:n], checked
                if free[0]:
                    if fa < 1.0:
                        out[no] = A[0]
                        no += 1
                    if fb < 1.0:
                        out[no] = B[0]
                        no += 1
                    cut = done = True
                    break
            if not done:
                out[no] = cur[i]
                no += 1
        out[no] = cur[n - 1]
        no += 1
        cur, n = out[:no], no
        if not cut:
            break
    return cur[:n], checked


def corner_cut_validator(checker, world, resolution: float):
    """:func:`~nscdf.plan.result.corner_cut` by ``checker`` (a
    :class:`~nscdf.collision.CompiledChecker`) for one world and resolution, in one compiled
    call: ``f(path, passes, fraction, min_excess, full=False) -> (path, segments checked)``, for a
    planner refining one path per query. The settings are the caller's to validate once
    (:func:`~nscdf.plan.result.check_corner_cut`). A path the kernel does not take (not a
    C-ordered float64 (n, D) array inside the joint limits, or a system without a compiled
    segment form) goes through :meth:`~nscdf.collision.CompiledChecker.segments_valid`
    segment by segment, which names a bad input."""
    if not (resolution > 0 and math.isfinite(resolution)):
        raise ValueError(f"resolution must be a positive finite number, got {resolution}")
    system = checker.system
    bundle = checker.kernel_bundle(world, resolution)

    def slow(path, passes, fraction, min_excess, full=False):
        P = np.ascontiguousarray(system.check_q(path, "path"), dtype=float)
        return corner_cut(P, lambda a, b: checker.segments_valid(a, b, world, resolution, True),
                          passes, fraction, min_excess, full, resolution)

    if bundle is None:
        return slow
    res, fmask, flo, fhi, G, family, model, moving, fixed, err, lo, hi = bundle
    dof = system.dof

    def cut(path, passes, fraction, min_excess, full=False) -> tuple[np.ndarray, int]:
        if (type(path) is not np.ndarray or path.dtype != np.float64 or path.ndim != 2
                or path.shape[1] != dof or not path.flags.c_contiguous
                or not _rows_inside(path, path, lo, hi)):
            return slow(path, passes, fraction, min_excess, full)
        out, checked = _corner_cut_kernel(path, passes, fraction, min_excess, bool(full), res,
                                          fmask, flo, fhi, G, family, model, moving, fixed, err)
        if err[0]:  # a pair the kernel does not handle: the checker's own call names it
            err[0] = 0
            return slow(path, passes, fraction, min_excess, full)
        return out, int(checked)

    return cut


def compiled_corner_cut(checker, path, world, resolution: float, passes: int, fraction: float,
                        min_excess: float, full: bool = False) -> tuple[np.ndarray, int]:
    """One call of :func:`corner_cut_validator` with its settings validated
    (:func:`~nscdf.plan.result.check_corner_cut`)."""
    args = check_corner_cut(passes, fraction, min_excess, full)
    return corner_cut_validator(checker, world, resolution)(path, *args)
