"""Compiled (numba) pieces of the PBRM query: a query touches a few hundred roadmap balls
and a precomputed distance table, and in numpy each of those steps costs a handful of
small-array calls (2-5 us each on the reference machine), which is most of a query's time.
Each function here replaces such a sequence by one call with the same result.

The small helpers that take arrays or row views and run inside loops (lens geometry,
projection and support, ball intervals, the stored-chain lookup) are inlined by numba
(``inline="always"``): called, each call counted references of its array arguments, and
the corridor optimisation (:func:`optimise_corridor`) ran 1.47-1.56x slower (paired, on the
corridors of the benchmark's sc3, sc4 and mr queries). Inlining the larger functions too
(the sweeps, the bound, the pull) was 7 % slower again.
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True, nogil=True)
def ball_scan_into(centres_t, radii, alive, q, r, tol, dist, links):
    """:func:`ball_scan` into ``dist`` (m,) and ``links`` (m,) (the first entries; returns
    their number), from the centres transposed: ``centres_t`` (D, m), C order. The squared
    distances then accumulate coordinate by coordinate over contiguous rows, which LLVM
    vectorises across the balls (each ball's sum in the same order as before, so the same
    bits), and the square roots run as one vectorised loop: wd's 750 roadmap vertices in
    1.6 us against 3.0-4.9 us for the former loop, ball by ball with its square root and
    test (in compiled code, warm; session script)."""
    d, m = centres_t.shape
    for i in range(m):
        dist[i] = 0.0
    for k in range(d):
        qk = q[k]
        for i in range(m):
            x = centres_t[k, i] - qk
            dist[i] += x * x
    for i in range(m):
        dist[i] = np.sqrt(dist[i])
    n = 0
    for i in range(m):
        if alive[i] and radii[i] > 0 and dist[i] < r + radii[i] - tol:
            links[n] = i
            n += 1
    return n


@njit(cache=True, nogil=True)
def ball_scan(centres, radii, alive, q, r, tol):
    """Distances from ``q`` to every centre, and the live balls of positive radius that
    intersect ``B(q, r)`` (``|c_i - q| < r + r_i - tol``), in index order
    (:func:`ball_scan_into` of the transposed centres, which a caller scanning one roadmap
    many times keeps).

    Returns:
        ``(dist (m,), links (L,) int64)``.
    """
    m = centres.shape[0]
    dist = np.empty(m)
    links = np.empty(m, dtype=np.int64)
    n = ball_scan_into(np.ascontiguousarray(centres.T), radii, alive, q, r, tol, dist, links)
    return dist, links[:n]


@njit(cache=True, nogil=True)
def surface_targets(end, centres, radii, dist, ids, entry):
    """Checked segments of a hybrid query end into the balls ``ids``: ``(starts (S, D), all
    ``end``; targets (S, D))``, target k at ``entry`` times the radius from centre
    ``ids[k]`` toward ``end`` (``dist``: distances from ``end`` to every centre)."""
    n, d = ids.shape[0], end.shape[0]
    a = np.empty((n, d))
    b = np.empty((n, d))
    for k in range(n):
        c = ids[k]
        f = entry * radii[c] / max(dist[c], 1e-12)
        for j in range(d):
            a[k, j] = end[j]
            b[k, j] = centres[c, j] + f * (end[j] - centres[c, j])
    return a, b


@njit(cache=True, nogil=True)
def polyline_length(path):
    """Sum of the Euclidean segment lengths of a (K, D) polyline (0 for K < 2)."""
    total = 0.0
    for k in range(path.shape[0] - 1):
        s = 0.0
        for j in range(path.shape[1]):
            x = path[k + 1, j] - path[k, j]
            s += x * x
        total += np.sqrt(s)
    return total


@njit(cache=True, nogil=True)
def checked_runs(path, centres, radii):
    """Maximal runs of consecutive path segments with an end at a radius-0 corridor point
    (``centres[radii <= 0]``, matched exactly): ``(R, 2)`` int64 rows ``(s, e)``, segments
    ``s..e-1``, i.e. vertices ``s..e``."""
    K, d = path.shape
    on = np.zeros(K, dtype=np.bool_)
    for k in range(K):
        for i in range(centres.shape[0]):
            if radii[i] > 0.0:
                continue
            same = True
            for j in range(d):
                if path[k, j] != centres[i, j]:
                    same = False
                    break
            if same:
                on[k] = True
                break
    out = np.empty((K, 2), dtype=np.int64)
    n = 0
    k = 0
    while k < K - 1:
        if on[k] or on[k + 1]:
            s = k
            while k < K - 1 and (on[k] or on[k + 1]):
                k += 1
            out[n, 0], out[n, 1] = s, k
            n += 1
        else:
            k += 1
    return out[:n]


@njit(cache=True, nogil=True)
def distinct_consecutive(path):
    """Mask of the vertices to keep so that no two consecutive ones are equal (the first and
    the last are always kept)."""
    K, d = path.shape
    keep = np.ones(K, dtype=np.bool_)
    for k in range(1, K - 1):
        same = True
        for j in range(d):
            if path[k, j] != path[k - 1, j]:
                same = False
                break
        keep[k] = not same
    return keep


@njit(cache=True, nogil=True)
def nearest_keys(key, k):
    """Indices of the (at most) ``k`` smallest finite entries of ``key``, smallest first
    (ties: lower index first)."""
    m = key.shape[0]
    cap = max(min(k, m), 0)
    out = np.empty(cap, dtype=np.int64)
    val = np.empty(cap)
    n = 0
    if cap == 0:
        return out
    for i in range(m):
        x = key[i]
        if not np.isfinite(x) or (n == cap and x >= val[cap - 1]):
            continue
        j = n if n < cap else cap - 1  # the last slot is dropped when full
        while j > 0 and val[j - 1] > x:
            val[j] = val[j - 1]
            out[j] = out[j - 1]
            j -= 1
        val[j] = x
        out[j] = i
        if n < cap:
            n += 1
    return out[:n]


@njit(cache=True, nogil=True)
def best_pair(dist, start_nodes, start_w, goal_nodes, goal_w):
    """``argmin_{s, g} start_w[s] + dist[start_nodes[s], goal_nodes[g]] + goal_w[g]``.

    Returns:
        ``(cost, s index, g index)``; cost is ``inf`` (indices -1) if no pair is connected.
    """
    best, bs, bg = np.inf, -1, -1
    for i in range(start_nodes.shape[0]):
        row = dist[start_nodes[i]]
        wi = start_w[i]
        for j in range(goal_nodes.shape[0]):
            c = row[goal_nodes[j]] + wi + goal_w[j]
            if c < best:
                best, bs, bg = c, i, j
    return best, bs, bg


@njit(cache=True, nogil=True)
def predecessor_path(pred_row, s, g):
    """Vertices from ``s`` to ``g`` along a shortest-path predecessor row (scipy's
    ``dijkstra(..., return_predecessors=True)[1][s]``)."""
    n = 1
    v = g
    while v != s:
        v = pred_row[v]
        n += 1
    out = np.empty(n, dtype=np.int64)
    v = g
    for i in range(n - 1, -1, -1):
        out[i] = v
        if i:
            v = pred_row[v]
    return out


@njit(cache=True, nogil=True, inline="always")  # (module docstring)
def lens_pair_inside(x, ca, ra, cb, rb, lower, upper, tol):
    """(k,) whether each ``x[i]`` lies in ``B(ca_i, ra_i + tol) ∩ B(cb_i, rb_i + tol)`` and
    inside ``[lower, upper]`` (any lenses, :func:`lens_inside` for consecutive balls)."""
    k, d = x.shape
    out = np.empty(k, dtype=np.bool_)
    for i in range(k):
        sa = 0.0
        sb = 0.0
        ok = True
        for j in range(d):
            v = x[i, j]
            if v < lower[j] or v > upper[j]:
                ok = False
            sa += (v - ca[i, j]) ** 2
            sb += (v - cb[i, j]) ** 2
        out[i] = ok and np.sqrt(sa) <= ra[i] + tol and np.sqrt(sb) <= rb[i] + tol
    return out


@njit(cache=True, nogil=True)
def lens_inside(x, centres, radii, lower, upper, tol):
    """(n-1,) whether each ``x[i]`` lies in ``B(c_i, r_i + tol) ∩ B(c_{i+1}, r_{i+1} + tol)``
    and inside ``[lower, upper]``."""
    return lens_pair_inside(x, centres[:-1], radii[:-1], centres[1:], radii[1:], lower, upper, tol)


@njit(cache=True, nogil=True, inline="always")  # (module docstring)
def _ball_interval(p, e, dd, c, r):
    """Parameter interval ``[lo, hi]`` of ``p + t e`` inside ``B(c, r)`` (empty: lo > hi;
    always for ``r < 0``, a ball thinner than the shrink slack)."""
    if r < 0.0:
        return 1.0, 0.0
    b = 0.0
    ww = 0.0
    for j in range(p.shape[0]):
        w = p[j] - c[j]
        b += w * e[j]
        ww += w * w
    if dd == 0.0:
        return (-np.inf, np.inf) if ww <= r * r else (1.0, 0.0)
    disc = b * b - dd * (ww - r * r)
    if disc < 0.0:
        return 1.0, 0.0
    root = np.sqrt(disc)
    return (-b - root) / dd, (-b + root) / dd


@njit(cache=True, nogil=True)
def bend_lenses(start, goal, centres, radii, shrink, sweeps, thr, mask):
    """Guess the lenses where the shortest corridor path bends: ``sweeps`` Gauss-Seidel
    passes of string pulling (each point moved to the point of its neighbours' chord
    nearest to it, then pulled into its lens by alternating projections on the two
    shrunken balls), from the chord midpoints of the lenses; ``mask[i]`` is set where the
    resulting path turns at lens i by more than ``thr`` times the two radii (length saved
    by cutting the corner). Only a guess: :func:`fill_lens_pieces` decides."""
    n, d = centres.shape
    L = n - 1
    X = np.empty((L, d))
    for i in range(L):  # chord midpoint on the centre line
        ra, rb = radii[i] - shrink, radii[i + 1] - shrink
        dist = 0.0
        for j in range(d):
            dist += (centres[i + 1, j] - centres[i, j]) ** 2
        dist = np.sqrt(dist)
        s = 0.5 * (max(dist - rb, -ra) + min(ra, dist + rb))
        for j in range(d):
            u = (centres[i + 1, j] - centres[i, j]) / dist if dist > 0 else 0.0
            X[i, j] = centres[i, j] + s * u
    y = np.empty(d)
    for _ in range(sweeps):
        for i in range(L):
            p = start if i == 0 else X[i - 1]
            q = goal if i == L - 1 else X[i + 1]
            dd = 0.0
            te = 0.0
            for j in range(d):
                e = q[j] - p[j]
                dd += e * e
                te += (X[i, j] - p[j]) * e
            t = 0.0 if dd == 0.0 else min(max(te / dd, 0.0), 1.0)
            for j in range(d):
                y[j] = p[j] + t * (q[j] - p[j])
            for _k in range(3):
                for c in (i, i + 1):
                    r = radii[c] - shrink
                    nn = 0.0
                    for j in range(d):
                        nn += (y[j] - centres[c, j]) ** 2
                    nn = np.sqrt(nn)
                    if nn > r and nn > 0.0:  # (r <= 0: an empty lens, the program says so)
                        for j in range(d):
                            y[j] = centres[c, j] + (y[j] - centres[c, j]) * (r / nn)
            X[i] = y
    for i in range(L):
        p = start if i == 0 else X[i - 1]
        q = goal if i == L - 1 else X[i + 1]
        a = 0.0
        b = 0.0
        c = 0.0
        for j in range(d):
            a += (X[i, j] - p[j]) ** 2
            b += (q[j] - X[i, j]) ** 2
            c += (q[j] - p[j]) ** 2
        mask[i] = np.sqrt(a) + np.sqrt(b) - np.sqrt(c) > thr * (radii[i] + radii[i + 1])


@njit(cache=True, nogil=True)
def fill_lens_pieces(start, goal, centres, radii, shrink, kept, X, missed):
    """Points of the lenses not ``kept`` on the polyline ``start -> X[kept] -> goal``.

    Between consecutive kept points (or the ends) the straight piece must pass through
    the lenses ``B(c_i, r_i - shrink) ∩ B(c_{i+1}, r_{i+1} - shrink)`` in between at
    non-decreasing parameters (running maximum of the intervals, as
    :func:`straight_lens_points`); where it does, ``X[i]`` is set to that point, so the
    polyline through every ``X`` has the length of the one through the kept points only.
    Where it does not, ``missed[i]`` is set. Returns the number of missed lenses."""
    n, d = centres.shape
    L = n - 1
    e = np.empty(d)
    n_missed = 0
    ia = -1
    for ib in range(L + 1):
        if ib < L and not kept[ib]:
            continue
        p = start if ia < 0 else X[ia]
        q = goal if ib == L else X[ib]
        dd = 0.0
        for j in range(d):
            e[j] = q[j] - p[j]
            dd += e[j] * e[j]
        t_prev = 0.0
        for i in range(ia + 1, ib):
            lo_a, hi_a = _ball_interval(p, e, dd, centres[i], radii[i] - shrink)
            lo_b, hi_b = _ball_interval(p, e, dd, centres[i + 1], radii[i + 1] - shrink)
            t = max(t_prev, lo_a, lo_b, 0.0)
            if t > min(hi_a, hi_b, 1.0):
                missed[i] = True
                n_missed += 1
                continue
            t_prev = t
            for j in range(d):
                X[i, j] = p[j] + t * e[j]
        ia = ib
    return n_missed


@njit(cache=True, nogil=True, inline="always")  # (module docstring)
def _lens_geometry(ca, ra, cb, rb):
    """Distance of the centres, and the centre offset ``a`` (from ``ca`` along the axis)
    and radius ``rho`` of the sphere where the two balls' surfaces meet (``rho < 0``: they
    do not meet: one ball inside the other, or apart)."""
    dist = 0.0
    for j in range(ca.shape[0]):
        dist += (cb[j] - ca[j]) ** 2
    dist = np.sqrt(dist)
    if dist == 0.0:
        return 0.0, 0.0, -1.0
    a = (dist * dist + ra * ra - rb * rb) / (2.0 * dist)
    rho2 = ra * ra - a * a
    return dist, a, (np.sqrt(rho2) if rho2 >= 0.0 else -1.0)


@njit(cache=True, nogil=True, inline="always")  # (module docstring)
def _project_lens(y, ca, ra, cb, rb, tmp):
    """Euclidean projection of ``y`` onto ``B(ca, ra) ∩ B(cb, rb)`` (non-empty), in place:
    ``y`` itself, its projection onto one ball if that lies in the other, else the nearest
    point of the sphere where the two surfaces meet (the three cases of the projection's
    optimality conditions)."""
    d = y.shape[0]
    for k in range(2):
        c, r, c2, r2 = (ca, ra, cb, rb) if k == 0 else (cb, rb, ca, ra)
        n1 = 0.0
        for j in range(d):
            n1 += (y[j] - c[j]) ** 2
        n1 = np.sqrt(n1)
        if n1 <= r:
            continue
        s = 0.0
        for j in range(d):
            tmp[j] = c[j] + (y[j] - c[j]) * (r / n1)
            s += (tmp[j] - c2[j]) ** 2
        if s <= r2 * r2:
            for j in range(d):
                y[j] = tmp[j]
            return
    inside = True
    for k in range(2):
        c, r = (ca, ra) if k == 0 else (cb, rb)
        s = 0.0
        for j in range(d):
            s += (y[j] - c[j]) ** 2
        inside = inside and s <= r * r
    if inside:
        return
    dist, a, rho = _lens_geometry(ca, ra, cb, rb)
    if rho < 0.0:  # one ball inside the other: the projection onto the smaller one
        c, r = (ca, ra) if ra <= rb else (cb, rb)
        s = 0.0
        for j in range(d):
            s += (y[j] - c[j]) ** 2
        s = np.sqrt(s)
        if s > r:
            for j in range(d):
                y[j] = c[j] + (y[j] - c[j]) * (r / s)
        return
    t = 0.0
    for j in range(d):
        t += (y[j] - ca[j]) * (cb[j] - ca[j]) / dist
    nn = 0.0
    for j in range(d):
        tmp[j] = (y[j] - ca[j]) - t * (cb[j] - ca[j]) / dist
        nn += tmp[j] * tmp[j]
    nn = np.sqrt(nn)
    for j in range(d):
        y[j] = ca[j] + a * (cb[j] - ca[j]) / dist + (rho * tmp[j] / nn if nn > 0.0 else 0.0)


@njit(cache=True, nogil=True, inline="always")  # (module docstring)
def _lens_support(w, ca, ra, cb, rb, tmp):
    """``min w . x`` over ``x in B(ca, ra) ∩ B(cb, rb)`` (a lower bound of it, up to
    rounding): the minimiser over one ball if it lies in the other (a minimum over a
    superset, so never above the lens's), else the minimum over the sphere where the two
    surfaces meet, ``w . m - rho |w_perp|``."""
    d = w.shape[0]
    nw = 0.0
    for j in range(d):
        nw += w[j] * w[j]
    nw = np.sqrt(nw)
    v = 0.0
    if nw == 0.0:
        return v
    best = np.inf
    for k in range(2):
        c, r, c2, r2 = (ca, ra, cb, rb) if k == 0 else (cb, rb, ca, ra)
        s = 0.0
        v = 0.0
        for j in range(d):
            x = c[j] - r * w[j] / nw
            s += (x - c2[j]) ** 2
            v += w[j] * x
        best = min(best, v)
        if s <= r2 * r2 * (1.0 + 1e-12) + 1e-300:  # slack: toward the superset's value
            return v
    dist, a, rho = _lens_geometry(ca, ra, cb, rb)
    if rho < 0.0:  # nested balls: the smaller ball's minimum is the lens's
        return best if ra > 0.0 and rb > 0.0 else np.inf
    wn = 0.0
    for j in range(d):
        wn += w[j] * (cb[j] - ca[j]) / dist
    wp = 0.0
    v = 0.0
    for j in range(d):
        u = (cb[j] - ca[j]) / dist
        x = w[j] - wn * u
        wp += x * x
        v += w[j] * (ca[j] + a * u)
    return v - rho * np.sqrt(wp)


@njit(cache=True, nogil=True)
def _pull_sweeps(start, goal, centres, radii, shrink, sweeps, X, e, y, tmp, omega):
    """``sweeps`` Gauss-Seidel passes of string pulling over the lens points ``X``: a
    point whose neighbours' chord meets its lens moves to the chord (the nearest such
    point: the block's minimum), else three majorise-minimise steps of
    ``|x - p| + |x - q|`` over the lens (the weighted mean of the neighbours, weights
    ``1 / distance``, projected into the lens; each step never increases the sum).

    ``omega`` > 1 over-relaxes each move (``x + omega (x_new - x)``, projected back into
    the lens): the points of a bent string travel along the corridor over many sweeps, and
    overshooting each move carries them further per sweep (1.25: 11-28 % fewer sweeps on
    average to certify the pulled runs of benchmark corridors of sc3, sc4, mr and wd). A move may then lengthen the path;
    the caller's dual bound certifies the result whatever the steps were."""
    n, d = centres.shape
    L = n - 1
    for _ in range(sweeps):
        for i in range(L):
            p = start if i == 0 else X[i - 1]
            q = goal if i == L - 1 else X[i + 1]
            ra, rb = radii[i] - shrink, radii[i + 1] - shrink
            dd = 0.0
            for j in range(d):
                e[j] = q[j] - p[j]
                dd += e[j] * e[j]
            lo_a, hi_a = _ball_interval(p, e, dd, centres[i], ra)
            lo_b, hi_b = _ball_interval(p, e, dd, centres[i + 1], rb)
            lo, hi = max(lo_a, lo_b, 0.0), min(hi_a, hi_b, 1.0)
            if lo <= hi:  # the middle of the chord's piece in the lens (keeps points apart)
                t = 0.5 * (lo + hi)
                if omega == 1.0:
                    for j in range(d):
                        X[i, j] = p[j] + t * e[j]
                    continue
                for j in range(d):
                    y[j] = X[i, j] + omega * (p[j] + t * e[j] - X[i, j])
                _project_lens(y, centres[i], ra, centres[i + 1], rb, tmp)
                for j in range(d):
                    X[i, j] = y[j]
                continue
            for j in range(d):
                y[j] = X[i, j]
            for _k in range(3):
                sp = 0.0
                sq = 0.0
                for j in range(d):
                    sp += (p[j] - y[j]) ** 2
                    sq += (q[j] - y[j]) ** 2
                wp = 1.0 / max(np.sqrt(sp), 1e-300)
                wq = 1.0 / max(np.sqrt(sq), 1e-300)
                for j in range(d):
                    y[j] = (wp * p[j] + wq * q[j]) / (wp + wq)
                _project_lens(y, centres[i], ra, centres[i + 1], rb, tmp)
            if omega != 1.0:
                for j in range(d):
                    y[j] = X[i, j] + omega * (y[j] - X[i, j])
                _project_lens(y, centres[i], ra, centres[i + 1], rb, tmp)
            for j in range(d):
                X[i, j] = y[j]


@njit(cache=True, nogil=True)
def corridor_bound(start, goal, centres, radii, shrink, X):
    """Length of ``start -> X -> goal`` and a lower bound of the corridor program's optimum
    (balls shrunk by ``shrink``, joint limits left out: a relaxation) from its Lagrange
    dual: for unit vectors ``u_0..u_L`` every feasible path has length at least
    ``sum_i u_i . (x_{i+1} - x_i) >= u_L . goal - u_0 . start + sum_i min_{x in lens i}
    (u_{i-1} - u_i) . x``. The ``u_i`` are the path's own segment directions (a zero-length
    segment takes its neighbour's), which make the bound equal the length at the optimum."""
    n, d = centres.shape
    L = n - 1
    U = np.zeros((L + 1, d))
    length = 0.0
    first = -1
    for i in range(L + 1):
        p = start if i == 0 else X[i - 1]
        q = goal if i == L else X[i]
        s = 0.0
        for j in range(d):
            s += (q[j] - p[j]) ** 2
        s = np.sqrt(s)
        length += s
        if s > 1e-12:
            for j in range(d):
                U[i, j] = (q[j] - p[j]) / s
            if first < 0:
                first = i
        elif first >= 0:
            for j in range(d):
                U[i, j] = U[i - 1, j]
    if first < 0:  # start = goal: nothing to bound
        return length, length
    for i in range(first):  # leading zero-length segments: the first direction
        for j in range(d):
            U[i, j] = U[first, j]
    bound = 0.0
    for j in range(d):
        bound += U[L, j] * goal[j] - U[0, j] * start[j]
    w = np.empty(d)
    tmp = np.empty(d)
    for i in range(L):
        for j in range(d):
            w[j] = U[i, j] - U[i + 1, j]
        bound += _lens_support(w, centres[i], radii[i] - shrink, centres[i + 1],
                               radii[i + 1] - shrink, tmp)
    return length, bound


@njit(cache=True, nogil=True)
def pull_corridor(start, goal, centres, radii, shrink, lower, upper, rel_tol, chunk, max_sweeps,
                  omega, X):
    """Certified string pulling of the corridor program: sweeps of :func:`_pull_sweeps`
    (over-relaxation ``omega``) from the lens chord midpoints, ``chunk`` at a time, until
    the dual bound of :func:`corridor_bound` is within ``rel_tol`` of the length or
    ``max_sweeps`` ran.

    Returns ``(status, length, bound, sweeps)``: status 1 when certified (``X`` feasible:
    each point in its shrunken lens and inside ``[lower, upper]``, and ``length - bound <=
    rel_tol * length``), 0 not certified in ``max_sweeps``, 2 certified but a point
    outside the limits (the limits were left out of the sweeps), -1 an empty lens."""
    n, d = centres.shape
    L = n - 1
    e = np.empty(d)
    y = np.empty(d)
    tmp = np.empty(d)
    for i in range(L):  # chord midpoint on the centre line
        ra, rb = radii[i] - shrink, radii[i + 1] - shrink
        dist, _, _ = _lens_geometry(centres[i], ra, centres[i + 1], rb)
        if ra < 0.0 or rb < 0.0 or dist > ra + rb:
            return -1, np.inf, -np.inf, 0
        s = 0.5 * (max(dist - rb, -ra) + min(ra, dist + rb))
        for j in range(d):
            u = (centres[i + 1, j] - centres[i, j]) / dist if dist > 0.0 else 0.0
            X[i, j] = centres[i, j] + s * u
    sweeps = 0
    while True:
        _pull_sweeps(start, goal, centres, radii, shrink, chunk, X, e, y, tmp, omega)
        sweeps += chunk
        length, bound = corridor_bound(start, goal, centres, radii, shrink, X)
        if length - bound <= rel_tol * length:
            for i in range(L):
                for j in range(d):
                    if X[i, j] < lower[j] or X[i, j] > upper[j]:
                        return 2, length, bound, sweeps
            return 1, length, bound, sweeps
        if sweeps >= max_sweeps:
            return 0, length, bound, sweeps


@njit(cache=True, nogil=True)
def straight_lens_points(start, goal, centres, radii, shrink, lower, upper, tol, out):
    """Points ``out`` (n-1, D) on the segment ``start -> goal`` at non-decreasing parameters,
    each in its lens ``B(c_i, r_i - shrink) ∩ B(c_{i+1}, r_{i+1} - shrink)``; True if they
    exist and pass the containment check of :func:`lens_inside` with the true radii."""
    n = centres.shape[0]
    dd = 0.0
    for j in range(start.shape[0]):
        dd += (goal[j] - start[j]) ** 2
    if dd == 0.0:
        return False
    none = np.zeros(n - 1, dtype=np.bool_)
    missed = np.zeros(n - 1, dtype=np.bool_)
    if fill_lens_pieces(start, goal, centres, radii, shrink, none, out, missed):
        return False
    return bool(np.all(lens_inside(out, centres, radii, lower, upper, tol)))


@njit(cache=True, nogil=True)
def prune_corridor(centres, radii, joins, ball, tol):
    """Indices of the corridor balls to keep and the joins between kept balls (see
    :func:`nscdf.plan.pbrm._prune_corridor`); ``ball`` is the code of a ball join."""
    n, d = centres.shape
    keep = np.empty(n, dtype=np.int64)
    out_j = np.empty(max(n - 1, 0), dtype=joins.dtype)
    keep[0] = 0
    nk = 1
    i = 1
    while i < n:
        last = keep[nk - 1]
        if i < n - 1 and joins[i - 1] == ball and joins[i] == ball:
            s = 0.0
            for j in range(d):
                e = centres[i + 1, j] - centres[last, j]
                s += e * e
            if np.sqrt(s) < radii[last] + radii[i + 1] - tol:
                i += 1  # ball i is redundant
                continue
        keep[nk] = i
        out_j[nk - 1] = joins[i - 1] if last == i - 1 else ball
        nk += 1
        i += 1
    return keep[:nk], out_j[: nk - 1]


@njit(cache=True, nogil=True)
def corridor_of(start, goal, r_s, r_g, nodes, centres, radii, s_kind, g_kind, ball, segment, tol):
    """The ball corridor ``[B(start), B(c_nodes[0]), ..., B(goal)]`` of a roadmap path.

    Returns:
        ``(centres (n, D), radii (n,), joins (n-1,) int8, roadmap vertex per ball (n,), -1
        for the ends, length of the centre polyline)``; ``joins[0]`` / ``joins[-1]`` are
        ``s_kind`` / ``g_kind`` (``ball`` when the ends are linked directly), inner joins
        ``ball`` where consecutive balls intersect (``|c_i - c_j| < r_i + r_j - tol``), else
        ``segment``.
    """
    k, d = nodes.shape[0], start.shape[0]
    n = k + 2
    c = np.empty((n, d))
    r = np.empty(n)
    ids = np.full(n, -1, dtype=np.int64)
    joins = np.empty(n - 1, dtype=np.int8)
    c[0] = start
    r[0] = r_s
    for i in range(k):
        c[i + 1] = centres[nodes[i]]
        r[i + 1] = radii[nodes[i]]
        ids[i + 1] = nodes[i]
    c[n - 1] = goal
    r[n - 1] = r_g
    length = 0.0
    for i in range(n - 1):
        s = 0.0
        for j in range(d):
            e = c[i + 1, j] - c[i, j]
            s += e * e
        step = np.sqrt(s)
        length += step
        if 0 < i < n - 2:
            joins[i] = ball if step < r[i] + r[i + 1] - tol else segment
    if k == 0:
        joins[0] = ball
    else:
        joins[0] = s_kind
        joins[n - 2] = g_kind
    return c, r, joins, ids, length


@njit(cache=True, nogil=True)
def straight_or_pulled(start, goal, centres, radii, shrink, lower, upper, tol, rel_tol, max_sweeps,
                       chunk, omega, X):
    """The corridor solver's two closed-form answers in one call: 0 when the straight
    segment passes through every lens (:func:`straight_lens_points`), 1 when the pulled
    path is certified (:func:`pull_corridor`) and passes the containment check of
    :func:`lens_inside` with the true radii; -1 otherwise (a conic program decides).
    Returns ``(code, length, bound)``; ``X`` (n-1, D) holds the points for codes 0 and 1."""
    if straight_lens_points(start, goal, centres, radii, shrink, lower, upper, tol, X):
        length = 0.0
        for j in range(start.shape[0]):
            length += (goal[j] - start[j]) ** 2
        length = np.sqrt(length)
        return 0, length, length
    if max_sweeps <= 0:
        return -1, np.inf, -np.inf
    status, length, bound, _ = pull_corridor(start, goal, centres, radii, shrink, lower, upper,
                                             rel_tol, chunk, max_sweeps, omega, X)
    if status != 1 or not np.all(lens_inside(X, centres, radii, lower, upper, tol)):
        return -1, np.inf, -np.inf
    return 1, length, bound


@njit(cache=True, nogil=True, inline="always")  # (module docstring)
def stored_chain_edge(u, v, adj_ptr, adj_v, adj_e, edge_alive):
    """The live stored-chain edge joining roadmap vertices ``u`` and ``v``: ``e + 1`` if it
    runs ``u -> v``, ``-(e + 1)`` if ``v -> u`` (its chain reversed), 0 if there is none.
    ``adj_*``: CSR adjacency of the edges with chains, both directions (``adj_e`` signed the
    same way); a forward edge wins over a reversed one."""
    if u < 0 or v < 0:
        return 0
    found = 0
    for k in range(adj_ptr[u], adj_ptr[u + 1]):
        if adj_v[k] != v:
            continue
        e = adj_e[k]
        if not edge_alive[abs(e) - 1]:
            continue
        if e > 0:
            return e
        found = e
    return found


@njit(cache=True, nogil=True)
def optimise_corridor(centres, radii, joins, node_ids, cover, adj_ptr, adj_v, adj_e,
                      edge_alive, chain_ptr, chain_c, chain_r, traced, extra_ptr, extra_c,
                      extra_r, ball, segment, tol, shrink, lower, upper, lens_tol, rel_tol,
                      max_sweeps, chunk, omega, need):
    """PBRM*'s optimisation of a corridor in one call when the closed forms answer it (the
    common case): the segment joins between two certified balls covered by their stored
    polytope-edge chains (or by the chains traced for them, ``traced``), redundant balls
    pruned (:func:`prune_corridor`), and each run of intersecting balls solved by
    :func:`straight_or_pulled`; the same arithmetic as ``PBRMPlanner._cover_segments``,
    ``_prune_corridor`` and the runs of ``PBRMPlanner._optimise`` with the straight and
    pulled answers of :class:`~nscdf.plan.corridor.CorridorSolver`.

    Args:
        cover: cover segment joins with chains (else they stay segments).
        adj_*, edge_alive, chain_*: stored chains (:func:`stored_chain_edge`) and the
            roadmap's chain arrays.
        traced: (n - 1,) int8 per join: 0 not traced, 1 traced (its chain, without ball i,
            is ``extra_*[extra_ptr[i]:extra_ptr[i + 1]]``, possibly empty), 2 traced and not
            coverable.
        need: (n - 1,) int64 output, the joins that need a traced chain (status 1).

    Returns:
        ``(status, path, corridor centres, corridor radii, n_need)``: status 0 solved (the
        path with repeated consecutive points dropped), 1 some joins need tracing
        (``need[:n_need]``), 2 a run needs a conic program.
    """
    n, d = centres.shape
    empty = np.zeros((0, d))
    # ---- cover: count the balls, note the joins that need a traced chain
    n_need = 0
    total = n
    for i in range(n - 1):
        if not (cover and joins[i] == segment and radii[i] > 0 and radii[i + 1] > 0):
            continue
        e = stored_chain_edge(node_ids[i], node_ids[i + 1], adj_ptr, adj_v, adj_e, edge_alive)
        if e != 0:
            k = abs(e) - 1
            total += chain_ptr[k + 1] - chain_ptr[k]
        elif traced[i] == 1:
            total += extra_ptr[i + 1] - extra_ptr[i]
        elif traced[i] == 0:
            need[n_need] = i
            n_need += 1
    if n_need:
        return 1, empty, empty, np.zeros(0), n_need
    cc = np.empty((total, d))
    cr = np.empty(total)
    cj = np.empty(max(total - 1, 0), dtype=joins.dtype)
    cc[0] = centres[0]
    cr[0] = radii[0]
    m = 1
    for i in range(n - 1):
        join = joins[i]
        if cover and joins[i] == segment and radii[i] > 0 and radii[i + 1] > 0:
            e = stored_chain_edge(node_ids[i], node_ids[i + 1], adj_ptr, adj_v, adj_e,
                                  edge_alive)
            if e != 0:
                k = abs(e) - 1
                a, b = chain_ptr[k], chain_ptr[k + 1]
                for t in range(b - a):
                    s = a + t if e > 0 else b - 1 - t
                    cc[m] = chain_c[s]
                    cr[m] = chain_r[s]
                    cj[m - 1] = ball
                    m += 1
                join = ball
            elif traced[i] == 1:
                for s in range(extra_ptr[i], extra_ptr[i + 1]):
                    cc[m] = extra_c[s]
                    cr[m] = extra_r[s]
                    cj[m - 1] = ball
                    m += 1
                join = ball  # (an empty chain: ball i already overlaps ball i + 1)
        cj[m - 1] = join
        cc[m] = centres[i + 1]
        cr[m] = radii[i + 1]
        m += 1
    # ---- prune
    keep, pj = prune_corridor(cc, cr, cj, ball, tol)
    pc = cc[keep]
    pr = cr[keep]
    nk = pc.shape[0]
    # ---- runs between segment joins
    path = np.empty((2 * nk, d))
    n_path = 0
    a = 0
    for b in range(1, nk + 1):
        if b < nk and pj[b - 1] != segment:
            continue
        # run a .. b - 1
        if b - a == 1:
            path[n_path] = pc[a]
            path[n_path + 1] = pc[b - 1]
            n_path += 2
        else:
            X = np.empty((b - a - 1, d))
            code, _, _ = straight_or_pulled(pc[a], pc[b - 1], pc[a:b], pr[a:b], shrink, lower,
                                            upper, lens_tol, rel_tol, max_sweeps, chunk, omega, X)
            if code < 0:
                return 2, empty, pc, pr, 0
            path[n_path] = pc[a]
            path[n_path + 1 : n_path + b - a] = X
            path[n_path + b - a] = pc[b - 1]
            n_path += b - a + 1
        a = b
    path = path[:n_path]
    return 0, path[distinct_consecutive(path)], pc, pr, 0
