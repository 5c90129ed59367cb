"""The PBRM and PBRM* planners: online query over a ball roadmap (paper Sec. 4.2 and
Appendix E).

A query (paper "Query phase"):

1. *connect*: compute the start and goal balls (one batched field call); link each to every
   roadmap ball it intersects; if there is none, link it to those of its ``k_neighbors``
   nearest centres whose straight segment is proven free by sphere tracing; link start and
   goal directly if their balls intersect;
2. *search*: shortest path over ball centres (all-pairs table or A*, see
   :mod:`nscdf.plan.query`), giving the corridor ``[B(start), B_1..B_k, B(goal)]``. With
   the all-pairs table the traced links are validated lazily (``lazy_links``, default):
   the best start-goal combination over the untested links is found first and only its
   links are traced; a blocked link is dropped and the next best combination tried. The
   answer is the eager one (the cheapest combination of links that are all free), for a
   fraction of the tracing: one or two segments instead of up to ``2 k_neighbors``;
3. PBRM returns the centre path ``start -> c_1 .. c_k -> goal``; PBRM* additionally solves
   the corridor program (Appendix E) and returns the shorter, verified path (the centre
   path is kept if the program fails or is not shorter); with a segment checker it then
   shortens its checked pieces (``hybrid_shortcut``) and cuts its corners by checked
   segments (``corner_cuts``), which leaves the corridor where they apply.

Every consecutive pair of corridor balls is joined either by intersection (the centre
segment is covered by the two balls) or by a traced straight segment between their centres
(polytope edges and traced query links). For PBRM* the corridor is split at traced
segments: each run of intersecting balls is optimised between fixed end points (start,
goal, or the centre where a traced segment attaches).

Example:
    >>> import numpy as np
    >>> from nscdf.plan.analytic import SphereWorldField
    >>> from nscdf.plan.roadmap import build_roadmap
    >>> f = SphereWorldField(np.array([[0.0, 0.0]]), np.array([0.4]))
    >>> lo, hi = -np.ones(2), np.ones(2)
    >>> planner = PBRMPlanner(f, lo, hi, build_roadmap(f, lo, hi, n_balls=60, rng=0), star=True)
    >>> res = planner.plan(np.array([-0.8, 0.0]), np.array([0.8, 0.0]))
    >>> res.success, res.planner
    (True, 'pbrm_star')
"""

from __future__ import annotations

import itertools
import logging
import math
import time
import zlib
from dataclasses import replace
from typing import TYPE_CHECKING

import numpy as np

from nscdf._boxed import compiled_entry
from nscdf.plan._kernels import (
    ball_scan,
    best_pair,
    checked_runs,
    corridor_of,
    distinct_consecutive,
    lens_inside,
    nearest_keys,
    optimise_corridor,
    polyline_length,
    prune_corridor,
    surface_targets,
)
from nscdf.plan.corridor import CorridorSolver
from nscdf.plan.field import DistanceField
from nscdf.plan.query import RoadmapGraph
from nscdf.plan.result import (
    PlanResult,
    check_corner_cut,
    corner_cut,
    failure,
    greedy_shortcut,
    path_length,
)
from nscdf.plan.roadmap import OVERLAP_TOL, Roadmap
from nscdf.plan.tracing import effective_radius, segments_free, trace_chains

__all__ = ["PBRMPlanner"]

logger = logging.getLogger(__name__)

if TYPE_CHECKING:
    from nscdf.plan._fused import FusedStatic

_BALL, _SEGMENT = 0, 1  # how consecutive corridor balls are joined


#: a hybrid connection enters a roadmap ball at this fraction of its radius from the centre
HYBRID_ENTRY = 0.9
#: an RRT link (PBRMPlanner._rrt_link) reaches a radius-0 hybrid vertex when it gets this
#: close to it (planned units); a checked segment covers the rest
HYBRID_REACH = 0.05


def _plain_vector(q) -> bool:
    """Whether ``q`` is an array the one-call query takes as it is (float64, 1-D,
    C-contiguous, aligned, writeable: the types of its compiled entry point)."""
    if type(q) is not np.ndarray or q.dtype is not _F64 or q.ndim != 1:
        return False
    f = q.flags
    return f.c_contiguous and f.aligned and f.writeable


_F64 = np.dtype(np.float64)


class PBRMPlanner:
    """Multi-query planner over a PBRM roadmap.

    Args:
        field: signed distance field (``DistanceField`` protocol).
        lower: (D,) joint lower limits.
        upper: (D,) joint upper limits.
        roadmap: a roadmap built for this field and these limits.
        k_neighbors: nearest centres tried by straight segments when a query ball
            intersects no roadmap ball (paper: m = 10).
        star: False for PBRM (centre path), True for PBRM* (corridor program).
        search: ``"apsp"`` (precomputed all-pairs table, default) or ``"astar"``.
        corridor_backend: ``"clarabel"`` (default) or ``"cvxpy"`` for PBRM*.
        corridor_gap: the relative optimality gap within which the string-pulled corridor
            path must be certified (:class:`~nscdf.plan.corridor.CorridorSolver`'s
            ``pull_tol``); a corridor it does not certify goes to the conic program.
        trace_eps: sphere-tracing failure radius.
        trace_max_steps: sphere-tracing step limit.
        segment_checker: optional ``(a (S, D), b (S, D)) -> (S,) bool`` proving straight
            segments free with a conventional collision checker. With it, a start or goal
            that the field cannot certify (effective radius <= 0, e.g. inside the safety
            margin) is connected to its nearest roadmap centres by checked segments: the
            paper's hybrid planning (Sec. 5, "Hybrid path planning"). Without it, such a
            query raises ValueError. It is also the fallback when the field proves no
            link of an end: checked segments to the ``k_fallback`` nearest ball surfaces.
        cover_segments: PBRM* covers traced segment joins by ball chains.
        k_fallback: ball surfaces tried by checked segments before the RRT fallback.
        rrt_time: seconds of OMPL's RRT (:class:`~nscdf.plan.ompl_adapters.BallRegionRRT`,
            motions checked by ``segment_checker``) from a query end that no straight
            segment links, until it enters a roadmap ball; 0 disables it.
        rrt_bridge_time: seconds of the same RRT from the start into the goal's roadmap
            component when the roadmap holds them apart; 0 (default) disables it: in
            cluttered worlds most such queries have no solution at all, and each would
            spend the whole budget.
        shortcut: PBRM* only, needs ``segment_checker``: after the corridor program, the
            path is shortened greedily by straight segments between its vertices that the
            conventional checker proves free (:meth:`_shortcut`); the result then leaves the
            ball corridor where a shortcut was taken. Off by default (the paper's PBRM*).
        hybrid_shortcut: PBRM* only, needs ``segment_checker``: after the corridor program,
            greedy checked shortcuts on the path's hybrid pieces only (:meth:`_shortcut_hybrid`:
            the runs of checked segments through radius-0 corridor points, i.e. hybrid
            vertices, RRT states and hybrid ends), which the corridor program cannot shorten;
            the pieces inside balls are the program's. Implied by ``shortcut``. Off by default
            (also in :class:`~nscdf.plan.api.PlannerSettings`, whose corner cuts with
            ``corner_full`` drop such vertices where their neighbours see each other).
        path_shortcut: optional ``path (n, D) -> (kept indices, segments checked)``, the
            greedy shortcut of :meth:`_shortcut` by the same checker in one call (e.g.
            :meth:`nscdf.collision.CompiledChecker.shortcut`); the same result as the loop
            over ``segment_checker``, which is used without it.
        corner_cuts: PBRM* only, needs ``segment_checker``: passes of corner cutting
            (:func:`~nscdf.plan.result.corner_cut`) over the whole path after the corridor
            program and the shortcuts: at each corner a checked segment between points on
            its two segments (``corner_fraction`` of the longer one from the corner)
            replaces it, and the result leaves the corridor there; corners whose excess over
            the straight line is at most ``corner_min_excess`` of it are not tried; with
            ``corner_full`` the segment between the corner's neighbours is tried first (the
            corner dropped; :class:`~nscdf.plan.api.PlannerSettings` sets it). 0 (default
            here; the paper's PBRM*) disables it; ``PlannerSettings`` sets 2.
        corner_fraction, corner_min_excess, corner_full: see ``corner_cuts``.
        resolution: the resolution at which ``segment_checker`` checks a segment's states
            (``densify``'s): corner cuts place their points on those states
            (:func:`~nscdf.plan.result.corner_cut`), so that the pieces they keep are
            proven at it too. None: anywhere on the segment.
        path_corner_cut: optional ``(path, passes, fraction, min_excess, full) -> (path,
            segments checked)``, the same corner cutting by the same checker in one call (e.g.
            :func:`nscdf.plan.corner.corner_cut_validator`); the loop over
            ``segment_checker`` is used without it.
        compiled_connect: use the field's ``connect_ends`` (the learned field's compiled
            connect step: end values, ball scans and traced links in one call) when it has
            one; the same results as the op-by-op path, which False forces.
        lazy_links: trace a query end's candidate links only as the search needs them
            (see the module docstring; needs ``search="apsp"``, otherwise every candidate
            is traced first). The same paths as eager tracing, which False forces.
        compiled_optimise: PBRM*'s corridor cover, pruning and closed-form run answers in
            compiled calls (:meth:`_optimise_compiled`); a corridor with a run that needs a
            conic program goes through the general code. The same paths as that code,
            which False forces.
        fused_checker: the compiled checker's kernel arguments for this world
            (:meth:`nscdf.collision.CompiledChecker.kernel_bundle`), when
            ``segment_checker``, ``path_shortcut`` and ``path_corner_cut`` are that
            checker's segment, shortcut and corner-cut forms: with it and a learned field
            that runs small batches in numba, a query is answered in one compiled call (:mod:`nscdf.plan._fused`; the same
            result, a query it does not cover answered op by op).
        compiled_query: use that call when it is available; False forces the op-by-op
            query.
    """

    def __init__(
        self,
        field: DistanceField,
        lower: np.ndarray,
        upper: np.ndarray,
        roadmap: Roadmap,
        k_neighbors: int = 10,
        star: bool = False,
        search: str = "apsp",
        corridor_backend: str = "clarabel",
        corridor_gap: float = 1e-6,
        trace_eps: float = 1e-4,
        trace_max_steps: int = 2000,
        segment_checker=None,
        cover_segments: bool = True,
        k_fallback: int = 50,
        shortcut: bool = False,
        hybrid_shortcut: bool = False,
        path_shortcut=None,
        corner_cuts: int = 0,
        corner_fraction: float = 0.5,
        corner_min_excess: float = 0.05,
        corner_full: bool = False,
        resolution: float | None = None,
        path_corner_cut=None,
        rrt_time: float = 0.1,
        rrt_bridge_time: float = 0.0,
        compiled_connect: bool = True,
        lazy_links: bool = True,
        compiled_optimise: bool = True,
        fused_checker: tuple | None = None,
        compiled_query: bool = True,
    ) -> None:
        if shortcut and segment_checker is None:
            raise ValueError("shortcut needs a segment_checker (the conventional checker)")
        if hybrid_shortcut and segment_checker is None:
            raise ValueError("hybrid_shortcut needs a segment_checker (the conventional checker)")
        self.shortcut = bool(shortcut)
        self.path_shortcut = path_shortcut
        self.hybrid_shortcut = bool(hybrid_shortcut) and not self.shortcut
        (self.corner_cuts, self.corner_fraction, self.corner_min_excess,
         self.corner_full) = check_corner_cut(corner_cuts, corner_fraction, corner_min_excess,
                                              corner_full)
        if self.corner_cuts and segment_checker is None:
            raise ValueError("corner_cuts needs a segment_checker (the conventional checker)")
        self.path_corner_cut = path_corner_cut
        if resolution is not None and not (isinstance(resolution, (int, float, np.floating))
                                           and 0 < resolution < math.inf):
            raise ValueError(f"resolution must be a positive number, got {resolution!r}")
        self.resolution = None if resolution is None else float(resolution)
        self.lazy_links = bool(lazy_links)
        self.field = field
        self._connect_ends = getattr(field, "connect_ends", None) if compiled_connect else None
        self._trace_links_compiled = getattr(field, "trace_links", None) if compiled_connect else None
        self._lazy_compiled = getattr(field, "lazy_links", None) if compiled_connect else None
        self.cover_segments = bool(cover_segments)
        self.segment_checker = segment_checker
        self.dim = int(field.dim)
        self.lower = np.asarray(lower, dtype=float).reshape(-1)
        self.upper = np.asarray(upper, dtype=float).reshape(-1)
        if self.lower.shape != (self.dim,) or self.upper.shape != (self.dim,):
            raise ValueError(f"lower/upper must have shape ({self.dim},)")
        if not (np.all(np.isfinite(self.lower)) and np.all(np.isfinite(self.upper))):
            raise ValueError("joint limits must be finite")
        self._lower_list, self._upper_list = self.lower.tolist(), self.upper.tolist()
        if roadmap.dim != self.dim:
            raise ValueError(f"roadmap dimension {roadmap.dim} != field dimension {self.dim}")
        if search not in ("apsp", "astar"):
            raise ValueError(f"unknown search {search!r}; choose 'apsp' or 'astar'")
        self.roadmap = roadmap
        self.k_neighbors = int(k_neighbors)
        self.k_fallback = int(k_fallback)
        self.rrt_time, self.rrt_bridge_time = float(rrt_time), float(rrt_bridge_time)
        for name, v in (("rrt_time", self.rrt_time), ("rrt_bridge_time", self.rrt_bridge_time)):
            if not (v >= 0 and math.isfinite(v)):
                raise ValueError(f"{name} must be a non-negative number of seconds, got {v}")
        self._rrt = None  # created on first use
        self.star = bool(star)
        self.trace_eps = float(trace_eps)
        self.trace_max_steps = int(trace_max_steps)
        self.graph = RoadmapGraph(roadmap)
        self.search = search if (search == "astar" or self.graph.has_apsp) else "astar"
        self.corridor = CorridorSolver(corridor_backend, pull_tol=corridor_gap)
        self._centres = roadmap.centres
        self._centres_t = np.ascontiguousarray(self._centres.T)  # the connect step's scans
        self._radii = roadmap.radii
        self._alive = np.ones(roadmap.n_balls, dtype=bool)  # False: invalidated ball
        self._edge_alive = np.ones(len(roadmap.edges.reshape(-1, 2)), dtype=bool)
        # stored ball chains of polytope edges: (u, v) -> edge index
        self._edge_index: dict[tuple[int, int], int] = {}
        if roadmap.chain_ptr is not None:
            has = np.flatnonzero(np.diff(roadmap.chain_ptr) > 0)
            e = roadmap.edges.reshape(-1, 2)
            self._edge_index = {(int(e[k, 0]), int(e[k, 1])): int(k) for k in has}
        self.compiled_optimise = bool(compiled_optimise)
        self._chains = _chain_arrays(roadmap)
        self._fused_checker = fused_checker if compiled_query else None
        self._fused = self._fused_arguments()
        self._warm_up()

    def _fused_arguments(self) -> FusedStatic | None:
        """The fixed arguments of :func:`~nscdf.plan._fused.fused_query`
        (:class:`~nscdf.plan._fused.FusedStatic`), or None when this planner's query is not
        the one it composes."""
        kernel_args = getattr(self.field, "query_kernel_args", None)
        if (self._fused_checker is None or kernel_args is None or self.search != "apsp"
                or not self.lazy_links or self._connect_ends is None
                or self._lazy_compiled is None or self.segment_checker is None
                or self.shortcut or (self.hybrid_shortcut and self.path_shortcut is None)
                or (self.corner_cuts and self.path_corner_cut is None)
                or not (self.compiled_optimise and self.corridor.straight)):
            return None
        nets = kernel_args()
        # (imported here: nscdf.learn.field imports this package)
        from nscdf.plan._fused import GROW, fused_query_into, make_static, monotonic_clock

        self._fused_query, self._fused_grow, self._make_static = fused_query_into, GROW, make_static
        self._fused_entry = None  # its entry point, found after the first call
        # (these arguments, the answer's buffer, their box), made on first use
        self._fused_io: tuple | None = None
        if getattr(self, "_fused_out", None) is None:  # path and corridor: 1,024 rows in 3-D
            self._fused_out = np.empty(4096)
        clock = monotonic_clock()
        if nets is None or clock is None:
            return None
        nets, torch_threshold = nets
        adj, chains = self._chains
        co = self.corridor  # its settings and the margin as at construction, like the rest
        return make_static((
            float(self.field.margin), co.shrink, co.tol, co.pull_tol,
            co.pull_sweeps if co.pull else 0, co.pull_check, co.pull_relax,
            self.hybrid_shortcut, self.corner_cuts, self.corner_fraction, self.corner_min_excess,
            self.corner_full,
            self.k_neighbors, OVERLAP_TOL, HYBRID_ENTRY, _BALL, _SEGMENT,
            self.trace_eps, self.trace_max_steps, int(torch_threshold), 0.9, 1e-4, 64,
            self.lower, self.upper, self._centres, self._centres_t, self._radii, self._alive,
            self.graph.dist,
            self.graph.pred, self.cover_segments, *adj, self._edge_alive, *chains,
            tuple(self._fused_checker), clock, tuple(nets)))

    def _plan_fused(self, start: np.ndarray, goal: np.ndarray, star: bool, checked: bool,
                    t0: float) -> PlanResult | None:
        """The query in one compiled call (:mod:`nscdf.plan._fused`), which also checks
        ``start`` and ``goal`` ((D,) float64 arrays); None when the call leaves it to the
        op-by-op query (which names a bad input)."""
        io, out = self._fused_io, self._fused_out
        if io is None or io[0] is not self._fused or io[1] is not out:  # (a repair, a new buffer)
            io = self._fused_io = (self._fused, out, self._make_static((self._fused, out)))
        args = (start, goal, checked, star, io[2])
        if self._fused_entry is not None:  # the compiled overload, past numba's dispatch
            code, length, K, n, n_checks, _, t1, t2, t3, t4 = self._fused_entry(*args)
        else:
            code, length, K, n, n_checks, _, t1, t2, t3, t4 = self._fused_query(*args)
            self._fused_entry = compiled_entry(self._fused_query, args)
        if code == self._fused_grow:  # (answered again: that time counts)
            self._fused_out = np.empty(2 * (K + n) * (self.dim + 1))
            return self._plan_fused(start, goal, star, checked, t0)
        if code == 0:  # the answer, copied out of the planner's buffer
            a, b = K * self.dim, (K + n) * self.dim
            out = out[: b + n].copy()
            path, c, r = out[:a].reshape(K, self.dim), out[a:b].reshape(n, self.dim), out[b:]
        # the query's time ends here, with its answer in Python (as the OMPL baselines'):
        # the phases are read inside the call; from its last reading to here takes about
        # 2 us warm and 10-12 us cold, after other work (docs/design.md)
        t_end = time.perf_counter()
        if code == 2 and not self.rrt_bridge_time > 0:  # what the op-by-op query returns
            return failure("pbrm_star" if star else "pbrm", self.dim, (t_end - t0) * 1e3,
                           "no path between start and goal in the roadmap",
                           phases_ms={"connect": (t1 - t0) * 1e3, "search": (t2 - t1) * 1e3},
                           n_collision_checks=int(n_checks))
        if code:
            return None
        phases = {"connect": (t1 - t0) * 1e3, "search": (t2 - t1) * 1e3,
                  "optimize": (t3 - t2) * 1e3 if star else 0.0,
                  "shortcut": (t4 - t3) * 1e3 if star and (self.hybrid_shortcut or self.corner_cuts)
                  else 0.0}
        return PlanResult(
            success=True, path=path, length=float(length), time_ms=(t_end - t0) * 1e3,
            phases_ms=phases, planner="pbrm_star" if star else "pbrm", corridor_centres=c,
            corridor_radii=r, n_collision_checks=int(n_checks),
        )

    def _warm_up(self) -> None:
        """Run the query's compiled pieces once on roadmap data, so that their numba
        compilation (or cache load) is part of the offline set-up and not of the first
        query's time."""
        if not self.roadmap.n_balls:
            return
        i = int(np.argmax(self._radii))
        c = self._centres[i : i + 1]
        ball_scan(self._centres, self._radii, self._alive, c[0], 0.0, OVERLAP_TOL)
        nearest_keys(self._radii, 1)
        _prune_corridor(np.vstack([c, c]), np.array([1.0, 1.0]), np.array([_BALL], dtype=np.int8))
        lens_inside(np.vstack([c]), np.vstack([c, c]), np.ones(2), self.lower, self.upper, 0.0)
        if self.graph.has_apsp:
            self.graph.apsp_search(np.array([i]), np.zeros(1), np.array([i]), np.zeros(1), None)
        corridor_of(c[0], c[0], 0.0, 0.0, np.array([i]), self._centres, self._radii, _BALL, _BALL,
                    _BALL, _SEGMENT, OVERLAP_TOL)
        surface_targets(c[0], self._centres, self._radii, np.ones(len(self._radii)),
                        np.array([i]), HYBRID_ENTRY)
        path_length(np.vstack([c, c]))
        checked_runs(np.vstack([c, c, c]), np.vstack([c]), np.zeros(1))
        distinct_consecutive(np.vstack([c, c, c]))
        if self._radii[i] > 0:  # one field evaluation each (zero-length segment)
            segments_free(self.field, c, c, self.lower, self.upper, eps=self.trace_eps)
            trace_chains(self.field, c, c)
            if self._connect_ends is not None:  # both ends at the largest ball's centre
                self._connect_ends(np.vstack([c, c]), self.lower, self.upper, self._centres,
                                   self._radii, self._alive, self.k_neighbors, OVERLAP_TOL,
                                   self.trace_eps, self.trace_max_steps,
                                   centres_t=self._centres_t)
            if self._trace_links_compiled is not None:  # the lazy search's tracer
                self._trace_links_compiled(c, self.field(c), np.zeros(1, dtype=np.int64),
                                           np.array([i]), self._centres, self._radii,
                                           self.lower, self.upper, self.trace_eps,
                                           self.trace_max_steps)
            if self._lazy_compiled is not None and self.graph.has_apsp:
                one = np.array([[i], [i]], dtype=np.int64)
                self._lazy_compiled(np.vstack([c, c]), np.ones(2), self.graph.dist, one,
                                    np.ones(2, dtype=np.int64), np.ones(2, dtype=np.bool_),
                                    np.zeros((2, 1)), math.inf, self._centres, self._radii,
                                    self.lower, self.upper, self.trace_eps, self.trace_max_steps)
        if self._fused is not None and self._radii[i] > 0:  # the one-call query, both ends
            # at the largest ball's centre
            q = np.ascontiguousarray(c[0], dtype=np.float64)
            self._plan_fused(q, q.copy(), self.star, False, time.perf_counter())
        if self.star:
            self.corridor.warm_up(self.dim)
            if self.compiled_optimise and self._radii[i] > 0:  # a ball join, a traced one
                r2 = np.full(2, self._radii[i])
                for join in (_BALL, _SEGMENT):
                    self._optimise_compiled(np.vstack([c, c]), r2, np.array([join], dtype=np.int8),
                                            np.array([i, i]))

    @property
    def name(self) -> str:
        """``"pbrm_star"`` or ``"pbrm"``."""
        return "pbrm_star" if self.star else "pbrm"

    def plan_star(self, start: np.ndarray, goal: np.ndarray) -> PlanResult:
        """PBRM* query regardless of ``star``; see :meth:`plan`."""
        return self._plan(start, goal, star=True)

    def plan(self, start: np.ndarray, goal: np.ndarray, checked_ends: bool = False) -> PlanResult:
        """Answer one query (PBRM, or PBRM* if ``star``).

        Args:
            start: (D,) start configuration inside the limits.
            goal: (D,) goal configuration inside the limits.
            checked_ends: connect both ends by conventionally checked segments, as if they
                lay inside the margin (needs ``segment_checker``): no ball around an end and
                no field-traced link. The lazy repair uses it when the exact checker rejects
                a path whose collision lies in an end's ball or link, which removing roadmap
                balls cannot fix.

        Returns:
            A :class:`PlanResult`; ``success=False`` with a message when no path exists.

        Raises:
            ValueError: malformed, non-finite or out-of-limits input, start/goal in
                collision (non-positive effective radius) without ``segment_checker``, or
                ``checked_ends`` without ``segment_checker``.
        """
        return self._plan(start, goal, star=self.star, checked_ends=checked_ends)

    # ------------------------------------------------------------------ internals
    def _validate(self, q: np.ndarray, what: str) -> np.ndarray:
        q = np.asarray(q, dtype=float)
        if q.shape != (self.dim,):
            raise ValueError(f"{what} must have shape ({self.dim},), got {q.shape}")
        # plain floats: a handful of numpy reductions on (D,) cost more than the query's search
        for x, lo, hi in zip(q.tolist(), self._lower_list, self._upper_list, strict=True):
            if not math.isfinite(x):
                raise ValueError(f"{what} is not finite: {q}")
            if x < lo or x > hi:
                raise ValueError(f"{what} is outside the joint limits: {q}")
        return q

    def _scan(self, q: np.ndarray, r: float) -> tuple[np.ndarray, np.ndarray]:
        """Distances from ``q`` to every centre and the live roadmap vertices whose ball
        intersects ``B(q, r)``; hybrid vertices (radius 0) are reached by checked segments
        only."""
        return ball_scan(self._centres, self._radii, self._alive, q, r, OVERLAP_TOL)

    def invalidate(self, points: np.ndarray) -> int:
        """Lazy roadmap repair: drop what a conventional checker proved wrong.

        Every roadmap ball containing one of ``points`` (configurations in collision) loses
        its vertex and edges; every edge whose stored ball chain contains one, or whose
        straight centre segment passes through one (within 1e-9), loses that edge; the
        search tables are rebuilt. The change persists for later
        queries of this planner (the roadmap object itself is not modified).

        Args:
            points: (P, D) colliding configurations.

        Returns:
            Number of balls plus edges removed (0: none of the points lies in a ball or
            chain of the roadmap).
        """
        pts = np.atleast_2d(np.asarray(points, dtype=float))
        rm = self.roadmap
        e = rm.edges.reshape(-1, 2)
        if pts.size == 0 or pts.shape[1] != self.dim:
            return 0
        d = np.linalg.norm(self._centres[None, :, :] - pts[:, None, :], axis=2)
        bad = np.flatnonzero(np.any(d < self._radii, axis=0) & self._alive)
        drop = np.isin(e, bad).any(axis=1)
        if rm.chain_ptr is not None and len(rm.chain_radii):
            dc = np.linalg.norm(rm.chain_centres[None, :, :] - pts[:, None, :], axis=2)
            hit = np.flatnonzero(np.any(dc < rm.chain_radii, axis=0))
            drop[np.searchsorted(rm.chain_ptr, hit, side="right") - 1] = True
        # edges whose straight centre segment holds a colliding state (hybrid and traced
        # polytope edges: PBRM paths run along them)
        ca, cb = self._centres[e[:, 0]], self._centres[e[:, 1]]
        v = cb - ca
        t = np.einsum("ped,ed->pe", pts[:, None, :] - ca[None], v) / np.maximum(
            np.einsum("ed,ed->e", v, v), 1e-300)
        foot = ca[None] + np.clip(t, 0.0, 1.0)[..., None] * v[None]
        drop |= np.any(np.linalg.norm(pts[:, None, :] - foot, axis=2) < 1e-9, axis=0)
        drop &= self._edge_alive
        if bad.size == 0 and not drop.any():
            return 0
        self._alive[bad] = False
        self._edge_alive &= ~drop
        for k in np.flatnonzero(drop):
            self._edge_index.pop((int(e[k, 0]), int(e[k, 1])), None)
        self.graph = RoadmapGraph(replace(rm, edges=e[self._edge_alive],
                                          edge_kinds=rm.edge_kinds[self._edge_alive],
                                          chain_ptr=None, chain_centres=None, chain_radii=None))
        self.search = self.search if self.graph.has_apsp else "astar"
        self._fused = self._fused_arguments()  # the new tables (or none: op by op)
        logger.info("PBRM roadmap repair: %d balls and %d edges invalidated", bad.size, int(drop.sum()))
        return int(bad.size + drop.sum())

    def _checked_link(
        self, q: np.ndarray, dist: np.ndarray, surfaces_tried: bool
    ) -> tuple[np.ndarray, np.ndarray | None, int]:
        """Connect ``q`` by conventionally checked segments to the ball surfaces nearest to
        it, up to ``k_fallback`` of them, nearest first (``surfaces_tried``: the nearest
        ``k_neighbors`` surfaces were checked already, as for a hybrid end; a traced end
        tried centres with the field, so its surfaces are all new).

        Returns:
            ``(node (1,) or empty, entry waypoint or None, segments checked)``.
        """
        m = len(self._radii)
        key = np.where(self._alive, dist - self._radii, np.inf)
        order = np.argsort(key)[: min(self.k_fallback, int(self._alive.sum()))]
        if surfaces_tried:
            order = order[min(self.k_neighbors, m):]
        if order.size == 0:
            return np.zeros(0, dtype=np.int64), None, 0
        a, wpts = surface_targets(q, self._centres, self._radii, dist, order, HYBRID_ENTRY)
        ok = self.segment_checker(a, wpts)
        hit = np.flatnonzero(ok)
        if hit.size == 0:
            return np.zeros(0, dtype=np.int64), None, len(order)
        j = int(hit[0])
        return order[j : j + 1], wpts[j], j + 1

    def _search(self, start, goal, s_nodes, g_nodes, dist, direct):
        """Shortest path over the roadmap between the linked vertices (see RoadmapGraph)."""
        s_w, g_w = dist[0][s_nodes], dist[1][g_nodes]
        if self.search == "apsp":
            return self.graph.apsp_search(s_nodes, s_w, g_nodes, g_w, direct)
        return self.graph.astar(start, goal, s_nodes, s_w, g_nodes, g_w, direct)

    def _lazy_links(
        self, ends: np.ndarray, fv: list[float], dist, deferred: dict[int, np.ndarray],
        nodes: list[np.ndarray], direct: float | None,
    ) -> tuple[dict[int, np.ndarray], int]:
        """Lazy validation of the traced links of the ends in ``deferred`` (end index ->
        its candidate roadmap vertices), against the all-pairs table.

        Repeatedly: the cheapest start-goal combination ``|start - c_s| + D[s, g] +
        |c_g - goal|`` over the candidates not known to be blocked (the other end's links
        ``nodes`` are known) is found; its untested links are traced (one call); a
        blocked one is dropped. When both links of the cheapest combination are free it is
        the cheapest combination of free links, i.e. what tracing every candidate first
        would give. When no combination is connected, the remaining candidates are traced
        after all, so that the caller's fall-backs see the eager links; when the direct
        start-goal link is shorter than every combination, nothing more is traced.

        Returns:
            ``({end: linked vertices (free links; for a decided search a subset that holds
            the chosen one)}, field evaluations)``.
        """
        bound = math.inf if direct is None else direct
        table = self.graph.dist
        if self._lazy_compiled is not None:  # the same loop in one compiled call
            k = max(len(deferred[i]) if i in deferred else len(nodes[i]) for i in (0, 1))
            cand = np.zeros((2, k), dtype=np.int64)
            w = np.zeros((2, k))
            n_cand = np.zeros(2, dtype=np.int64)
            for i in (0, 1):
                c = deferred[i] if i in deferred else nodes[i]
                cand[i, : len(c)], w[i, : len(c)], n_cand[i] = c, dist[i][c], len(c)
            out = self._lazy_compiled(
                ends, np.array(fv, dtype=float), table, cand, n_cand,
                np.array([0 in deferred, 1 in deferred]), w, bound, self._centres,
                self._radii, self.lower, self.upper, self.trace_eps, self.trace_max_steps)
            if out is not None:
                st, n_evals = out
                return {i: deferred[i][st[i, : len(deferred[i])] == 1] for i in deferred}, int(n_evals)
        status = {i: np.zeros(len(t), dtype=np.int8) for i, t in deferred.items()}  # 1 free, -1 blocked
        n_evals = 0
        while True:
            idx = [np.flatnonzero(status[i] >= 0) if i in deferred else None for i in (0, 1)]
            cand = [deferred[i][idx[i]] if i in deferred else nodes[i] for i in (0, 1)]
            if cand[0].size == 0 or cand[1].size == 0:
                break
            cost, a, b = best_pair(table, cand[0], dist[0][cand[0]], cand[1], dist[1][cand[1]])
            if not cost < bound:
                break
            todo = [(i, int(idx[i][a if i == 0 else b])) for i in deferred]
            todo = [(i, j) for i, j in todo if status[i][j] == 0]
            if not todo:  # both links of the cheapest combination are free
                return {i: deferred[i][status[i] == 1] for i in deferred}, n_evals
            free, n = self._trace_links(ends, fv, todo, deferred)
            n_evals += n
            for (i, j), f in zip(todo, free.tolist()):
                status[i][j] = 1 if f else -1
        if direct is None:  # undecided: the eager links, for the fall-backs
            todo = [(i, int(j)) for i in deferred for j in np.flatnonzero(status[i] == 0)]
            if todo:
                free, n = self._trace_links(ends, fv, todo, deferred)
                n_evals += n
                for (i, j), f in zip(todo, free.tolist()):
                    status[i][j] = 1 if f else -1
        return {i: deferred[i][status[i] == 1] for i in deferred}, n_evals

    def _trace_links(self, ends, fv, todo, deferred) -> tuple[np.ndarray, int]:
        """Sphere trace the links ``(end, candidate position)`` of ``todo`` in one batch
        (tracing stops at the target ball's surface; the end's field value is known)."""
        ids = np.array([deferred[i][j] for i, j in todo], dtype=np.int64)
        which = [i for i, _ in todo]
        if self._trace_links_compiled is not None:
            out = self._trace_links_compiled(
                ends, np.array(fv, dtype=float), np.array(which, dtype=np.int64), ids,
                self._centres, self._radii, self.lower, self.upper, self.trace_eps,
                self.trace_max_steps)
            if out is not None:
                return out
        return segments_free(
            self.field, ends[which], self._centres[ids], self.lower, self.upper,
            eps=self.trace_eps, max_steps=self.trace_max_steps, end_radius=self._radii[ids],
            start_value=np.array([fv[i] for i in which], dtype=float),
        )

    def _rrt_link(self, q: np.ndarray, dist: np.ndarray, seconds: float,
                  mask: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray | None, int]:
        """Connect ``q`` by OMPL's RRT into a live roadmap ball (of ``mask`` if given; goal
        bias towards the ``k_neighbors`` nearest ball surfaces), every motion checked by
        ``segment_checker``.

        Returns:
            ``(node (1,) or empty, the RRT's states after q (K, D) or None, checks)``.
        """
        from nscdf.plan.ompl_adapters import BallRegionRRT

        none = np.zeros(0, dtype=np.int64)
        ok = self._alive if mask is None else self._alive & mask
        ids = np.flatnonzero(ok)
        if ids.size == 0:
            return none, None, 0
        if self._rrt is None:
            self._rrt = BallRegionRRT(self.lower, self.upper, self.segment_checker)
        r = self._radii[ids]
        # inside a ball (as deep as a checked link enters), or next to a hybrid vertex
        reach = np.where(r > 0, HYBRID_ENTRY * r, HYBRID_REACH)
        near = np.argsort(dist[ids] - r)[: self.k_neighbors]
        seed = zlib.crc32(np.ascontiguousarray(q, dtype=float).tobytes())  # goal samples per end
        pts, j, n = self._rrt.plan(q, self._centres[ids], reach, sample_ids=near,
                                   seconds=seconds, seed=seed)
        if pts is None:
            return none, None, n
        node = int(ids[j])
        if self._radii[node] <= 0:  # a hybrid vertex: a checked segment to it
            n += 1
            if not self.segment_checker(pts[-1:], self._centres[node][None])[0]:
                return none, None, n
        return np.array([node], dtype=np.int64), pts, n

    def _plan(self, start: np.ndarray, goal: np.ndarray, star: bool,
              checked_ends: bool = False) -> PlanResult:
        name = "pbrm_star" if star else "pbrm"
        t0 = time.perf_counter()
        if self._fused is not None and _plain_vector(start) and _plain_vector(goal):
            done = self._plan_fused(start, goal, star, bool(checked_ends), t0)
            if done is not None:
                return done
        start = self._validate(start, "start")
        goal = self._validate(goal, "goal")
        ends = np.empty((2, self.dim))
        ends[0], ends[1] = start, goal
        lazy = self.lazy_links and self.search == "apsp"
        fused = None
        if self._connect_ends is not None:
            fused = self._connect_ends(
                ends, self.lower, self.upper, self._centres, self._radii, self._alive,
                self.k_neighbors, OVERLAP_TOL, self.trace_eps, self.trace_max_steps,
                checked=checked_ends, trace=not lazy, centres_t=self._centres_t)
        if fused is not None:
            fv, r_ends = fused[0].tolist(), fused[1].tolist()
        else:
            # effective radius (tracing.effective_radius) of the two ends, in plain floats
            fv = np.asarray(self.field(ends), dtype=float).tolist()
            r_ends = [
                min(f - self.field.margin, *(x - lo for x, lo in zip(q.tolist(), self._lower_list)),
                    *(hi - x for x, hi in zip(q.tolist(), self._upper_list)))
                for f, q in zip(fv, ends)
            ]
        n_checks = 2
        if checked_ends and self.segment_checker is None:
            raise ValueError("checked_ends needs a segment_checker (the conventional checker)")
        hybrid = [checked_ends, checked_ends]
        for i, what in enumerate(("start", "goal")):
            if r_ends[i] <= 0:
                if self.segment_checker is None:
                    raise ValueError(f"{what} in collision (effective radius {r_ends[i]:.3g} <= 0)")
                hybrid[i] = True  # connect with the conventional checker
        r_s, r_g = (0.0 if h else max(float(r), 0.0) for h, r in zip(hybrid, r_ends))
        d_sg = float(polyline_length(ends))  # as the one-call query computes it
        direct = d_sg if d_sg < r_s + r_g - OVERLAP_TOL else None
        deferred: dict[int, np.ndarray] = {}  # traced ends' candidates, for the lazy search

        # ---- connect
        m = self._centres.shape[0]
        s_kind, g_kind = _BALL, _BALL
        waypoints: list[np.ndarray | None] = [None, None]  # hybrid: where the segment enters a ball
        if fused is not None:  # scans and traced links done by the compiled step
            _, _, dist, links, n_links, tried, n_tried, free, n_ev = fused
            n_checks += int(n_ev)
            end_nodes, kinds, off = [], [_BALL, _BALL], 0
            for i in range(2):
                if n_links[i] or not m:
                    end_nodes.append(links[i, : n_links[i]])
                    continue
                t = tried[i, : n_tried[i]]
                kinds[i] = _SEGMENT
                if hybrid[i]:  # checked segments into the nearest surfaces, nearest first
                    a, targets = surface_targets(ends[i], self._centres, self._radii, dist[i],
                                                 t, HYBRID_ENTRY)
                    ok = self.segment_checker(a, targets)
                    n_checks += len(t)
                    nodes = t[ok][:1]
                    if nodes.size:
                        waypoints[i] = targets[int(ok.argmax())]
                elif lazy:
                    deferred[i] = t
                    end_nodes.append(t[:0])
                    continue
                else:
                    nodes = t[free[off : off + len(t)]]
                    off += len(t)
                if nodes.size == 0 and self.segment_checker is not None:
                    nodes, n = self._link_fallback(i, ends[i], dist[i], hybrid, waypoints)
                    n_checks += n
                end_nodes.append(nodes)
            (s_nodes, g_nodes), (s_kind, g_kind) = end_nodes, kinds
            need = []
        elif m:
            (d_s, s_nodes), (d_g, g_nodes) = self._scan(start, r_s), self._scan(goal, r_g)
            dist = (d_s, d_g)
            need = [i for i, nodes in enumerate((s_nodes, g_nodes)) if nodes.size == 0]
        else:
            dist = np.zeros((2, 0))
            s_nodes = g_nodes = np.zeros(0, dtype=np.int64)
            need = []
        if need:
            k = min(self.k_neighbors, m)
            tried, targets, target_r = [], [], []
            for i in need:
                # hybrid ends aim at the nearest ball surfaces, traced ends at centres
                key = dist[i] - self._radii if hybrid[i] else np.where(self._radii > 0, dist[i], np.inf)
                key[~self._alive] = np.inf  # invalidated balls
                near = nearest_keys(key, k)
                tried.append(near)
                if hybrid[i]:  # (the targets of the compiled connect step, same floats)
                    targets.append(surface_targets(ends[i], self._centres, self._radii, dist[i],
                                                   near, HYBRID_ENTRY)[1])
                    target_r.append(np.zeros(len(near)))
                else:
                    c, r = self._centres[near], self._radii[near]
                    targets.append(c)
                    target_r.append(r)  # tracing may stop at the ball's surface
            if lazy:  # traced ends: the lazy search traces their links
                for i, t in zip(need, tried):
                    if not hybrid[i]:
                        deferred[i] = t
                        if i == 0:
                            s_nodes, s_kind = t[:0], _SEGMENT
                        else:
                            g_nodes, g_kind = t[:0], _SEGMENT
                keep = [j for j, i in enumerate(need) if i not in deferred]
                need = [need[j] for j in keep]
                tried, targets, target_r = ([x[j] for j in keep] for x in (tried, targets, target_r))
        if need:
            a = np.concatenate(
                [np.repeat(ends[i : i + 1], len(t), axis=0) for i, t in zip(need, tried)]
            )
            b = np.concatenate(targets)
            free = np.zeros(len(a), dtype=bool)
            by_field = np.concatenate([np.full(len(t), not hybrid[i]) for i, t in zip(need, tried)])
            if by_field.any():
                f, n = segments_free(
                    self.field,
                    a[by_field],
                    b[by_field],
                    self.lower,
                    self.upper,
                    eps=self.trace_eps,
                    max_steps=self.trace_max_steps,
                    end_radius=np.concatenate(target_r)[by_field],
                    start_value=np.concatenate(
                        [np.full(len(t), fv[i]) for i, t in zip(need, tried)])[by_field],
                )
                free[by_field] = f
                n_checks += n
            off = 0
            for i, t in zip(need, tried):  # checked segments, one call per hybrid end (the
                if hybrid[i]:  # checker stops at the first free one: nearest first)
                    sl = slice(off, off + len(t))
                    free[sl] = self.segment_checker(a[sl], b[sl])
                    n_checks += len(t)
                off += len(t)
            off = 0
            for i, t in zip(need, tried):
                ok = free[off : off + len(t)]
                nodes = t[ok]
                if hybrid[i] and nodes.size:
                    nodes = nodes[:1]
                    waypoints[i] = b[off + int(np.flatnonzero(ok)[0])]
                off += len(t)
                if nodes.size == 0 and self.segment_checker is not None:
                    nodes, n = self._link_fallback(i, ends[i], dist[i], hybrid, waypoints)
                    n_checks += n
                if i == 0:
                    s_nodes, s_kind = nodes, _SEGMENT
                else:
                    g_nodes, g_kind = nodes, _SEGMENT
        if deferred:
            linked, n = self._lazy_links(ends, fv, dist, deferred, [s_nodes, g_nodes], direct)
            n_checks += n
            for i, nodes in linked.items():
                if nodes.size == 0 and direct is None and self.segment_checker is not None:
                    nodes, n = self._link_fallback(i, ends[i], dist[i], hybrid, waypoints)
                    n_checks += n
                if i == 0:
                    s_nodes = nodes
                else:
                    g_nodes = nodes
        t1 = time.perf_counter()
        phases = {"connect": (t1 - t0) * 1e3}

        def fail(msg: str) -> PlanResult:
            phases["search"] = (time.perf_counter() - t1) * 1e3
            return failure(
                name,
                self.dim,
                (time.perf_counter() - t0) * 1e3,
                msg,
                phases_ms=phases,
                n_collision_checks=n_checks,
            )

        if direct is None and s_nodes.size == 0:
            return fail("start could not be connected to the roadmap")
        if direct is None and g_nodes.size == 0:
            return fail("goal could not be connected to the roadmap")

        # ---- search
        found = self._search(start, goal, s_nodes, g_nodes, dist, direct)
        if (found is None and self.rrt_bridge_time > 0 and self.segment_checker is not None
                and s_nodes.size and g_nodes.size):
            # the roadmap's components keep start and goal apart: OMPL's RRT from the start
            # into a ball of the goal's component
            labels = self.graph.labels
            nodes, pts, n = self._rrt_link(start, dist[0], self.rrt_bridge_time,
                                           mask=np.isin(labels, labels[g_nodes]))
            n_checks += n
            if nodes.size:
                s_nodes, s_kind, waypoints[0], hybrid[0] = nodes, _SEGMENT, pts, True
                found = self._search(start, goal, s_nodes, g_nodes, dist, direct)
        t2 = time.perf_counter()
        phases["search"] = (t2 - t1) * 1e3
        if found is None:
            return fail("no path between start and goal in the roadmap")
        nodes, _ = found
        nodes = np.asarray(nodes, dtype=np.int64)
        # centres, radii, joins (how consecutive balls are joined), roadmap vertex of each ball
        centres, radii, joins, node_ids, length = corridor_of(
            start, goal, r_s, r_g, nodes, self._centres, self._radii, s_kind, g_kind, _BALL,
            _SEGMENT, OVERLAP_TOL)
        entry = [None, None]
        if nodes.size:  # hybrid waypoints: a small ball inside the entered roadmap ball
            for i, wpt in enumerate(waypoints):
                node = int(nodes[0 if i == 0 else -1])
                r_node = float(self._radii[node])
                if wpt is None:
                    continue
                if wpt.ndim == 1:  # one checked segment to HYBRID_ENTRY of the radius
                    if r_node > 0:  # (a hybrid vertex, radius 0, is its own entry)
                        entry[i] = (wpt[None], (1.0 - HYBRID_ENTRY) * r_node, _BALL)
                    continue
                # an RRT path: checked segments through its states; the last one lies in the
                # ball, or next to a hybrid vertex, joined to it by a checked segment
                pts = wpt if i == 0 else wpt[::-1]
                if r_node > 0:
                    gap = r_node - math.dist(wpt[-1].tolist(), self._centres[node].tolist())
                    entry[i] = (pts, gap, _BALL)
                else:
                    entry[i] = (pts, 0.0, _SEGMENT)
        if entry[0] is not None or entry[1] is not None:
            c_list, r_list, j_list, n_list = [centres[:1]], [radii[:1]], [], [[-1]]
            if entry[0] is not None:  # start -seg- (states, radius 0) -seg- entry ball
                k = len(entry[0][0])
                c_list.append(entry[0][0])
                r_list.append([0.0] * (k - 1) + [entry[0][1]])
                j_list.append([_SEGMENT] * k)
                n_list.append([-1] * k)
                joins[0] = entry[0][2]  # an entry ball lies inside the first roadmap ball
            c_list.append(centres[1:-1])
            r_list.append(radii[1:-1])
            n_list.append(node_ids[1:-1])
            j_list.append(joins[:-1] if entry[1] is not None else joins)
            if entry[1] is not None:  # entry ball -seg- (states, radius 0) -seg- goal
                k = len(entry[1][0])
                c_list.append(entry[1][0])
                r_list.append([entry[1][1]] + [0.0] * (k - 1))
                n_list.append([-1] * k)
                j_list.append([entry[1][2]] + [_SEGMENT] * k)
            c_list.append(centres[-1:])
            r_list.append(radii[-1:])
            n_list.append([-1])
            centres = np.vstack(c_list)
            radii = np.concatenate([np.asarray(x, dtype=float) for x in r_list])
            joins = np.concatenate([np.asarray(x, dtype=np.int8) for x in j_list])
            node_ids = np.concatenate([np.asarray(x, dtype=np.int64) for x in n_list])
            length = path_length(centres)
        path = centres

        # ---- optimize (PBRM*)
        if star:
            opt = self._optimise(centres, radii, joins, length, node_ids)
            if opt is not None:
                path, length, centres, radii = opt  # the corridor the path was optimised in
        t3 = time.perf_counter()
        phases["optimize"] = (t3 - t2) * 1e3 if star else 0.0  # same keys for both planners
        if star and self.shortcut:
            path, n = self._shortcut(path)
            length = path_length(path)
            n_checks += n
        elif star and self.hybrid_shortcut:
            path, n = self._shortcut_hybrid(path, centres, radii)
            if n:
                length = path_length(path)
            n_checks += n
        if star and self.corner_cuts and len(path) >= 3:
            path, n = self._corner_cut(path)
            length = path_length(path)
            n_checks += n
        t4 = time.perf_counter()
        phases["shortcut"] = ((t4 - t3) * 1e3 if star and (self.shortcut or self.hybrid_shortcut
                                                            or self.corner_cuts) else 0.0)
        return PlanResult(
            success=True,
            path=path,
            length=length,
            time_ms=(t4 - t0) * 1e3,
            phases_ms=phases,
            planner=name,
            corridor_centres=centres,
            corridor_radii=radii,
            n_collision_checks=n_checks,
        )

    def _link_fallback(self, i: int, end: np.ndarray, dist: np.ndarray, hybrid: list[bool],
                       waypoints: list) -> tuple[np.ndarray, int]:
        """An end the field could not link (traced end blocked inside the margin, or a
        hybrid end without a free nearest segment): checked segments to more ball surfaces,
        nearest first, then OMPL's RRT into a ball. Marks the end hybrid and stores its
        waypoint(s) on success.

        Returns:
            ``(roadmap vertices reached, segments or motions checked)``.
        """
        nodes, wpt, n = self._checked_link(end, dist, surfaces_tried=hybrid[i])
        if nodes.size:
            waypoints[i], hybrid[i] = wpt, True
        elif self.rrt_time > 0:  # no straight way out: OMPL's RRT into a ball
            nodes, pts, n_rrt = self._rrt_link(end, dist, self.rrt_time)
            n += n_rrt
            if nodes.size:
                waypoints[i], hybrid[i] = pts, True
        return nodes, n

    def _shortcut(self, path: np.ndarray) -> tuple[np.ndarray, int]:
        """Greedy shortcutting: from each kept vertex, the furthest later vertex that a
        straight segment reaches free for ``segment_checker`` (one call per kept vertex,
        candidates furthest first, the check ends at the first free one; ``path_shortcut``
        does the same in one call); the next vertex if none is free (that piece is proven
        by the corridor already). Never longer (triangle inequality).

        Returns:
            ``(path, segments checked)``.
        """
        if self.path_shortcut is not None:
            keep, checked = self.path_shortcut(path)
            return path[keep], int(checked)
        keep, checked = greedy_shortcut(path, self.segment_checker)
        return path[keep], checked

    def _corner_cut(self, path: np.ndarray) -> tuple[np.ndarray, int]:
        """``corner_cuts`` passes of corner cutting (:func:`~nscdf.plan.result.corner_cut`)
        by the segment checker (``path_corner_cut`` in one call when given).

        Returns:
            ``(path, segments checked)``.
        """
        args = (self.corner_cuts, self.corner_fraction, self.corner_min_excess, self.corner_full)
        if self.path_corner_cut is not None:
            return self.path_corner_cut(np.ascontiguousarray(path, dtype=float), *args)
        return corner_cut(path, self.segment_checker, *args, resolution=self.resolution)

    def _shortcut_hybrid(self, path: np.ndarray, centres: np.ndarray,
                         radii: np.ndarray) -> tuple[np.ndarray, int]:
        """Greedy checked shortcuts (:meth:`_shortcut`) on the hybrid pieces of a PBRM*
        path only: the maximal runs of segments with an end at a radius-0 corridor point (a
        hybrid vertex, an RRT state or a hybrid query end; such a segment is a checked one,
        never inside a ball). Each run, from the path vertex before its first radius-0 point
        to the one after its last, is shortened on its own; the pieces inside balls stay the
        corridor program's: the result keeps the path ends and every vertex with a segment
        inside a ball, and may drop only vertices between two checked segments (radius-0
        points, or a one-ball run's centre passed by checked segments on both sides). Never
        longer (triangle inequality).

        Returns:
            ``(path, segments checked)``; the path unchanged and 0 if it has no hybrid run
            of three or more vertices.
        """
        if len(path) < 3:
            return path, 0
        pieces, checked, last = [], 0, 0
        for s, e in checked_runs(path, centres, radii).tolist():  # segments s..e-1: vertices s..e
            if e - s < 2:  # one segment: nothing to skip
                continue
            sub, n = self._shortcut(path[s : e + 1])
            checked += n
            pieces += [path[last:s], sub]
            last = e + 1
        if not pieces:
            return path, 0
        pieces.append(path[last:])
        return np.vstack(pieces), checked

    def _optimise(
        self,
        centres: np.ndarray,
        radii: np.ndarray,
        joins: np.ndarray,
        ref_length: float,
        node_ids: np.ndarray | None = None,
    ) -> tuple[np.ndarray, float, np.ndarray, np.ndarray] | None:
        """Corridor program (Appendix E) on each run of intersecting balls, after traced
        segments are covered by ball chains (:meth:`_cover_segments`).

        Returns:
            ``(path, length, centres, radii)`` of the optimised path and the corridor it lies
            in, if every run solved and verified and the result is not longer than
            ``ref_length``; otherwise None (caller keeps the centre path).
        """
        if self.compiled_optimise and self.corridor.straight:
            found = self._optimise_compiled(centres, radii, joins, node_ids)
            if found is not None:  # else a run needs a conic program: the general path
                path, c_opt, r_opt = found
                length = path_length(path)
                if not length <= ref_length + 1e-9:
                    logger.info("PBRM*: optimised length %.6g > centre path %.6g; keeping the "
                                "centre path", length, ref_length)
                    return None
                return path, length, c_opt, r_opt
        centres, radii, joins = self._cover_segments(centres, radii, joins, node_ids)
        centres, radii, joins = _prune_corridor(centres, radii, joins)
        n = len(radii)
        cuts = np.flatnonzero(joins == _SEGMENT)  # segment between ball i and i+1
        bounds = np.concatenate([[0], cuts + 1, [n]])
        pieces = []
        for a, b in itertools.pairwise(bounds):
            p0 = centres[a]  # start for the first run, else where the traced segment lands
            p1 = centres[b - 1]  # goal for the last run, else where the next segment leaves
            if b - a == 1:  # one ball: the straight piece (what the solver returns for it)
                pieces.append(np.stack([p0, p1]))
                continue
            sol = self.corridor.solve(p0, p1, centres[a:b], radii[a:b], self.lower, self.upper)
            if not sol.ok:
                logger.info(
                    "PBRM*: corridor program failed (%s); keeping the centre path", sol.status
                )
                return None
            pieces.append(sol.points)
        path = np.vstack(pieces)
        # drop repeated consecutive points (e.g. a one-ball run ending where it starts)
        path = path[distinct_consecutive(path)]
        length = path_length(path)
        if not length <= ref_length + 1e-9:
            logger.info(
                "PBRM*: optimised length %.6g > centre path %.6g; keeping the centre path",
                length,
                ref_length,
            )
            return None
        return path, length, centres, radii

    def _optimise_compiled(
        self,
        centres: np.ndarray,
        radii: np.ndarray,
        joins: np.ndarray,
        node_ids: np.ndarray | None,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        """:meth:`_cover_segments`, :func:`_prune_corridor` and the runs' closed-form
        answers (straight or certified pulled path) in compiled calls
        (:func:`~nscdf.plan._kernels.optimise_corridor`): one call, or two when a join
        needs a traced chain (traced in between, as :meth:`_cover_segments` does). The
        same path as the general code of :meth:`_optimise`.

        Returns:
            ``(path, corridor centres, corridor radii)``, or None if some run needs a conic
            program.
        """
        n = len(radii)
        ids = node_ids if node_ids is not None else np.full(n, -1, dtype=np.int64)
        traced = np.zeros(max(n - 1, 0), dtype=np.int8)
        extra_ptr = np.zeros(n, dtype=np.int64)
        extra_c, extra_r = np.zeros((0, self.dim)), np.zeros(0)
        need = np.empty(max(n - 1, 0), dtype=np.int64)
        co = self.corridor
        adj, chains = self._chains
        args = (self.cover_segments, *adj, self._edge_alive, *chains)
        tail = (_BALL, _SEGMENT, OVERLAP_TOL, co.shrink, self.lower, self.upper, co.tol,
                co.pull_tol, co.pull_sweeps if co.pull else 0, co.pull_check, co.pull_relax, need)
        status, path, c, r, n_need = optimise_corridor(
            centres, radii, joins, ids, *args, traced, extra_ptr, extra_c, extra_r, *tail)
        if status == 1:  # joins without a stored chain: traced now, in one call
            idx = need[:n_need].copy()
            traced_chains = trace_chains(self.field, centres[idx], centres[idx + 1],
                                         end_radius=radii[idx + 1], start_radius=radii[idx])
            sizes = np.zeros(max(n - 1, 0), dtype=np.int64)
            parts_c, parts_r = [], []
            for i, ch in zip(idx.tolist(), traced_chains, strict=True):
                if ch is None:
                    traced[i] = 2  # cannot be covered: stays a segment
                    continue
                traced[i] = 1
                sizes[i] = len(ch[1]) - 1  # [0] is ball i
                parts_c.append(ch[0][1:])
                parts_r.append(ch[1][1:])
            if parts_c:  # chains in join order (idx is increasing)
                extra_c, extra_r = np.vstack(parts_c), np.concatenate(parts_r)
            extra_ptr[1:] = np.cumsum(sizes)
            status, path, c, r, _ = optimise_corridor(
                centres, radii, joins, ids, *args, traced, extra_ptr, extra_c, extra_r, *tail)
        return (path, c, r) if status == 0 else None

    def _cover_segments(
        self,
        centres: np.ndarray,
        radii: np.ndarray,
        joins: np.ndarray,
        node_ids: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Replace segment joins by chains of overlapping field balls, so the corridor
        program can shorten across them: polytope edges of the roadmap use the chain stored
        with it (no tracing online), other traced joins are covered now
        (:func:`trace_chains`); joins with a non-certified end (hybrid connection, radius
        0) or that cannot be covered stay segments.

        Args:
            centres, radii, joins: the corridor (``joins[i]`` joins balls i and i+1).
            node_ids: (n,) roadmap vertex of each corridor ball, -1 for others.
        """
        seg = np.flatnonzero((joins == _SEGMENT) & (radii[:-1] > 0) & (radii[1:] > 0))
        if seg.size == 0 or not self.cover_segments:
            return centres, radii, joins
        chains: dict[int, tuple[np.ndarray, np.ndarray] | None] = {}
        todo = []
        for i in seg.tolist():
            stored = self._stored_chain(node_ids, i) if node_ids is not None else None
            if stored is not None:
                chains[i] = stored
            else:
                todo.append(i)
        if todo:
            idx = np.asarray(todo)
            # a chain may stop where it overlaps the (free) ball it leads to
            traced = trace_chains(self.field, centres[idx], centres[idx + 1],
                                  end_radius=radii[idx + 1], start_radius=radii[idx])
            for i, ch in zip(todo, traced, strict=True):
                chains[i] = None if ch is None else (ch[0][1:], ch[1][1:])  # [0]: ball i
        out_c, out_r, out_j = [centres[:1]], [radii[:1]], []
        for i in range(len(joins)):
            chain = chains.get(i)
            if chain is not None and len(chain[1]):
                out_c.append(chain[0])
                out_r.append(chain[1])
                out_j.append(np.full(len(chain[1]) + 1, _BALL, dtype=np.int8))  # last overlaps i+1
            elif i in chains and chain is not None:  # ball i already overlaps ball i+1
                out_j.append(np.array([_BALL], dtype=np.int8))
            else:
                out_j.append(joins[i : i + 1])
            out_c.append(centres[i + 1 : i + 2])
            out_r.append(radii[i + 1 : i + 2])
        return np.vstack(out_c), np.concatenate(out_r), np.concatenate(out_j)

    def _stored_chain(self, node_ids: np.ndarray, i: int) -> tuple[np.ndarray, np.ndarray] | None:
        """The roadmap's stored chain from corridor ball i to i+1 (both roadmap vertices
        joined by a polytope edge), oriented from i to i+1; None if there is none."""
        u, v = int(node_ids[i]), int(node_ids[i + 1])
        if u < 0 or v < 0:
            return None
        e = self._edge_index.get((u, v))
        if e is not None:
            return self.roadmap.edge_chain(e)
        e = self._edge_index.get((v, u))
        if e is None:
            return None
        c, r = self.roadmap.edge_chain(e)
        return c[::-1], r[::-1]


def _chain_arrays(roadmap: Roadmap):
    """The stored ball chains for :func:`~nscdf.plan._kernels.optimise_corridor`:
    ``((ptr, neighbour, signed edge), (chain_ptr, chain_centres, chain_radii))``, the first
    the CSR adjacency of the roadmap edges that store a chain, both directions (``e + 1``
    from the edge's first vertex, ``-(e + 1)`` from its second)."""
    m = roadmap.n_balls
    i64 = lambda n: np.zeros(n, dtype=np.int64)
    if roadmap.chain_ptr is None:
        return (i64(m + 1), i64(0), i64(0)), (i64(1), np.zeros((0, roadmap.dim)), np.zeros(0))
    chains = (roadmap.chain_ptr, np.ascontiguousarray(roadmap.chain_centres, dtype=float),
              np.ascontiguousarray(roadmap.chain_radii, dtype=float))
    has = np.flatnonzero(np.diff(roadmap.chain_ptr) > 0)
    e = roadmap.edges.reshape(-1, 2)[has].astype(np.int64)
    src = np.concatenate([e[:, 0], e[:, 1]])
    dst = np.concatenate([e[:, 1], e[:, 0]])
    sgn = np.concatenate([has + 1, -(has + 1)]).astype(np.int64)
    order = np.argsort(src, kind="stable")
    ptr = np.zeros(m + 1, dtype=np.int64)
    np.add.at(ptr, src + 1, 1)
    return (np.cumsum(ptr), dst[order], sgn[order]), chains


def _prune_corridor(
    centres: np.ndarray, radii: np.ndarray, joins: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Drop corridor balls that their neighbours make redundant: ball i goes when the last
    kept ball and ball i+1 already intersect (both joins of i are ball joins). The corridor
    stays valid (each optimised segment lies in one of two consecutive balls, which are
    convex) and the program gets shorter; the ends and segment joins are kept (compiled:
    :func:`nscdf.plan._kernels.prune_corridor`)."""
    keep, out_j = prune_corridor(centres, radii, joins, _BALL, OVERLAP_TOL)
    return centres[keep], radii[keep], out_j


class _CostlyField:
    """Wraps a field and busy-waits ``cost_us`` per call, emulating a learned field."""

    def __init__(self, field: DistanceField, cost_us: float) -> None:
        self._f, self._cost = field, cost_us * 1e-6
        self.dim, self.margin = field.dim, field.margin

    def _wait(self) -> None:
        end = time.perf_counter() + self._cost
        while time.perf_counter() < end:
            pass

    def __call__(self, q):
        self._wait()
        return self._f(q)

    def value_and_grad(self, q):
        self._wait()
        return self._f.value_and_grad(q)

    def components(self, q):
        self._wait()
        return self._f.components(q)


def measure_query_times(
    dim: int = 3,
    n_obstacles: int = 5,
    n_balls: int = 250,
    n_queries: int = 200,
    field_cost_us: float = 0.0,
    seed: int = 0,
) -> dict[str, dict[str, float]]:
    """Time PBRM and PBRM* queries on a random :class:`SphereWorldField` (a measurement
    helper, not a test; run ``python -c "from nscdf.plan.pbrm import measure_query_times as m;
    print(m(field_cost_us=20))"``). Queries are free pairs whose straight segment is *not* free, as in
    the paper's benchmark (Appendix D).

    Returns:
        ``{planner: {"median_ms", "p95_ms", "mean_ms", "success_rate", "mean_length"}}``.
    """
    from nscdf.plan.analytic import SphereWorldField
    from nscdf.plan.roadmap import build_roadmap
    from nscdf.plan.tracing import segment_free

    rng = np.random.default_rng(seed)
    exact = SphereWorldField(
        rng.uniform(-0.6, 0.6, (n_obstacles, dim)), rng.uniform(0.2, 0.35, n_obstacles)
    )
    field = _CostlyField(exact, field_cost_us) if field_cost_us > 0 else exact
    lower, upper = -np.ones(dim), np.ones(dim)
    roadmap = build_roadmap(field, lower, upper, n_balls=n_balls, rng=rng)
    queries = []
    while len(queries) < n_queries:
        q = rng.uniform(lower, upper, (2, dim))
        if (
            np.all(effective_radius(exact, q, lower, upper) > 0)
            and not segment_free(exact, q[0], q[1], lower, upper)[0]
        ):
            queries.append(q)
    out = {}
    for star in (False, True):
        planner = PBRMPlanner(field, lower, upper, roadmap, star=star)
        planner.plan(*queries[0])  # warm-up (corridor program caches)
        res = [planner.plan(s, g) for s, g in queries]
        t = np.array([r.time_ms for r in res])
        ok = np.array([r.success for r in res])
        out[planner.name] = {
            "median_ms": float(np.median(t)),
            "p95_ms": float(np.percentile(t, 95)),
            "mean_ms": float(t.mean()),
            "success_rate": float(ok.mean()),
            "mean_length": float(np.mean([r.length for r in res if r.success])),
        }
    return out
