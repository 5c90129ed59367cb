"""A PBRM / PBRM* query in one compiled call: the learned field's numba kernels, the
compiled checker's segment and shortcut kernels and the planner's own kernels, composed
in the order of :meth:`nscdf.plan.PBRMPlanner._plan`.

The query's steps were already compiled one by one; between them the planner spent about a
third of a warm query in Python (argument checks, array assembly, a dozen dispatches at
1-3 us each; sc3, quick-scale field). :func:`fused_query` answers the common case, the
lazy all-pairs search with every end linked by the field or by one checked segment,
with the same arithmetic in the same order, so the result (path, corridor, collision-check
count) is the planner's, bit for bit; so is the failure when the roadmap keeps the linked
ends apart (code 2). Anything else (an end the field and the nearest checked segments
cannot link, a corridor run that needs the conic program, an unusual input) returns code 1
before anything is reported, and the planner answers the query op by op from the start.

Phase times are read inside the call from the monotonic clock that ``time.perf_counter``
reads on Linux (libc's ``clock_gettime``, its address passed in as an integer so that the
compiled code can be cached; a first-class function argument cost 16 us per call to type):
the phases of :class:`~nscdf.plan.PlanResult` keep their meaning.
"""

from __future__ import annotations

import ctypes
import math
import time

import numpy as np
from llvmlite import ir
from numba import njit, types
from numba.extending import intrinsic

from nscdf._boxed import ArgsBox, box_borrowed
from nscdf._stack import empty1, zeros1, zeros2
from nscdf.collision.compiled import _rows_inside, _segments_kernel, _shortcut_kernel
from nscdf.learn.field import _nb_chains, _nb_connect, _nb_lazy_links
from nscdf.plan._kernels import (
    best_pair,
    checked_runs,
    corridor_of,
    optimise_corridor,
    polyline_length,
    predecessor_path,
    surface_targets,
)
from nscdf.plan.corner import _corner_cut_kernel

FALLBACK = 1  # the code of a query the planner answers op by op
NO_PATH = 2  # linked ends that the roadmap keeps apart (times: start, connect, search)
BAD_INPUT = 3  # a start or goal of the wrong shape, not finite or outside the limits
GROW = 4  # the caller's buffer cannot hold the answer (:func:`fused_query_into`)


@intrinsic
def _clock_gettime(typingctx, address, clock_id, timespec):
    """``clock_gettime(clock_id, timespec)`` through the function pointer ``address`` (an
    int64: the compiled code stays cacheable, the address is the process's own)."""
    sig = types.int32(types.int64, types.int64, types.uint64)

    def codegen(context, builder, signature, args):
        addr, cid, ptr = args
        fnty = ir.FunctionType(ir.IntType(32), [ir.IntType(32), ir.IntType(8).as_pointer()])
        fn = builder.inttoptr(addr, fnty.as_pointer())
        return builder.call(fn, [builder.trunc(cid, ir.IntType(32)),
                                 builder.inttoptr(ptr, ir.IntType(8).as_pointer())])

    return sig, codegen


def monotonic_clock() -> tuple[int, np.ndarray, int] | None:
    """``(address of libc's clock_gettime, timespec buffer, clock id)`` for
    :func:`fused_query`, or None where that function or ``time.perf_counter``'s clock is
    not available (the planner then answers op by op)."""
    clock_id = getattr(time, "CLOCK_MONOTONIC", None)
    if (clock_id is None or ctypes.sizeof(ctypes.c_long) != 8  # timespec: two int64
            or time.get_clock_info("perf_counter").implementation != "clock_gettime(CLOCK_MONOTONIC)"):
        return None
    try:
        fn = ctypes.CDLL(None).clock_gettime
    except (OSError, AttributeError):
        return None
    address = ctypes.cast(fn, ctypes.c_void_p).value
    return (int(address), np.zeros(2, dtype=np.int64), int(clock_id)) if address else None


@njit(cache=True, nogil=True, inline="always")
def _now(clock, buf, clock_id):
    """Seconds on the clock of ``time.perf_counter``."""
    _clock_gettime(clock, clock_id, buf.ctypes.data)
    return buf[0] + buf[1] * 1e-9


@njit(cache=True, nogil=True, inline="always")
def _times(t):
    """The five clock readings of :func:`fused_query` as numbers (``t`` is stack memory)."""
    return t[0], t[1], t[2], t[3], t[4]


@njit(cache=True, nogil=True, inline="always")
def _early(code, d, length, n_checks, t):
    """:func:`fused_query`'s result without a path (``code`` not 0)."""
    return code, np.zeros((0, d)), length, np.zeros((0, d)), np.zeros(0), n_checks, _times(t)


#: a planner's fixed arguments of :func:`fused_query` (one tuple, ``args``), held by the
#: compiled side: a call unboxes one object (about 0.6 us) instead of each of the 60 arrays
#: and numbers (about 6 us as one tuple, 15 us as separate arguments); the arrays are
#: shared, not copied (the planner's in-place roadmap repairs stay visible)
FusedStatic = ArgsBox

#: :class:`FusedStatic` of the tuple ``args`` (see :func:`fused_query`)
make_static = box_borrowed


@njit(cache=True, nogil=True)
def fused_query(start, goal, checked, star, static):
    """One PBRM (``star`` False) or PBRM* query, as ``PBRMPlanner._plan`` with lazy links,
    the all-pairs search, the field's compiled connect step, checked hybrid links and
    shortcuts by the compiled checker and the compiled corridor optimisation.

    Args:
        start, goal: (D,) float64 arrays as the user passed them: checked here (shape,
            finite, inside the joint limits; code 3 if not, for the planner to name the
            problem) instead of in Python before the call, which with the argument
            assembly cost 13 us per query with warm caches (wd; docs/design.md).
        checked: both ends hybrid (``checked_ends``).
        static: :class:`FusedStatic` of the planner's fixed arguments, the tuple
            ``(margin, shrink, lens_tol, pull_tol, pull_sweeps, pull_check, pull_relax,
            hybrid_short, corner_passes, corner_fraction, corner_min_excess, corner_full,
            k, tol, entry, ball, segment, eps, max_steps, torch_threshold, step_fraction, chain_eps,
            max_balls, lower, upper, centres, centres_t, radii, alive, table, pred, cover, adj_ptr,
            adj_v, adj_e, edge_alive, chain_ptr, chain_c, chain_r, checker, clock, nets)``:
            PBRM* shortens its checked path pieces (``hybrid_shortcut``) and cuts its
            corners (``corner_cuts`` passes, 0: none; ``corner_full``: a corner is dropped
            first where it can be); neighbours, overlap tolerance,
            ``HYBRID_ENTRY`` and the join codes; sphere tracing and the batch size from which the field's
            wrappers leave numba; ``trace_chains``' defaults; limits, roadmap (with its
            centres transposed, (D, m), for :func:`~nscdf.plan._kernels.ball_scan_into`), all-pairs
            distances and predecessors; the stored chains (``optimise_corridor``); the
            compiled checker's bound world
            (:meth:`nscdf.collision.CompiledChecker.kernel_bundle`); :func:`monotonic_clock`;
            the learned field's networks (``NeuralSCDF.query_kernel_args``); first the
            field's margin and the corridor solver's settings (``pull_sweeps`` 0: no pull).

    Returns:
        ``(code, path, length, corridor centres, corridor radii, collision checks,
        times)``, the times a tuple of five clock readings: code 0 answered (times: start,
        connect, search, optimize and shortcut ends), 1 answer the query op by op, 2 both
        ends linked and no roadmap path between them (the planner's failure unless it
        bridges components online), 3 a bad start or goal (:data:`BAD_INPUT`).
    """
    (margin, shrink, lens_tol, pull_tol, pull_sweeps, pull_check, pull_relax, hybrid_short,
     corner_passes, corner_frac, corner_min, corner_full, k, tol, entry, ball,
     segment, eps, max_steps, torch_threshold, step_fraction, chain_eps, max_balls, lower, upper, centres,
     centres_t, radii, alive, table, pred, cover, adj_ptr, adj_v, adj_e, edge_alive, chain_ptr, chain_c,
     chain_r, checker, clock, nets) = static.args
    res, fmask, flo, fhi, G, family, model, moving, fixed_hit, err, lo_tol, hi_tol = checker
    clock, clock_buf, clock_id = clock
    a1, c1, w21, b21, w31, b31, w41, b41, a2, c2, w22, b22, w32, b32, w42, b42, two, fz = nets
    # the query's own scratch lives on the stack (nscdf._stack: no allocation, no release)
    times = zeros1(5, np.float64)
    times[0] = _now(clock, clock_buf, clock_id)
    d = lower.shape[0]
    m = centres.shape[0]
    if start.shape[0] != d or goal.shape[0] != d:
        return _early(BAD_INPUT, d, 0.0, 0, times)
    ends = zeros2(2, d, np.float64)
    for j in range(d):  # PBRMPlanner._validate: finite, inside the limits (NaN fails)
        xs, xg = start[j], goal[j]
        if not (math.isfinite(xs) and math.isfinite(xg) and lower[j] <= xs <= upper[j]
                and lower[j] <= xg <= upper[j]):
            return _early(BAD_INPUT, d, 0.0, 0, times)
        ends[0, j] = xs
        ends[1, j] = xg
    d_sg = polyline_length(ends)
    if m == 0 or 2 * k >= torch_threshold:
        return _early(FALLBACK, d, 0.0, 0, times)
    fv, r_ends, dist, links, n_links, tried, n_tried, _, _ = _nb_connect(
        ends, lower, upper, centres, centres_t, radii, alive, k, tol, checked, False, margin, eps,
        max_steps, a1, c1, w21, b21, w31, b31, w41, b41, a2, c2, w22, b22, w32, b32, w42, b42,
        two, fz)
    n_checks = 2
    hybrid = zeros1(2, np.bool_)
    r_se = zeros1(2, np.float64)
    for i in range(2):
        hybrid[i] = checked or r_ends[i] <= 0
        r_se[i] = 0.0 if hybrid[i] else max(r_ends[i], 0.0)
    direct = d_sg < r_se[0] + r_se[1] - tol
    bound = d_sg if direct else np.inf
    # ---- links: ball intersections, one checked segment of a hybrid end, lazy traced links
    kmax = max(links.shape[1], tried.shape[1], 1)
    nodes = zeros2(2, kmax, np.int64)
    n_nodes = zeros1(2, np.int64)
    kinds = zeros1(2, np.int64)
    kinds[0] = kinds[1] = ball
    deferred = zeros1(2, np.bool_)
    has_wpt = zeros1(2, np.bool_)
    wpt = zeros2(2, d, np.float64)
    frees = zeros2(2, max(tried.shape[1], 1), np.bool_)  # checked segments of hybrid ends
    for i in range(2):
        if n_links[i]:
            n_nodes[i] = n_links[i]
            nodes[i, : n_links[i]] = links[i, : n_links[i]]
            continue
        kinds[i] = segment
        t = tried[i, : n_tried[i]]
        if not hybrid[i]:
            deferred[i] = True
            continue
        if t.shape[0] == 0:
            return _early(FALLBACK, d, 0.0, 0, times)
        a, targets = surface_targets(ends[i], centres, radii, dist[i], t, entry)
        if not _rows_inside(a, targets, lo_tol, hi_tol):
            return _early(FALLBACK, d, 0.0, 0, times)
        free = frees[i, : t.shape[0]]
        _segments_kernel(a, targets, res, True, fmask, flo, fhi, G, family, model, moving,
                         fixed_hit, err, free)
        if err[0]:
            return _early(FALLBACK, d, 0.0, 0, times)
        n_checks += t.shape[0]
        for s in range(t.shape[0]):
            if free[s]:
                nodes[i, 0] = t[s]
                n_nodes[i] = 1
                has_wpt[i] = True
                wpt[i] = targets[s]
                break
        if n_nodes[i] == 0:  # the planner's fall-backs (more surfaces, RRT)
            return _early(FALLBACK, d, 0.0, 0, times)
    if deferred[0] or deferred[1]:
        kc = 0
        for i in range(2):
            kc = max(kc, n_tried[i] if deferred[i] else n_nodes[i])
        if 2 * kc >= torch_threshold:
            return _early(FALLBACK, d, 0.0, 0, times)
        cand = zeros2(2, kc, np.int64)
        w = zeros2(2, kc, np.float64)
        n_cand = zeros1(2, np.int64)
        for i in range(2):
            nc = n_tried[i] if deferred[i] else n_nodes[i]
            for j in range(nc):
                c = tried[i, j] if deferred[i] else nodes[i, j]
                cand[i, j] = c
                w[i, j] = dist[i, c]
            n_cand[i] = nc
        st, n_evals = _nb_lazy_links(ends, fv, table, cand, n_cand, deferred, w, bound, centres,
                                     radii, lower, upper, margin, eps, max_steps, a1, c1, w21,
                                     b21, w31, b31, w41, b41, a2, c2, w22, b22, w32, b32, w42,
                                     b42, two, fz)
        n_checks += n_evals
        for i in range(2):
            if not deferred[i]:
                continue
            n = 0
            for j in range(n_tried[i]):
                if st[i, j] == 1:
                    nodes[i, n] = tried[i, j]
                    n += 1
            n_nodes[i] = n
            if n == 0 and not direct:
                return _early(FALLBACK, d, 0.0, 0, times)
    if not direct and (n_nodes[0] == 0 or n_nodes[1] == 0):
        return _early(FALLBACK, d, 0.0, 0, times)
    times[1] = _now(clock, clock_buf, clock_id)
    # ---- search over the all-pairs table
    best_cost = bound
    route = zeros1(0, np.int64)
    found = direct
    if n_nodes[0] and n_nodes[1]:
        s_nodes, g_nodes = nodes[0, : n_nodes[0]], nodes[1, : n_nodes[1]]
        s_w = empty1(n_nodes[0], np.float64)
        g_w = empty1(n_nodes[1], np.float64)
        for j in range(n_nodes[0]):
            s_w[j] = dist[0, s_nodes[j]]
        for j in range(n_nodes[1]):
            g_w[j] = dist[1, g_nodes[j]]
        cost, bs, bg = best_pair(table, s_nodes, s_w, g_nodes, g_w)
        if cost < best_cost:
            s, g = s_nodes[bs], g_nodes[bg]
            route = predecessor_path(pred[s], s, g)
            found = True
    if not found:  # apart in the roadmap: the planner's bridge, or this failure
        times[2] = _now(clock, clock_buf, clock_id)
        return _early(NO_PATH, d, np.inf, n_checks, times)
    times[2] = _now(clock, clock_buf, clock_id)
    cc, cr, joins, node_ids, length = corridor_of(ends[0], ends[1], r_se[0], r_se[1], route,
                                                  centres, radii, kinds[0], kinds[1], ball,
                                                  segment, tol)
    # hybrid waypoints: a small ball inside the entered roadmap ball
    e0 = route.shape[0] > 0 and has_wpt[0] and radii[route[0]] > 0
    e1 = route.shape[0] > 0 and has_wpt[1] and radii[route[route.shape[0] - 1]] > 0
    if e0 or e1:
        n = cr.shape[0]
        n2 = n + e0 + e1
        c2_ = np.empty((n2, d))
        r2_ = np.empty(n2)
        j2 = empty1(n2 - 1, np.int8)
        id2 = empty1(n2, np.int64)
        if e0:
            joins[0] = ball  # the entry ball lies inside the first roadmap ball
        c2_[0] = cc[0]
        r2_[0] = cr[0]
        id2[0] = -1
        p = 1
        q = 0
        if e0:
            c2_[1] = wpt[0]
            r2_[1] = (1.0 - entry) * radii[route[0]]
            id2[1] = -1
            j2[0] = segment
            p = 2
            q = 1
        for i in range(1, n - 1):
            c2_[p] = cc[i]
            r2_[p] = cr[i]
            id2[p] = node_ids[i]
            p += 1
        for i in range(n - 2 if e1 else n - 1):
            j2[q] = joins[i]
            q += 1
        if e1:
            c2_[p] = wpt[1]
            r2_[p] = (1.0 - entry) * radii[route[route.shape[0] - 1]]
            id2[p] = -1
            p += 1
            j2[q] = ball
            j2[q + 1] = segment
        c2_[p] = cc[n - 1]
        r2_[p] = cr[n - 1]
        id2[p] = -1
        cc, cr, joins, node_ids = c2_, r2_, j2, id2
        length = polyline_length(cc)
    path = cc
    if not star:
        times[3] = times[4] = _now(clock, clock_buf, clock_id)
        return 0, path, length, cc, cr, n_checks, _times(times)
    # ---- optimize: stored or traced chains over segment joins, pruning, closed forms
    nj = max(cr.shape[0] - 1, 0)
    traced = zeros1(nj, np.int8)
    extra_ptr = zeros1(cr.shape[0], np.int64)
    extra_c = zeros2(0, d, np.float64)
    extra_r = zeros1(0, np.float64)
    need = empty1(nj, np.int64)
    status, opt, oc, orr, n_need = optimise_corridor(
        cc, cr, joins, node_ids, cover, adj_ptr, adj_v, adj_e, edge_alive, chain_ptr, chain_c,
        chain_r, traced, extra_ptr, extra_c, extra_r, ball, segment, tol, shrink, lower, upper,
        lens_tol, pull_tol, pull_sweeps, pull_check, pull_relax, need)
    if status == 1:  # joins without a stored chain: traced now (trace_chains, one batch)
        if n_need >= torch_threshold:
            return _early(FALLBACK, d, 0.0, 0, times)
        a = zeros2(n_need, d, np.float64)
        u = zeros2(n_need, d, np.float64)
        goal_t = empty1(n_need, np.float64)
        cap = empty1(n_need, np.float64)
        for s in range(n_need):
            i = need[s]
            sq = 0.0
            for j in range(d):
                a[s, j] = cc[i, j]
                u[s, j] = cc[i + 1, j] - cc[i, j]
                sq += u[s, j] * u[s, j]
            ln = math.sqrt(sq)
            sc = ln if ln > 0 else 1.0
            for j in range(d):
                u[s, j] /= sc
            # tracing.trace_chains' stop: the last ball overlaps the end ball by half its radius
            goal_t[s] = ln - 0.5 * max(cr[i + 1], 0.0)
            cap[s] = cr[i]
        ok, tb, rb, nb = _nb_chains(a, u, goal_t, cap, margin, step_fraction, chain_eps,
                                    max_balls, a1, c1, w21, b21, w31, b31, w41, b41, a2, c2,
                                    w22, b22, w32, b32, w42, b42, two, fz)
        sizes = zeros1(nj, np.int64)
        total = 0
        for s in range(n_need):
            if ok[s]:
                total += nb[s] - 1
        extra_c = np.empty((total, d))
        extra_r = np.empty(total)
        p = 0
        for s in range(n_need):
            i = need[s]
            if not ok[s]:
                traced[i] = 2  # cannot be covered: stays a segment
                continue
            traced[i] = 1
            sizes[i] = nb[s] - 1  # ball 0 is ball i
            for b in range(1, nb[s]):
                for j in range(d):
                    extra_c[p, j] = a[s, j] + tb[s, b] * u[s, j]
                extra_r[p] = rb[s, b]
                p += 1
        for i in range(nj):
            extra_ptr[i + 1] = extra_ptr[i] + sizes[i]
        status, opt, oc, orr, _ = optimise_corridor(
            cc, cr, joins, node_ids, cover, adj_ptr, adj_v, adj_e, edge_alive, chain_ptr,
            chain_c, chain_r, traced, extra_ptr, extra_c, extra_r, ball, segment, tol, shrink,
            lower, upper, lens_tol, pull_tol, pull_sweeps, pull_check, pull_relax, need)
    if status != 0:  # a run needs the conic program
        return _early(FALLBACK, d, 0.0, 0, times)
    opt_len = polyline_length(opt) if opt.shape[0] >= 2 else 0.0
    if not opt_len <= length + 1e-9:  # the planner logs it and keeps the centre path
        return _early(FALLBACK, d, 0.0, 0, times)
    path, length, cc, cr = opt, opt_len, oc, orr
    times[3] = _now(clock, clock_buf, clock_id)
    # ---- shortcut: greedy checked shortcuts of the hybrid runs
    if hybrid_short and path.shape[0] >= 3:
        runs = checked_runs(path, cc, cr)
        out = np.empty_like(path)
        n_out = 0
        last = 0
        n_short = 0
        any_run = False
        for r in range(runs.shape[0]):
            s, e = runs[r, 0], runs[r, 1]
            if e - s < 2:
                continue
            sub = path[s : e + 1]
            if not _rows_inside(sub, sub, lo_tol, hi_tol):
                return _early(FALLBACK, d, 0.0, 0, times)
            keep = np.empty(sub.shape[0], dtype=np.int64)
            nk, n_c = _shortcut_kernel(sub, res, fmask, flo, fhi, G, family, model, moving,
                                       fixed_hit, err, keep)
            if err[0]:
                return _early(FALLBACK, d, 0.0, 0, times)
            n_short += n_c
            any_run = True
            for v in range(last, s):
                out[n_out] = path[v]
                n_out += 1
            for v in range(nk):
                out[n_out] = sub[keep[v]]
                n_out += 1
            last = e + 1
        if any_run:
            for v in range(last, path.shape[0]):
                out[n_out] = path[v]
                n_out += 1
            path = out[:n_out]
            if n_short:
                length = polyline_length(path)
            n_checks += n_short
    if corner_passes > 0 and path.shape[0] >= 3:  # corner cuts of the whole path
        if not _rows_inside(path, path, lo_tol, hi_tol):
            return _early(FALLBACK, d, 0.0, 0, times)
        path, n_c = _corner_cut_kernel(path, corner_passes, corner_frac, corner_min, corner_full,
                                       res, fmask, flo, fhi, G, family, model, moving, fixed_hit,
                                       err)
        if err[0]:
            return _early(FALLBACK, d, 0.0, 0, times)
        length = polyline_length(path)
        n_checks += n_c
    times[4] = _now(clock, clock_buf, clock_id)
    return 0, path, length, cc, cr, n_checks, _times(times)


@njit(cache=True, nogil=True)
def fused_query_into(start, goal, checked, star, io):
    """:func:`fused_query` for a caller in Python: its arrays written into the caller's
    buffer, its numbers returned.

    numba boxes each array it returns (a memory-info object, the array object): with the
    caches as the benchmark leaves them (a query after python-fcl's re-check of a path), the
    time from the call's last clock reading to the answer in Python fell from 14-18 us
    (one packed array returned and sliced) to 10-12 us (numbers returned, the caller's
    buffer copied and sliced), wd, paired in one process (docs/design.md).

    Args:
        start, goal, checked, star: as :func:`fused_query`.
        io: :class:`FusedStatic` of ``(static, out)``: :func:`fused_query`'s fixed
            arguments and a float64 buffer.

    Returns:
        ``(code, length, K, n, collision checks, t0, t1, t2, t3, t4)`` (code and times as
        :func:`fused_query`'s); ``out`` then holds the path (K, D), the corridor centres
        (n, D) and their radii (n,), flat, in that order. Code :data:`GROW` (nothing
        written) when ``out`` is shorter than ``K D + n (D + 1)``: the caller makes a
        larger one and asks again.
    """
    static, out = io.args
    code, path, length, cc, cr, n_checks, times = fused_query(start, goal, checked, star, static)
    K, D = path.shape
    n, Dc = cc.shape
    if K * D + n * Dc + n > out.shape[0]:
        code = GROW
    else:
        p = 0
        for i in range(K):
            for j in range(D):
                out[p] = path[i, j]
                p += 1
        for i in range(n):
            for j in range(Dc):
                out[p] = cc[i, j]
                p += 1
        for i in range(n):
            out[p] = cr[i]
            p += 1
    return code, length, K, n, n_checks, times[0], times[1], times[2], times[3], times[4]
