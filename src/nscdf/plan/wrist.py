"""Hybrid planning through a proxy robot (paper Section 5, "Hybrid path planning").

A system with a ``proxy`` (:attr:`nscdf.systems.System.proxy`; arm6, whose proxy ``ws`` is
the IRB 1100's axes 1-3 with the wrist and the tool bounded by one sphere) is planned in the
proxy's coordinates ``q[:k]`` with the proxy's distance field and roadmap, and the other
coordinates ``q[k:]`` (arm6's wrist) move freely: a proxy configuration that is free is free
for the full robot at every wrist value, so every ball and every checked piece of the proxy's
path holds whatever the wrist does along it. The paper learns the field of that proxy and
falls back on a conventional collision detector for the query ends it does not certify
(a tool inside a picking box, where the bounding sphere collides and the tool does not).

:class:`WristHybridPlanner`, one query:

1. each end ``e`` whose proxy configuration ``e[:k]`` is free for the proxy (its compiled
   exact-equivalent checker) is passed to the proxy planner as it is (a ball of the proxy
   field, or the proxy planner's own checked links);
2. any other end is linked by a straight segment of the full robot, checked by its compiled
   checker at the planner's resolution, from ``e`` to a point of one of the nearest proxy
   roadmap vertices (``k_neighbors`` by distance to their ball's surface, nearest first:
   the point at :data:`~nscdf.plan.pbrm.HYBRID_ENTRY` of the radius from the centre toward
   the end, or a radius-0 vertex itself) with the wrist held at ``e``'s value; the proxy
   planner then starts (or ends) at that point;
3. the proxy planner (PBRM or PBRM*, with its corner cuts) plans between the two proxy ends;
   if it fails while an end of step 1 was passed as it is (the proxy's own links all sweep
   the sphere through an obstacle), that end is linked as in step 2 and the proxy planner
   asked once more;
4. its path is lifted: the wrist goes from the start's to the goal's values linearly in the
   proxy path's arc length. For a fixed proxy path that is the shortest wrist motion
   (length ``sqrt(L_proxy^2 + |w_goal - w_start|^2)``), so a PBRM* path stays optimal in its
   corridor of cylinders (proxy balls times the wrist's whole range).

The result is a :class:`~nscdf.plan.PlanResult` of the full system; its corridor fields are
None, since the corridor is the proxy's (:attr:`WristHybridPlanner.last_proxy_result` holds
the proxy planner's own result, corridor included). The :class:`~nscdf.plan.api.Planner`
re-checks the whole path with python-fcl at the full system's resolution, and repairs a
rejected path by invalidating the proxy roadmap's balls that contain the colliding states'
proxy configurations (:meth:`WristHybridPlanner.invalidate`).
"""

from __future__ import annotations

import math
import time

import numpy as np
from numba import njit

from nscdf._boxed import box_args, compiled_entry
from nscdf.collision import CompiledChecker
from nscdf.collision.compiled import _rows_inside, _segments_kernel
from nscdf.plan._fused import NO_PATH, _now, fused_query, monotonic_clock
from nscdf.plan._kernels import nearest_keys, surface_targets
from nscdf.plan.pbrm import HYBRID_ENTRY, _plain_vector
from nscdf.plan.result import PlanResult, failure
from nscdf.systems.registry import System, get
from nscdf.world import World

__all__ = ["WristHybridPlanner", "lift_path", "proxy_world"]


def proxy_world(system: System, world: World) -> World:
    """The world of ``system``'s proxy with the same obstacles (ValueError without a proxy)."""
    if system.proxy is None:
        raise ValueError(f"system {system.id} has no proxy (System.proxy)")
    proxy = get(system.proxy)
    if proxy.family != system.family:
        raise ValueError(f"proxy {proxy.id} has obstacle family {proxy.family}, "
                         f"system {system.id} {system.family}")
    return World(proxy.id, [o.to_dict() for o in world.obstacles])


def lift_path(proxy_path: np.ndarray, w_start: np.ndarray, w_goal: np.ndarray) -> np.ndarray:
    """(K, k) proxy path -> (max(K, 2), k + m) path whose last ``m`` coordinates go from
    ``w_start`` to ``w_goal`` linearly in the proxy path's arc length (evenly over the
    waypoints where that length is 0)."""
    p = np.asarray(proxy_path, dtype=float)
    w_start, w_goal = np.asarray(w_start, dtype=float), np.asarray(w_goal, dtype=float)
    if p.ndim != 2 or len(p) == 0:
        raise ValueError(f"proxy path must be (K, k) with K >= 1, got shape {p.shape}")
    if len(p) == 1:
        p = np.vstack([p, p])
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))])
    t = s / s[-1] if s[-1] > 0 else np.linspace(0.0, 1.0, len(p))
    w = w_start + t[:, None] * (w_goal - w_start)
    w[-1] = w_goal  # the ends exactly, not up to rounding
    return np.hstack([p, w])


@njit(cache=True, nogil=True)
def _lift_join(p, start, goal, linked_start, linked_goal):
    """The full path of a query: ``start`` (if linked), ``p`` lifted from ``start``'s to
    ``goal``'s trailing coordinates (as :func:`lift_path`), ``goal`` (if linked), with
    repeated consecutive points dropped (at least two rows); returns ``(path, length)``."""
    n, k = p.shape
    d = start.shape[0]
    m = max(n, 2)
    s = np.zeros(m)
    for i in range(1, m):
        a = p[min(i, n - 1)]
        b = p[min(i - 1, n - 1)]
        acc = 0.0
        for j in range(k):
            acc += (a[j] - b[j]) ** 2
        s[i] = s[i - 1] + math.sqrt(acc)
    rows = np.empty((m + 2, d))
    r = 0
    if linked_start:
        rows[0] = start
        r = 1
    for i in range(m):
        t = s[i] / s[m - 1] if s[m - 1] > 0.0 else i / (m - 1)
        q = p[min(i, n - 1)]
        for j in range(k):
            rows[r, j] = q[j]
        for j in range(k, d):
            rows[r, j] = goal[j] if i == m - 1 else start[j] + t * (goal[j] - start[j])
        r += 1
    if linked_goal:
        rows[r] = goal
        r += 1
    out = np.empty((r, d))
    out[0] = rows[0]
    c = 1
    length = 0.0
    for i in range(1, r):
        acc = 0.0
        same = True
        for j in range(d):
            dj = rows[i, j] - out[c - 1, j]
            acc += dj * dj
            if dj != 0.0:
                same = False
        if same:
            continue
        out[c] = rows[i]
        length += math.sqrt(acc)
        c += 1
    if c == 1:  # the arm and the wrist still: a zero-length path of two points
        out[1] = out[0]
        c = 2
    return out[:c].copy(), length


#: codes of :func:`fused_wrist_query` besides 0 (answered) and :data:`~nscdf.plan._fused.NO_PATH`
_PYTHON = 1  # the query goes through WristHybridPlanner's Python steps from the start
_START_UNLINKED, _GOAL_UNLINKED = 4, 5  # no checked segment links that end
_LINK_CALL = 3  # _link_ends: a row or verdict that the Python steps must handle


@njit(cache=True, nogil=True)
def _link_ends(ends, modes, proxy_ends, linked, k, k_near, entry, centres, radii, alive,
               proxy_checker, checker):
    """Steps 1 and 2 of the module docstring for both query ends in compiled code, the same
    arithmetic as :meth:`WristHybridPlanner._link` and the same verdicts as its validators.

    Args:
        ends: (2, D) full configurations.
        modes: per end, 0: ``ends[i, :k]`` is passed as it is if the proxy's checker finds
            it free (a one-state segment), else linked; 1: linked; 2: left as it is
            (``proxy_ends[i]`` and ``linked[i]`` not touched).
        proxy_ends, linked: (2, k) and (2,) outputs.
        k, k_near, entry: the proxy's dimension, the candidates per linked end, the entry
            fraction of :func:`~nscdf.plan._kernels.surface_targets`.
        centres, radii, alive: the proxy roadmap.
        proxy_checker, checker: the compiled checkers' kernel bundles
            (:meth:`~nscdf.collision.CompiledChecker.kernel_bundle`) of the proxy's world
            and the full system's.

    Returns:
        ``(code, segments checked)``: 0 done; 1 or 2 (end 0 or 1) no candidate segment
        free (the other end may be unfinished); :data:`_LINK_CALL` a row outside the
        checkers' limits or a checker error (the Python steps name it).
    """
    pres, pfm, pflo, pfhi, pG, pfam, pmodel, pmov, pfix, perr, plo, phi = proxy_checker
    res, fm, flo, fhi, G, fam, model, mov, fix, err, lo, hi = checker
    d = ends.shape[1]
    m = centres.shape[0]
    n_checks = 0
    one = np.empty((1, k))
    free1 = np.zeros(1, dtype=np.bool_)
    dist = np.empty(m)
    key = np.empty(m)
    for i in range(2):
        if modes[i] == 2:
            continue
        for j in range(k):
            proxy_ends[i, j] = ends[i, j]
            one[0, j] = ends[i, j]
        linked[i] = False
        if modes[i] == 0:
            if not _rows_inside(one, one, plo, phi):
                return _LINK_CALL, n_checks
            free1[0] = False
            _segments_kernel(one, one, pres, True, pfm, pflo, pfhi, pG, pfam, pmodel, pmov,
                             pfix, perr, free1)
            if perr[0]:
                return _LINK_CALL, n_checks
            if free1[0]:
                continue
        for c in range(m):  # WristHybridPlanner._link
            acc = 0.0
            for j in range(k):
                x = centres[c, j] - one[0, j]
                acc += x * x
            dist[c] = math.sqrt(acc)
            key[c] = dist[c] - radii[c] if alive[c] else np.inf
        near = nearest_keys(key, min(k_near, m))
        n = near.shape[0]
        if n == 0:
            return 1 + i, n_checks
        _, targets = surface_targets(one[0], centres, np.maximum(radii, 0.0), dist, near, entry)
        a = np.empty((n, d))
        b = np.empty((n, d))
        for s in range(n):
            for j in range(d):
                a[s, j] = ends[i, j]
                b[s, j] = targets[s, j] if j < k else ends[i, j]
        if not _rows_inside(a, b, lo, hi):
            return _LINK_CALL, n_checks
        free = np.zeros(n, dtype=np.bool_)
        _segments_kernel(a, b, res, True, fm, flo, fhi, G, fam, model, mov, fix, err, free)
        if err[0]:
            return _LINK_CALL, n_checks
        found = -1
        for s in range(n):
            if free[s]:
                found = s
                break
        if found < 0:
            return 1 + i, n_checks + n
        n_checks += found + 1
        for j in range(k):
            proxy_ends[i, j] = targets[found, j]
        linked[i] = True
    return 0, n_checks


@njit(cache=True, nogil=True)
def fused_wrist_query(start, goal, checked, star, wrist, inner):
    """:meth:`WristHybridPlanner.plan` in one compiled call: the ends' links
    (:func:`_link_ends`), the proxy's one-call query (:func:`~nscdf.plan._fused.fused_query`,
    again with the full robot's links where it fails as in step 3) and the lift
    (:func:`_lift_join`); the same steps and arithmetic as the Python ones, without a
    Python call between them.

    Args:
        start, goal: (D,) float64 full configurations.
        checked: link both ends by checked segments (``checked_ends``).
        star: the proxy planner's PBRM* (its ``star``).
        wrist: boxed ``(k, k_near, entry, centres, radii, alive, proxy_checker, checker,
            lower, upper, clock)`` (:func:`_link_ends`; the full system's limits;
            :func:`~nscdf.plan._fused.monotonic_clock`).
        inner: the proxy planner's boxed arguments of ``fused_query``.

    Returns:
        ``(code, path, length, proxy path, proxy length, corridor centres, corridor radii,
        collision checks, proxy collision checks, times (7,))``: code 0 answered (times:
        start, links done, the proxy query's five), :data:`~nscdf.plan._fused.NO_PATH`
        the proxy planner's failure, :data:`_START_UNLINKED` / :data:`_GOAL_UNLINKED` an end
        no checked segment links, :data:`_PYTHON` anything else (the Python steps answer it
        from the start).
    """
    k, k_near, entry, centres, radii, alive, proxy_checker, checker, lower, upper, clock = wrist.args
    clock, clock_buf, clock_id = clock
    times = np.zeros(7)
    times[0] = _now(clock, clock_buf, clock_id)
    d = lower.shape[0]
    empty = np.zeros((0, d))
    empty_k = np.zeros((0, k))
    empty_r = np.zeros(0)
    if start.shape[0] != d or goal.shape[0] != d:
        return _PYTHON, empty, 0.0, empty_k, 0.0, empty_k, empty_r, 0, 0, times
    ends = np.empty((2, d))
    for j in range(d):
        xs, xg = start[j], goal[j]
        if not (math.isfinite(xs) and math.isfinite(xg) and lower[j] <= xs <= upper[j]
                and lower[j] <= xg <= upper[j]):
            return _PYTHON, empty, 0.0, empty_k, 0.0, empty_k, empty_r, 0, 0, times
        ends[0, j] = xs
        ends[1, j] = xg
    modes = np.full(2, 1 if checked else 0, dtype=np.int64)
    proxy_ends = np.empty((2, k))
    linked = np.zeros(2, dtype=np.bool_)
    code, n_links = _link_ends(ends, modes, proxy_ends, linked, k, k_near, entry, centres,
                               radii, alive, proxy_checker, checker)
    n_checks = 2 + n_links
    if code == _LINK_CALL:
        return _PYTHON, empty, 0.0, empty_k, 0.0, empty_k, empty_r, 0, 0, times
    if code:
        return 3 + code, empty, 0.0, empty_k, 0.0, empty_k, empty_r, n_checks, 0, times
    times[1] = _now(clock, clock_buf, clock_id)
    icode, ipath, ilen, cc, cr, inc, it = fused_query(proxy_ends[0].copy(), proxy_ends[1].copy(),
                                                      False, star, inner)
    n_checks += inc
    if icode == NO_PATH and not (linked[0] and linked[1]):
        # step 3: the proxy could not link an end it found free; the full robot's links
        retry = proxy_ends.copy()
        again = linked.copy()
        for i in range(2):
            if not linked[i]:
                modes[i] = 1
                modes[1 - i] = 2
                code, n_links = _link_ends(ends, modes, retry, again, k, k_near, entry,
                                           centres, radii, alive, proxy_checker, checker)
                n_checks += n_links
                if code == _LINK_CALL:
                    return _PYTHON, empty, 0.0, empty_k, 0.0, empty_k, empty_r, 0, 0, times
                if code:  # not linked: that end stays as it was
                    for j in range(k):
                        retry[i, j] = proxy_ends[i, j]
                    again[i] = False
        changed = False
        for i in range(2):
            for j in range(k):
                if retry[i, j] != proxy_ends[i, j]:
                    changed = True
        if changed:
            linked = again
            times[1] = _now(clock, clock_buf, clock_id)  # the first answer and the links: connect
            icode, ipath, ilen, cc, cr, inc, it = fused_query(retry[0].copy(), retry[1].copy(),
                                                              False, star, inner)
            n_checks += inc
    for j in range(5):
        times[2 + j] = it[j]
    if icode == NO_PATH:
        return NO_PATH, empty, 0.0, empty_k, 0.0, empty_k, empty_r, n_checks, inc, times
    if icode:
        return _PYTHON, empty, 0.0, empty_k, 0.0, empty_k, empty_r, 0, 0, times
    path, length = _lift_join(ipath, start, goal, linked[0], linked[1])
    return 0, path, length, ipath, ilen, cc, cr, n_checks, inc, times


class WristHybridPlanner:
    """PBRM / PBRM* of a system with a proxy, through a planner of the proxy (see the module
    docstring).

    Args:
        system: the full system (``system.proxy`` set).
        world: its world.
        proxy_planner: a built :class:`~nscdf.plan.api.Planner` (``pbrm``, ``pbrm_star`` or
            ``pbrm_star_shortcut``) of the proxy system in :func:`proxy_world`.
        resolution: motion-validation resolution of the checked end links (planned units).
        k_neighbors: proxy roadmap vertices tried per linked end.
    """

    def __init__(self, system: System, world: World, proxy_planner, resolution: float,
                 k_neighbors: int) -> None:
        if system.proxy is None or proxy_planner.system.id != system.proxy:
            raise ValueError(f"proxy planner of {proxy_planner.system.id} does not plan "
                             f"system {system.id}'s proxy {system.proxy}")
        self.system, self.world = system, world
        self.proxy_planner = proxy_planner
        self.k = proxy_planner.system.dof
        self.k_neighbors = int(k_neighbors)
        self.name = proxy_planner.name
        self._inner = proxy_planner._backend.impl  # the proxy's PBRMPlanner
        self._proxy_free = CompiledChecker(proxy_planner.system, n_threads=1).segments_validator(
            proxy_planner.world, resolution)
        self.segment_checker = CompiledChecker(system, n_threads=1).segments_validator(
            world, resolution)
        self.last_proxy_result: PlanResult | None = None
        q = np.ascontiguousarray(((system.lower + system.upper) / 2)[None], dtype=float)
        self.segment_checker(q, q, True)  # the first calls' dispatch is offline work
        self._proxy_free(q[:, : self.k].copy(), q[:, : self.k].copy())
        _lift_join(q[:, : self.k].copy(), q[0], q[0], True, True)
        # the query in one compiled call (fused_wrist_query) where the proxy planner has one
        self._fused = None
        self._fused_entry = None
        inner = self._inner
        proxy_bundle = CompiledChecker(proxy_planner.system, n_threads=1).kernel_bundle(
            proxy_planner.world, resolution)
        bundle = CompiledChecker(system, n_threads=1).kernel_bundle(world, resolution)
        clock = monotonic_clock()
        if (proxy_bundle is not None and bundle is not None and clock is not None
                and inner._fused is not None and not inner.rrt_bridge_time > 0):
            self._fused = box_args((
                self.k, self.k_neighbors, HYBRID_ENTRY, inner._centres, inner._radii,
                inner._alive, proxy_bundle, bundle,
                np.ascontiguousarray(system.lower, dtype=float),
                np.ascontiguousarray(system.upper, dtype=float), clock))
            args = (q[0].copy(), q[0].copy(), False, inner.star, self._fused, inner._fused)
            fused_wrist_query(*args)  # compiled (or loaded) here, offline
            self._fused_entry = compiled_entry(fused_wrist_query, args)

    def invalidate(self, points: np.ndarray) -> int:
        """Roadmap repair (:meth:`nscdf.plan.PBRMPlanner.invalidate`) at the proxy
        configurations of colliding full configurations: where the full robot collides, its
        proxy does too, so a proxy ball containing such a point is wrong."""
        pts = np.asarray(points, dtype=float).reshape(-1, self.system.dof)
        return self._inner.invalidate(pts[:, : self.k])

    def _link(self, end: np.ndarray) -> tuple[np.ndarray | None, int]:
        """A proxy point reached from ``end`` by a checked straight segment of the full
        robot (wrist held), nearest proxy vertex surface first; ``(None, n)`` if none of
        the ``k_neighbors`` candidates is reachable (``n``: segments checked)."""
        inner = self._inner
        c, r, alive = inner._centres, inner._radii, inner._alive
        if not len(c):
            return None, 0
        e3 = np.ascontiguousarray(end[: self.k])
        dist = np.linalg.norm(c - e3, axis=1)
        key = np.where(alive, dist - r, np.inf)
        near = nearest_keys(key, min(self.k_neighbors, len(c)))
        near = near[np.isfinite(key[near])]
        if not len(near):
            return None, 0
        _, targets = surface_targets(e3, c, np.maximum(r, 0.0), dist, near, HYBRID_ENTRY)
        a = np.repeat(end[None], len(near), axis=0)
        b = np.hstack([targets, a[:, self.k:]])
        ok = self.segment_checker(a, b, True)
        if not ok.any():
            return None, len(near)
        i = int(np.argmax(ok))
        return targets[i], i + 1

    def plan(self, start: np.ndarray, goal: np.ndarray, checked_ends: bool = False) -> PlanResult:
        """Answer one query of the full system (``start``, ``goal``: (D,) and free; the
        :class:`~nscdf.plan.api.Planner` checks them). With ``checked_ends`` both ends are
        linked by checked segments of the full robot even where the proxy is free (the
        repair of a rejected path)."""
        t0 = time.perf_counter()
        if (self._fused_entry is not None and self._inner._fused is not None
                and _plain_vector(start) and _plain_vector(goal)):
            done = self._plan_fused(start, goal, bool(checked_ends), t0)
            if done is not None:
                return done
        start = np.asarray(start, dtype=float)
        goal = np.asarray(goal, dtype=float)
        ends = np.stack([start, goal])
        proxy_ends = ends[:, : self.k].copy()
        # each proxy end free for the proxy's compiled checker (a one-state segment)
        free = (self._proxy_free(proxy_ends, proxy_ends) if not checked_ends
                else np.zeros(2, dtype=bool))
        linked = [False, False]
        n_checks = 2
        for i, what in enumerate(("start", "goal")):
            if free[i]:
                continue
            point, n = self._link(ends[i])
            n_checks += n
            if point is None:
                return failure(self.name, self.system.dof, (time.perf_counter() - t0) * 1e3,
                               f"{what}: no checked segment of {self.system.id} reaches one of "
                               f"the {self.k_neighbors} nearest vertices of the "
                               f"{self.proxy_planner.system.id} roadmap",
                               n_collision_checks=n_checks)
            proxy_ends[i] = point
            linked[i] = True
        t_link = time.perf_counter()
        try:
            res = self._inner.plan(proxy_ends[0], proxy_ends[1])
            n_checks += int(res.n_collision_checks)
            if not res.success and not all(linked):
                # the proxy could not link an end it found free (its sphere sweeps through an
                # obstacle on every segment tried): the full robot's checked links, wrist
                # held, reach more of the proxy roadmap; one more proxy query if they do
                retry = proxy_ends.copy()
                for i in range(2):
                    if not linked[i]:
                        point, n = self._link(ends[i])
                        n_checks += n
                        if point is not None:
                            retry[i], linked[i] = point, True
                if not np.array_equal(retry, proxy_ends):
                    t_link = time.perf_counter()  # the first answer and the links: connect
                    res = self._inner.plan(retry[0], retry[1])
                    n_checks += int(res.n_collision_checks)
        except ValueError as exc:
            return failure(self.name, self.system.dof, (time.perf_counter() - t0) * 1e3,
                           f"{self.proxy_planner.system.id} planner: {exc}",
                           n_collision_checks=n_checks)
        self.last_proxy_result = res
        if not res.success:
            return failure(self.name, self.system.dof, (time.perf_counter() - t0) * 1e3,
                           f"{self.proxy_planner.system.id} planner: {res.message}",
                           n_collision_checks=n_checks,
                           phases_ms={"connect": (t_link - t0) * 1e3 + res.phases_ms.get("connect", 0.0)})
        path, length = _lift_join(np.ascontiguousarray(res.path, dtype=float), start, goal,
                                  linked[0], linked[1])
        t1 = time.perf_counter()
        phases = dict(res.phases_ms)
        phases["connect"] = phases.get("connect", 0.0) + (t_link - t0) * 1e3
        phases["lift"] = (t1 - t_link) * 1e3 - res.time_ms
        return PlanResult(success=True, path=path, length=float(length), time_ms=(t1 - t0) * 1e3,
                          phases_ms=phases, planner=self.name, n_collision_checks=n_checks)


    def _plan_fused(self, start: np.ndarray, goal: np.ndarray, checked: bool,
                    t0: float) -> PlanResult | None:
        """:meth:`plan` in one compiled call (:func:`fused_wrist_query`); None when the
        call leaves the query to the Python steps."""
        inner = self._inner
        (code, path, length, ipath, ilen, cc, cr, n_checks, inner_checks,
         t) = self._fused_entry(start, goal, checked, inner.star, self._fused, inner._fused)
        if code == _PYTHON:
            return None
        t1 = time.perf_counter()
        proxy = self.proxy_planner.system.id
        if code in (_START_UNLINKED, _GOAL_UNLINKED):
            what = "start" if code == _START_UNLINKED else "goal"
            return failure(self.name, self.system.dof, (t1 - t0) * 1e3,
                           f"{what}: no checked segment of {self.system.id} reaches one of "
                           f"the {self.k_neighbors} nearest vertices of the {proxy} roadmap",
                           n_collision_checks=int(n_checks))
        t_link, ti0, ti1, ti2, ti3, ti4 = t[1:].tolist()
        connect = (t_link - t0 + ti1 - ti0) * 1e3
        if code == NO_PATH:
            self.last_proxy_result = failure(
                inner.name, self.k, (ti2 - ti0) * 1e3,
                "no path between start and goal in the roadmap",
                phases_ms={"connect": (ti1 - ti0) * 1e3, "search": (ti2 - ti1) * 1e3},
                n_collision_checks=int(inner_checks))
            return failure(self.name, self.system.dof, (t1 - t0) * 1e3,
                           f"{proxy} planner: no path between start and goal in the roadmap",
                           n_collision_checks=int(n_checks), phases_ms={"connect": connect})
        star = inner.star
        shortcut = star and bool(inner.hybrid_shortcut or inner.corner_cuts)
        inner_phases = {"connect": (ti1 - ti0) * 1e3, "search": (ti2 - ti1) * 1e3,
                        "optimize": (ti3 - ti2) * 1e3 if star else 0.0,
                        "shortcut": (ti4 - ti3) * 1e3 if shortcut else 0.0}
        self.last_proxy_result = PlanResult(
            success=True, path=ipath, length=float(ilen), time_ms=(ti4 - ti0) * 1e3,
            phases_ms=inner_phases, planner=inner.name, corridor_centres=cc,
            corridor_radii=cr, n_collision_checks=int(inner_checks))
        phases = {**inner_phases, "connect": connect, "lift": (t1 - ti4) * 1e3}
        return PlanResult(success=True, path=path, length=float(length), time_ms=(t1 - t0) * 1e3,
                          phases_ms=phases, planner=self.name, n_collision_checks=int(n_checks))


class WristBackend:
    """The :class:`~nscdf.plan.api.Planner` backend of PBRM / PBRM* for a system with a
    proxy and a field of the proxy (``field.dim == proxy.dof``)."""

    uses_field = True
    uses_checker = False

    def __init__(self, p) -> None:
        from nscdf.plan.api import Planner  # (api imports this module lazily)

        self.p = p
        proxy = get(p.system.proxy)
        self.proxy_planner = Planner(p.name, proxy, proxy_world(p.system, p.world), field=p.field,
                                     roadmap=p.roadmap, settings=p.settings, build=False)
        self.impl: WristHybridPlanner | None = None

    def build(self) -> dict:
        t0 = time.perf_counter()
        info = self.proxy_planner.build()
        self.p.roadmap = self.proxy_planner.roadmap
        self.impl = WristHybridPlanner(self.p.system, self.p.world, self.proxy_planner,
                                       resolution=self.p.settings.resolution,
                                       k_neighbors=self.p.settings.k_neighbors)
        return {**info, "build_s": time.perf_counter() - t0, "proxy": self.proxy_planner.system.id}

    def plan(self, start: np.ndarray, goal: np.ndarray) -> PlanResult:
        return self.impl.plan(start, goal)
