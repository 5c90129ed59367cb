"""OMPL PRM and PRM* baselines behind the project's planner interface.

Both adapters are generic over the robot. They take the joint limits ``lower, upper`` (D,)
in planned coordinates (whose Euclidean norm is the C-space metric, docs/design.md), a
batched validity function ``is_valid(q: (B, D)) -> bool (B,)`` (True = collision-free) and
a motion-validation ``resolution``, and return :class:`~nscdf.plan.result.PlanResult`.

Motion validation. A segment ``a -> b`` is checked at the states
``a + t (b - a)`` with ``t = i / m, i = 1..m``, ``m = ceil(|b - a| / resolution)``: consecutive
checked states are at most ``resolution`` apart in planned coordinates (Euclidean), the
end state ``b`` is checked and ``a`` is assumed valid (OMPL's convention: it is always a
state that was checked before). All states of one segment go to ``is_valid`` in one
vectorised call, through a Python subclass of ``ompl.base.MotionValidator``; with a
``segment_valid`` function (a checker's compiled segment form, which makes the same
states and stops at the first colliding one, coarse to fine) the motion is one call of
it instead: 1.8x less time per motion than the batch for the compiled checker (recorded
PRM motions, sc3 and wd, the same verdicts). It checks ``a`` as well, so a motion from an
invalid state (which OMPL does not make) is invalid rather than decided by its other
states. The same
resolution is also handed to OMPL (``setStateValidityCheckingResolution``) and is exposed
as ``adapter.resolution`` and :meth:`densify` / :func:`densify` so that paths can be
re-checked (e.g. by the exact checker) at exactly the resolution the planner used.

Default resolution: 0.02 planned units (about 1.1 deg for a revolute joint). With the
systems' link lengths (<= 0.6 m reach) that bounds the tool's travel between checked states
to roughly a centimetre, well below the obstacle sizes in the benchmark, and it is finer
than OMPL's own default (1 % of the C-space diagonal: 0.07 for the SCARA, 0.15 for the
6-axis arm).

Counting. ``n_collision_checks`` of a result is the number of configurations passed to
``is_valid`` during that query (states, not calls); a motion through ``segment_valid``
counts its ``m`` states, whether or not the check stopped early.

Console output. OMPL prints to stderr itself; the adapters set OMPL's log level from the
effective level of the ``nscdf.plan.ompl`` logger (WARNING by default, so OMPL's
"Info: Starting planning ..." lines are silenced). Use :func:`set_ompl_log_level` to
change it. OMPL's messages are not routed through Python ``logging`` handlers: the planners
log from their own threads and a Python output handler would need the GIL there.

Seeding. ``ompl.util.RNG.setSeed`` sets OMPL's *global*, process-wide seed generator: every
RNG that OMPL creates afterwards (samplers, planners) derives from it, so a seed makes a run
reproducible only if the same sequence of planners is created in the same process. The
adapters re-seed when a ``seed`` is given (silencing OMPL's "random number generation
already started" error, which only warns that earlier-created RNGs are unaffected).

Termination conditions. PRM* is always solved with ``solve(seconds)`` (OMPL builds the
timed condition in C++); a Python callable as termination condition of ``solve`` deadlocks
(STACK-NOTES). The Python condition used to grow the PRM roadmap to an exact vertex count
is passed to ``growRoadmapPtc``, which is single-threaded and safe.
"""

from __future__ import annotations

import itertools
import logging
import math
import time
import weakref
from collections.abc import Callable

import numpy as np
from ompl import base as ob
from ompl import geometric as og
from ompl import util as ou
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra
from scipy.spatial import cKDTree

from nscdf.plan.result import PlanResult, failure, path_length
from nscdf.systems.registry import FreeSpaceError

__all__ = [
    "DEFAULT_RESOLUTION",
    "BallRegionRRT",
    "PRMBaseline",
    "PRMStarBaseline",
    "densify",
    "set_ompl_log_level",
]

logger = logging.getLogger("nscdf.plan.ompl")

DEFAULT_RESOLUTION = 0.02
"""Default max Euclidean step (planned coordinates) between checked states on a segment."""

ValidityFn = Callable[[np.ndarray], np.ndarray]
#: ``segment_valid(a (S, D), b (S, D)) -> (S,) bool``: every state of motion ``a[k] ->
#: b[k]`` at the adapter's resolution is free (a compiled checker's segment form, e.g.
#: :meth:`nscdf.collision.CompiledChecker.segments_validator`)
SegmentFn = Callable[[np.ndarray, np.ndarray], np.ndarray]


# --------------------------------------------------------------------------------------
# helpers
# --------------------------------------------------------------------------------------


def set_ompl_log_level(level: int | str | None = None) -> None:
    """Set OMPL's console log level from a Python logging level.

    ``None`` uses the effective level of the ``nscdf.plan.ompl`` logger. DEBUG -> LOG_DEBUG,
    INFO -> LOG_INFO, WARNING -> LOG_WARN, ERROR -> LOG_ERROR, above ERROR -> LOG_NONE.
    """
    if level is None:
        level = logger.getEffectiveLevel()
    if isinstance(level, str):
        level = logging.getLevelName(level.upper())
        if not isinstance(level, int):
            raise ValueError(f"unknown logging level {level!r}")
    if level <= logging.DEBUG:
        ompl_level = ou.LOG_DEBUG
    elif level <= logging.INFO:
        ompl_level = ou.LOG_INFO
    elif level <= logging.WARNING:
        ompl_level = ou.LOG_WARN
    elif level <= logging.ERROR:
        ompl_level = ou.LOG_ERROR
    else:
        ompl_level = ou.LOG_NONE
    ou.setLogLevel(ompl_level)


def _seed_ompl(seed: int) -> None:
    """Seed OMPL's global seed generator (0 is not allowed by OMPL: mapped to 1)."""
    previous = ou.getLogLevel()
    ou.setLogLevel(ou.LOG_NONE)  # hides "Random number generation already started"
    try:
        ou.RNG.setSeed(int(seed) if int(seed) > 0 else 1)
    finally:
        ou.setLogLevel(previous)


def _ompl_result(name: str, space, pdef, dim: int, t0: float, phases: dict, checks0: int,
                 fail_message: str) -> PlanResult:
    """PlanResult of a solved OMPL problem definition (OMPL's path as is), or a failure."""
    checks = space.n_checks - checks0
    if not pdef.hasExactSolution():
        return failure(name, dim, _ms(t0), fail_message, phases_ms=phases, n_collision_checks=checks)
    path = _path_from_ompl(space, pdef)
    return PlanResult(success=True, path=path, length=path_length(path), time_ms=_ms(t0),
                      phases_ms=phases, planner=name, n_collision_checks=checks)


def densify(path: np.ndarray, resolution: float) -> np.ndarray:
    """States along a (K, D) polyline at most ``resolution`` apart, waypoints included.

    Every segment ``a -> b`` contributes ``a + t (b - a)`` for ``t = i / m``, ``i = 0..m-1``,
    ``m = max(1, ceil(|b - a| / resolution))``; the last waypoint closes the list. These are
    exactly the states the adapters' motion validator checks (plus the waypoints).
    """
    path = np.asarray(path, dtype=float)
    if path.ndim != 2:
        raise ValueError(f"path must have shape (K, D), got {path.shape}")
    if resolution <= 0 or not math.isfinite(resolution):
        raise ValueError("resolution must be a positive finite number")
    if len(path) < 2:
        return path.copy()
    pieces = []
    for a, b in itertools.pairwise(path):
        m = max(1, math.ceil(float(np.linalg.norm(b - a)) / resolution))
        t = np.arange(m, dtype=float)[:, None] / m
        pieces.append(a + t * (b - a))
    pieces.append(path[-1:])
    return np.vstack(pieces)


def _segment_states(a: np.ndarray, b: np.ndarray, resolution: float) -> np.ndarray:
    """States checked for the motion a -> b: t = i/m, i = 1..m (a excluded, b included)."""
    m = max(1, math.ceil(float(np.linalg.norm(b - a)) / resolution))
    t = np.arange(1, m + 1, dtype=float)[:, None] / m
    return a + t * (b - a)


class _SegmentMotionValidator(ob.MotionValidator):
    """Checks a whole segment with one vectorised ``is_valid`` call.

    Holds its ``_Space`` through a weak reference: the SpaceInformation (C++) owns this
    validator, and a strong reference back would form a cycle that Python's garbage
    collector cannot see through C++, leaking every adapter.
    """

    def __init__(self, si: ob.SpaceInformation, space: _Space):
        super().__init__(si)
        self._space_ref = weakref.ref(space)

    def checkMotion(self, s1, s2) -> bool:  # OMPL's method name
        sp = self._space_ref()
        if sp is None:
            return False
        a, b = sp.from_state(s1), sp.from_state(s2)
        if sp.segment_valid is not None:  # the checker's own segment form, one call
            sp.n_checks += max(1, math.ceil(math.dist(a.tolist(), b.tolist()) / sp.resolution))
            return bool(sp.segment_valid(a[None], b[None])[0])
        return bool(sp.valid(_segment_states(a, b, sp.resolution)).all())


def _weak_state_checker(space: _Space) -> Callable[[object], bool]:
    ref = weakref.ref(space)

    def check(s) -> bool:
        sp = ref()
        return False if sp is None else sp.check_state(s)

    return check


class _Space:
    """RealVectorStateSpace + SpaceInformation with counted, batched validity checking."""

    def __init__(
        self,
        lower: np.ndarray,
        upper: np.ndarray,
        is_valid: ValidityFn,
        resolution: float,
        segment_valid: SegmentFn | None = None,
    ):
        lower = np.asarray(lower, dtype=float)
        upper = np.asarray(upper, dtype=float)
        if lower.ndim != 1 or lower.shape != upper.shape or lower.size == 0:
            raise ValueError(
                f"lower and upper must be (D,) arrays of one shape, got {lower.shape}, "
                f"{upper.shape}"
            )
        if not (np.all(np.isfinite(lower)) and np.all(np.isfinite(upper))):
            raise ValueError("joint limits must be finite")
        if np.any(upper <= lower):
            bad = np.flatnonzero(upper <= lower).tolist()
            raise ValueError(f"upper must exceed lower for every joint; violated at {bad}")
        if not callable(is_valid):
            raise ValueError("is_valid must be callable: (B, D) -> bool (B,)")
        if segment_valid is not None and not callable(segment_valid):
            raise ValueError("segment_valid must be callable: (a (S, D), b (S, D)) -> (S,) bool")
        resolution = float(resolution)
        if not (resolution > 0 and math.isfinite(resolution)):
            raise ValueError("resolution must be a positive finite number")
        self.lower, self.upper = lower, upper
        self.dim = int(lower.size)
        self.resolution = resolution
        self._is_valid = is_valid
        self.segment_valid = segment_valid
        self.n_checks = 0

        self.space = ob.RealVectorStateSpace(self.dim)
        bounds = ob.RealVectorBounds(self.dim)
        for i in range(self.dim):
            bounds.setLow(i, float(lower[i]))
            bounds.setHigh(i, float(upper[i]))
        self.space.setBounds(bounds)
        self.si = ob.SpaceInformation(self.space)
        # The checker must be installed before setup(), or OMPL silently uses all-valid.
        # (weakly bound, for the same reason as _SegmentMotionValidator)
        self.si.setStateValidityChecker(_weak_state_checker(self))
        self._motion_validator = _SegmentMotionValidator(self.si, self)  # keep alive
        self.si.setMotionValidator(self._motion_validator)
        extent = float(np.linalg.norm(upper - lower))
        self.si.setStateValidityCheckingResolution(min(1.0, resolution / extent))
        self.si.setup()

    def warm_up(self) -> None:
        """Call each checker once at the box centre, uncounted: a compiled checker's first
        call compiles it (or loads its cache; on a fresh install about a minute), which
        must not be spent inside a roadmap build's time limit or PRM*'s query budget."""
        mid = ((self.lower + self.upper) / 2)[None]
        self._is_valid(mid)
        if self.segment_valid is not None:
            self.segment_valid(mid, mid.copy())

    # -- conversions -------------------------------------------------------------------
    def from_state(self, s) -> np.ndarray:
        return np.fromiter((s[i] for i in range(self.dim)), dtype=float, count=self.dim)

    def to_state(self, q: np.ndarray):
        s = self.si.allocState()  # uninitialised memory: every coordinate is set below
        for i in range(self.dim):
            s[i] = float(q[i])
        return s

    # -- validity ----------------------------------------------------------------------
    def valid(self, q: np.ndarray) -> np.ndarray:
        q = np.asarray(q, dtype=float).reshape(-1, self.dim)
        self.n_checks += len(q)
        out = np.asarray(self._is_valid(q), dtype=bool).reshape(-1)
        if out.shape != (len(q),):
            raise ValueError(f"is_valid returned shape {out.shape} for {len(q)} states")
        return out

    def check_state(self, s) -> bool:
        return bool(self.valid(self.from_state(s)[None])[0])

    def segments_valid(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """(S,) every state of motion ``a[k] -> b[k]`` free: ``segment_valid`` in one call
        (counting each motion's ``m`` states), else the states in one ``valid`` call."""
        if self.segment_valid is None:
            segs = [_segment_states(x, y, self.resolution) for x, y in zip(a, b)]
            ok = self.valid(np.vstack(segs))
            bounds = np.cumsum([0] + [len(q) for q in segs])
            return np.array([ok[bounds[j] : bounds[j + 1]].all() for j in range(len(segs))],
                            dtype=bool)
        a = np.ascontiguousarray(a, dtype=float)
        b = np.ascontiguousarray(b, dtype=float)
        self.n_checks += int(np.maximum(
            1, np.ceil(np.linalg.norm(b - a, axis=1) / self.resolution)).sum())
        out = np.asarray(self.segment_valid(a, b), dtype=bool).reshape(-1)
        if out.shape != (len(a),):
            raise ValueError(f"segment_valid returned shape {out.shape} for {len(a)} motions")
        return out

    def _check_shape_and_limits(self, name: str, q) -> np.ndarray:
        q = np.asarray(q, dtype=float)
        if q.shape != (self.dim,):
            raise ValueError(f"{name} must have shape ({self.dim},), got {q.shape}")
        if not np.all(np.isfinite(q)):
            raise ValueError(f"{name} must be finite, got {q.tolist()}")
        outside = np.flatnonzero((q < self.lower) | (q > self.upper))
        if outside.size:
            raise ValueError(f"{name} is outside the joint limits at joints {outside.tolist()}")
        return q

    def check_query(self, start, goal) -> tuple[np.ndarray, np.ndarray]:
        """Validate a start and a goal: shape (D,), finite, inside limits, collision-free.
        Two (D,) arrays are checked in one pass (the messages come from the per-end checks
        when something is wrong), and both ends' collisions in one checker call: the segment
        form's (two one-state segments; a bound compiled checker answers them in
        microseconds, where its batch ``in_collision`` pays its input checks and set-up per
        call, about 0.1 ms) when there is one, else ``is_valid`` on both states at once."""
        q = np.empty((2, self.dim))
        if not (type(start) is np.ndarray and type(goal) is np.ndarray
                and start.shape == goal.shape == (self.dim,)):
            q[0] = self._check_shape_and_limits("start", start)
            q[1] = self._check_shape_and_limits("goal", goal)
        else:
            q[0], q[1] = start, goal
            if not ((q >= self.lower) & (q <= self.upper)).all():  # NaN fails both
                self._check_shape_and_limits("start", q[0])  # names the problem
                self._check_shape_and_limits("goal", q[1])
        start, goal = q[0], q[1]
        if self.segment_valid is not None:
            self.n_checks += 2
            ok = np.asarray(self.segment_valid(q, q.copy()), dtype=bool).reshape(-1)
            if ok.shape != (2,):
                raise ValueError(f"segment_valid returned shape {ok.shape} for 2 segments")
        else:
            ok = self.valid(q)
        for name, q_, free in (("start", start, ok[0]), ("goal", goal, ok[1])):
            if not free:
                raise ValueError(f"{name} in collision: {q_.tolist()}")
        return start, goal


def _ms(t0: float) -> float:
    return (time.perf_counter() - t0) * 1e3


def _path_from_ompl(space: _Space, pdef: ob.ProblemDefinition) -> np.ndarray:
    path = pdef.getSolutionPath()
    return np.array([space.from_state(s) for s in path.getStates()], dtype=float).reshape(
        -1, space.dim
    )


class _Baseline:
    """Shared constructor and helpers."""

    planner_name = ""

    def __init__(
        self,
        lower,
        upper,
        is_valid: ValidityFn,
        resolution: float = DEFAULT_RESOLUTION,
        segment_valid: SegmentFn | None = None,
    ):
        set_ompl_log_level()
        self._space = _Space(lower, upper, is_valid, resolution, segment_valid)
        self._space.warm_up()

    @property
    def dim(self) -> int:
        return self._space.dim

    @property
    def lower(self) -> np.ndarray:
        return self._space.lower.copy()

    @property
    def upper(self) -> np.ndarray:
        return self._space.upper.copy()

    @property
    def resolution(self) -> float:
        """Max Euclidean step (planned coordinates) between checked states of a segment."""
        return self._space.resolution

    @property
    def n_collision_checks(self) -> int:
        """Configurations checked since construction (offline and online)."""
        return self._space.n_checks

    def densify(self, path: np.ndarray) -> np.ndarray:
        """``densify(path, self.resolution)``: the states this planner's checks cover."""
        return densify(path, self.resolution)


# --------------------------------------------------------------------------------------
# PRM over a fixed roadmap
# --------------------------------------------------------------------------------------


#: PRMBaseline roadmaps up to this size keep an all-pairs shortest-path table (4,000
#: vertices: 128 MB of distances, 64 MB of predecessors); larger ones search per query
APSP_MAX_VERTICES = 4000


class PRMBaseline(_Baseline):
    """OMPL PRM as a multi-query baseline over a FIXED roadmap (planner ``"prm"``).

    Offline, :meth:`build` grows an OMPL ``PRM`` roadmap (``growRoadmapPtc`` until the
    planner holds ``n_vertices`` milestones; OMPL connects each new milestone to its 10
    nearest neighbours with motion checks), exports it through ``PlannerData`` and keeps
    the vertices (N, D) and undirected edges (E, 2).

    Online, :meth:`plan` never changes that roadmap (the paper's "500 vertices offline,
    10 nearest neighbours online", Appendix D): start and goal are each connected to at
    most ``k_neighbors`` nearest roadmap vertices by motion checks (the goal may also
    connect to the start, as when OMPL adds both as milestones), then the shortest path
    over the roadmap plus those edges is found from the roadmap's all-pairs shortest paths
    (Dijkstra once, offline; edge weight = Euclidean length): the best (start link, goal
    link) pair, or the direct link. The returned path is the roadmap polyline, not
    simplified.

    :meth:`plan_ompl_solve` is the comparison variant that calls OMPL's own ``PRM.solve``
    on the OMPL planner: it GROWS the planner's internal roadmap until start and goal
    connect, so its numbers are not those of the fixed-roadmap baseline (the exported
    roadmap used by :meth:`plan` is unaffected).
    """

    planner_name = "prm"

    def __init__(
        self,
        lower,
        upper,
        is_valid: ValidityFn,
        resolution: float = DEFAULT_RESOLUTION,
        k_neighbors: int = 10,
        segment_valid: SegmentFn | None = None,
    ):
        super().__init__(lower, upper, is_valid, resolution, segment_valid)
        if int(k_neighbors) < 1:
            raise ValueError("k_neighbors must be >= 1")
        self.k_neighbors = int(k_neighbors)
        self._planner: og.PRM | None = None
        self._pdef: ob.ProblemDefinition | None = None
        self.vertices = np.zeros((0, self.dim))
        self.edges = np.zeros((0, 2), dtype=np.int64)
        self.build_info: dict[str, float] = {}

    @property
    def is_built(self) -> bool:
        return len(self.vertices) > 0

    @property
    def n_vertices(self) -> int:
        return len(self.vertices)

    def build(
        self, n_vertices: int = 500, seed: int | None = None, max_seconds: float = 60.0
    ) -> None:
        """Grow the offline roadmap to exactly ``n_vertices`` milestones.

        Args:
            n_vertices: roadmap size (each growth step adds one valid sampled milestone).
            seed: if given, re-seeds OMPL's global RNG first (see module docs).
            max_seconds: safety limit; :class:`~nscdf.systems.FreeSpaceError` if the
                roadmap is not complete by then (almost no free space).
        """
        n_vertices = int(n_vertices)
        if n_vertices < 1:
            raise ValueError("n_vertices must be >= 1")
        if seed is not None:
            _seed_ompl(seed)
        t0 = time.perf_counter()
        checks0 = self._space.n_checks
        planner = og.PRM(self._space.si)
        pdef = ob.ProblemDefinition(self._space.si)
        planner.setProblemDefinition(pdef)
        planner.setup()
        # growRoadmapPtc is single-threaded, so a Python condition is safe here.
        enough = ob.PlannerTerminationCondition(lambda: planner.milestoneCount() >= n_vertices)
        ptc = ob.plannerOrTerminationCondition(
            enough, ob.timedPlannerTerminationCondition(float(max_seconds))
        )
        planner.growRoadmapPtc(ptc)
        if planner.milestoneCount() < n_vertices:
            raise FreeSpaceError(
                f"PRM roadmap reached only {planner.milestoneCount()} of {n_vertices} "
                f"vertices in {max_seconds} s"
            )
        self._planner, self._pdef = planner, pdef
        self._load_planner_data()
        self.build_info = {
            "build_ms": _ms(t0),
            "n_vertices": float(len(self.vertices)),
            "n_edges": float(len(self.edges)),
            "n_collision_checks": float(self._space.n_checks - checks0),
        }
        logger.info(
            "PRM roadmap: %d vertices, %d edges in %.0f ms",
            len(self.vertices),
            len(self.edges),
            self.build_info["build_ms"],
        )

    def _load_planner_data(self) -> None:
        pd_ = ob.PlannerData(self._space.si)
        self._planner.getPlannerData(pd_)
        n = pd_.numVertices()
        self.vertices = np.array(
            [self._space.from_state(pd_.getVertex(i).getState()) for i in range(n)], dtype=float
        ).reshape(n, self.dim)
        pairs = {(min(i, j), max(i, j)) for i in range(n) for j in pd_.getEdges(i) if i != j}
        self.edges = np.array(sorted(pairs), dtype=np.int64).reshape(-1, 2)
        w = np.linalg.norm(
            self.vertices[self.edges[:, 0]] - self.vertices[self.edges[:, 1]], axis=1
        )
        # Undirected graph stored both ways; the two query nodes are N (start) and N+1 (goal).
        self._rows = np.concatenate([self.edges[:, 0], self.edges[:, 1]])
        self._cols = np.concatenate([self.edges[:, 1], self.edges[:, 0]])
        self._weights = np.concatenate([w, w])
        self._tree = cKDTree(self.vertices)
        # all-pairs shortest paths over the fixed roadmap (offline; 500 vertices: 2 MB), so a
        # query's search is a min over its (start link, goal link) pairs, as OMPL's own PRM
        # search is C++ (a per-query sparse graph and Dijkstra cost 0.4-0.5 ms in Python)
        # (larger roadmaps, whose table would not fit comfortably: Dijkstra per query)
        self._graph = csr_matrix((self._weights, (self._rows, self._cols)), shape=(n, n))
        self._apsp = self._pred = None
        if n <= APSP_MAX_VERTICES:
            self._apsp, self._pred = dijkstra(self._graph, directed=True, return_predecessors=True)

    def _connect(self, q: np.ndarray, extra: np.ndarray | None = None) -> tuple[list, list]:
        """Motion-check q against its k nearest roadmap vertices (and ``extra``, if nearer).

        Returns (targets, lengths) of the valid connections; a target ``-1`` is ``extra``.
        All candidate segments are checked in one call (:meth:`_Space.segments_valid`).
        """
        k = min(self.k_neighbors, len(self.vertices))
        dist, idx = self._tree.query(q, k=k)
        dist, idx = np.atleast_1d(dist).astype(float), np.atleast_1d(idx).astype(np.int64)
        cand = list(zip(dist.tolist(), idx.tolist()))
        if extra is not None:
            cand.append((float(np.linalg.norm(extra - q)), -1))
            cand = sorted(cand)[:k]
        targets = np.array([self.vertices[i] if i >= 0 else extra for _, i in cand], dtype=float)
        ok = self._space.segments_valid(np.repeat(q[None], len(targets), axis=0), targets)
        good = np.flatnonzero(ok).tolist()
        return [cand[j][1] for j in good], [cand[j][0] for j in good]

    def plan(self, start, goal) -> PlanResult:
        """Answer a query over the fixed roadmap (see class docs); never raises on failure.

        Raises:
            RuntimeError: if :meth:`build` has not been called.
            ValueError: bad start/goal (shape, non-finite, outside limits, in collision).
        """
        if not self.is_built:
            raise RuntimeError("call build() before plan()")
        t0 = time.perf_counter()
        checks0 = self._space.n_checks
        start, goal = self._space.check_query(start, goal)
        phases = {"validate": _ms(t0)}

        def fail(msg: str) -> PlanResult:
            return failure(
                self.planner_name,
                self.dim,
                _ms(t0),
                msg,
                phases_ms=phases,
                n_collision_checks=self._space.n_checks - checks0,
            )

        t1 = time.perf_counter()
        s_to, s_len = self._connect(start)
        g_to, g_len = self._connect(goal, extra=start)
        phases["connect"] = _ms(t1)
        if not s_to:
            return fail(
                f"start could not be connected to any of its {self.k_neighbors} "
                "nearest roadmap vertices"
            )
        if not g_to:
            return fail(
                f"goal could not be connected to any of its {self.k_neighbors} "
                "nearest roadmap vertices"
            )

        t2 = time.perf_counter()
        # the shortest path over the roadmap plus the query's links: start -> a (a roadmap
        # vertex in s_to), the roadmap path a -> b (all-pairs table), b -> goal; or the
        # direct start -> goal link (target -1). Link lengths as before: at least 1e-12.
        a_ids = np.asarray(s_to, dtype=np.int64)
        a_len = np.maximum(np.asarray(s_len, dtype=float), 1e-12)
        on = [j for j, t in enumerate(g_to) if t >= 0]
        b_ids = np.asarray([g_to[j] for j in on], dtype=np.int64)
        b_len = np.maximum(np.asarray([g_len[j] for j in on], dtype=float), 1e-12)
        direct = [max(g_len[j], 1e-12) for j, t in enumerate(g_to) if t < 0]
        best, pair, pred = math.inf, None, None
        if a_ids.size and b_ids.size:
            if self._apsp is not None:
                table, pred = self._apsp[np.ix_(a_ids, b_ids)], self._pred
            else:  # one Dijkstra per start link
                table, pred = dijkstra(self._graph, directed=True, indices=a_ids,
                                       return_predecessors=True)
                table = table[:, b_ids]
            cost = a_len[:, None] + table + b_len[None, :]
            i, j = np.unravel_index(int(np.argmin(cost)), cost.shape)
            best, pair = float(cost[i, j]), (int(i), int(j))
        if direct and direct[0] <= best:
            best, pair = direct[0], None
        phases["search"] = _ms(t2)
        if not math.isfinite(best):
            return fail("start and goal connect to different components of the roadmap")
        if pair is None:
            path = np.stack([start, goal])
        else:
            i, j = pair
            a, b = int(a_ids[i]), int(b_ids[j])
            row = pred[a] if self._apsp is not None else pred[i]
            nodes = [b]
            while nodes[-1] != a:
                nodes.append(int(row[nodes[-1]]))
            nodes.reverse()
            path = np.vstack([start[None], self.vertices[nodes], goal[None]])
        return PlanResult(
            success=True,
            path=path,
            length=path_length(path),
            time_ms=_ms(t0),
            phases_ms=phases,
            planner=self.planner_name,
            n_collision_checks=self._space.n_checks - checks0,
        )

    def plan_ompl_solve(self, start, goal, seconds: float = 1.0) -> PlanResult:
        """OMPL's own ``PRM.solve(seconds)`` on the offline planner (planner ``prm_ompl``).

        For comparison only: OMPL adds start and goal as milestones and keeps growing the
        planner's internal roadmap until they connect, so the roadmap grows across queries.
        The fixed roadmap used by :meth:`plan` (``self.vertices``, ``self.edges``) is not
        affected; :attr:`ompl_milestone_count` shows the internal roadmap's size.
        """
        if self._planner is None:
            raise RuntimeError("call build() before plan_ompl_solve()")
        t0 = time.perf_counter()
        checks0 = self._space.n_checks
        start, goal = self._space.check_query(start, goal)
        phases = {"validate": _ms(t0)}
        t1 = time.perf_counter()
        self._planner.clearQuery()
        pdef = ob.ProblemDefinition(self._space.si)
        pdef.setStartAndGoalStates(self._space.to_state(start), self._space.to_state(goal))
        self._planner.setProblemDefinition(pdef)
        self._pdef = pdef
        status = self._planner.solve(float(seconds))
        phases["solve"] = _ms(t1)
        name = "prm_ompl"
        return _ompl_result(name, self._space, pdef, self.dim, t0, phases, checks0,
                            f"OMPL PRM: {status.asString()}")

    @property
    def ompl_milestone_count(self) -> int:
        """Milestones in the OMPL planner (grows only through :meth:`plan_ompl_solve`)."""
        return 0 if self._planner is None else int(self._planner.milestoneCount())


# --------------------------------------------------------------------------------------
# PRM*
# --------------------------------------------------------------------------------------


class PRMStarBaseline(_Baseline):
    """OMPL PRM* (planner ``"prm_star"``), solved with ``solve(time_limit)``.

    Each :meth:`plan` builds a fresh ``og.PRMstar`` on the shared SpaceInformation, so
    queries are independent: the roadmap is grown from scratch within the time budget
    (PRM* always spends its whole budget, refining the path). The solution path is
    returned as OMPL produced it (no simplification, no interpolation); ``length`` is
    :func:`~nscdf.plan.result.path_length` in planned coordinates.

    Args:
        seed: if given, re-seeds OMPL's global RNG once here (OMPL's seed is process-wide;
            every planner created afterwards derives its RNG from it).
        segment_valid: optional segment form of the checker for motion validation (module
            docstring); PRM takes it too.
    """

    planner_name = "prm_star"

    def __init__(
        self,
        lower,
        upper,
        is_valid: ValidityFn,
        resolution: float = DEFAULT_RESOLUTION,
        seed: int | None = None,
        segment_valid: SegmentFn | None = None,
    ):
        super().__init__(lower, upper, is_valid, resolution, segment_valid)
        if seed is not None:
            _seed_ompl(seed)
        self.last_milestone_count = 0

    def plan(self, start, goal, time_limit: float = 1.0) -> PlanResult:
        """Solve one query with a ``time_limit``-second budget; failure is a PlanResult."""
        time_limit = float(time_limit)
        if not (time_limit > 0 and math.isfinite(time_limit)):
            raise ValueError("time_limit must be a positive number of seconds")
        t0 = time.perf_counter()
        checks0 = self._space.n_checks
        start, goal = self._space.check_query(start, goal)
        phases = {"validate": _ms(t0)}

        t1 = time.perf_counter()
        planner = og.PRMstar(self._space.si)
        pdef = ob.ProblemDefinition(self._space.si)
        pdef.setStartAndGoalStates(self._space.to_state(start), self._space.to_state(goal))
        planner.setProblemDefinition(pdef)
        planner.setup()
        phases["setup"] = _ms(t1)
        t2 = time.perf_counter()
        status = planner.solve(time_limit)  # C++ timed condition; never a Python callable
        phases["solve"] = _ms(t2)
        self.last_milestone_count = int(planner.milestoneCount())
        return _ompl_result(
            self.planner_name, self._space, pdef, self.dim, t0, phases, checks0,
            f"OMPL PRM* found no exact solution in {time_limit} s ({status.asString()})",
        )


# --------------------------------------------------------------------------------------
# local planner into a union of balls (PBRM's last resort for a query end)
# --------------------------------------------------------------------------------------


class _OwnerMotionValidator(ob.MotionValidator):
    """Motion validity from the owner's ``_motion(a, b)`` (weakly held, see
    :class:`_SegmentMotionValidator`)."""

    def __init__(self, si: ob.SpaceInformation, owner: BallRegionRRT):
        super().__init__(si)
        self._owner_ref = weakref.ref(owner)

    def checkMotion(self, s1, s2) -> bool:  # OMPL's method name
        o = self._owner_ref()
        return False if o is None else o._motion(s1, s2)


class _BallRegion(ob.GoalSampleableRegion):
    """Goal region: the points within ``reach_j`` of a centre ``c_j``. Goal samples (RRT's
    goal bias) are drawn in the spheres of ``sample_ids``."""

    def __init__(self, si, dim: int, centres: np.ndarray, reach: np.ndarray,
                 sample_ids: np.ndarray, lower: np.ndarray, upper: np.ndarray,
                 rng: np.random.Generator):
        super().__init__(si)
        self.setThreshold(1e-12)  # OMPL: satisfied when distanceGoal < threshold
        self._dim, self._c, self._reach = dim, centres, reach
        self._ids, self._lo, self._hi, self._rng = sample_ids, lower, upper, rng

    def _q(self, s) -> np.ndarray:
        return np.fromiter((s[i] for i in range(self._dim)), dtype=float, count=self._dim)

    def gap(self, q: np.ndarray) -> np.ndarray:
        """(M,) how far ``q`` is from each sphere (<= 0: inside)."""
        return np.linalg.norm(self._c - q, axis=1) - self._reach

    def distanceGoal(self, s) -> float:  # OMPL's method name
        return max(float(self.gap(self._q(s)).min()), 0.0)

    def sampleGoal(self, s) -> None:  # OMPL's method name
        j = int(self._ids[self._rng.integers(len(self._ids))])
        u = self._rng.normal(size=self._dim)
        u *= self._reach[j] * self._rng.uniform() ** (1.0 / self._dim) / max(np.linalg.norm(u), 1e-12)
        p = np.clip(self._c[j] + u, self._lo, self._hi)
        for i in range(self._dim):
            s[i] = float(p[i])

    def maxSampleCount(self) -> int:  # OMPL's method name
        return 1 << 30


class BallRegionRRT:
    """OMPL's RRT from one configuration until it enters one of a set of spheres.

    PBRM connects a query end by the field or by straight checked segments; when both fail
    (the end sits in a pocket the field cannot certify and no straight segment leaves it),
    this grows OMPL's RRT from the end, every motion checked by ``segment_free``, until a
    state lies within ``reach_j`` of a centre ``c_j`` (PBRM: inside a roadmap ball, or
    next to a radius-0 hybrid vertex), goal-biased towards the spheres nearest to the end.

    Args:
        lower, upper: (D,) joint limits (planned coordinates).
        segment_free: ``(a (S, D), b (S, D)) -> (S,) bool``; called with one segment at a
            time (a zero-length segment checks one state).
        range_: RRT's step length (planned units); None: 10 % of the C-space diagonal.
        goal_bias: RRT's goal bias.

    The defaults were chosen on the query ends PBRM could not link in a 10 x 10 benchmark
    (mr, sc4): at 10 % of the diagonal and goal bias 0.05 all of 20 tries succeeded, at
    1-5 % or with bias 0.2 RRT failed more often within 50 ms (most motions out of a
    pocket collide, and longer steps reach the balls in fewer of them).

    Seeding: goal samples come from a numpy generator seeded per call; RRT's own samples
    come from OMPL's process-wide seed generator (see the module notes on seeding).
    """

    def __init__(self, lower, upper, segment_free, range_: float | None = None,
                 goal_bias: float = 0.05):
        self.lower = np.asarray(lower, dtype=float).reshape(-1)
        self.upper = np.asarray(upper, dtype=float).reshape(-1)
        if self.lower.shape != self.upper.shape or np.any(self.upper <= self.lower):
            raise ValueError("lower and upper must be (D,) arrays with upper > lower")
        self.dim = int(self.lower.size)
        self._segment_free = segment_free
        extent = float(np.linalg.norm(self.upper - self.lower))
        self.range = 0.1 * extent if range_ is None else float(range_)
        if not (self.range > 0 and math.isfinite(self.range)):
            raise ValueError(f"range_ must be a positive number, got {range_}")
        self.goal_bias = float(goal_bias)
        self.n_checks = 0
        self.space = ob.RealVectorStateSpace(self.dim)
        bounds = ob.RealVectorBounds(self.dim)
        for i in range(self.dim):
            bounds.setLow(i, float(self.lower[i]))
            bounds.setHigh(i, float(self.upper[i]))
        self.space.setBounds(bounds)
        self.si = ob.SpaceInformation(self.space)
        ref = weakref.ref(self)  # weakly bound, as in _Space

        def valid(s) -> bool:
            o = ref()
            return False if o is None else o._state(s)

        self.si.setStateValidityChecker(valid)
        self._validator = _OwnerMotionValidator(self.si, self)  # keep alive
        self.si.setMotionValidator(self._validator)
        self.si.setup()
        set_ompl_log_level()

    def _vec(self, s) -> np.ndarray:
        return np.fromiter((s[i] for i in range(self.dim)), dtype=float, count=self.dim)

    def _state(self, s) -> bool:
        q = self._vec(s)[None]
        self.n_checks += 1
        return bool(self._segment_free(q, q)[0])

    def _motion(self, s1, s2) -> bool:
        self.n_checks += 1
        return bool(self._segment_free(self._vec(s1)[None], self._vec(s2)[None])[0])

    def plan(self, q: np.ndarray, centres: np.ndarray, reach: np.ndarray,
             sample_ids: np.ndarray | None = None, seconds: float = 0.1,
             seed: int = 0) -> tuple[np.ndarray | None, int, int]:
        """RRT from ``q`` (a valid configuration) into the spheres ``(centres, reach)``.

        Args:
            q: (D,) start of the tree.
            centres: (M, D) sphere centres; reach: (M,) radii (> 0).
            sample_ids: spheres the goal bias samples in (default: all).
            seconds: time budget (OMPL's C++ timed condition).
            seed: seed of the goal samples.

        Returns:
            ``(path, index, checks)``: the states after ``q`` up to the first one inside a
            sphere ((K, D), K >= 1) and that sphere's index, or ``(None, -1, checks)``;
            ``checks`` counts the states and motions checked.
        """
        q = np.asarray(q, dtype=float).reshape(-1)
        centres = np.asarray(centres, dtype=float).reshape(-1, self.dim)
        reach = np.asarray(reach, dtype=float).reshape(-1)
        if reach.shape != (len(centres),) or np.any(~(reach > 0)):
            raise ValueError("reach must hold one positive radius per centre")
        if len(centres) == 0:
            return None, -1, 0
        if not (seconds > 0 and math.isfinite(seconds)):
            raise ValueError(f"seconds must be a positive number, got {seconds}")
        ids = np.arange(len(reach)) if sample_ids is None else np.asarray(sample_ids, dtype=np.int64)
        checks0 = self.n_checks
        region = _BallRegion(self.si, self.dim, centres, reach, ids, self.lower, self.upper,
                             np.random.default_rng(seed))
        pdef = ob.ProblemDefinition(self.si)
        start = self.si.allocState()
        for i in range(self.dim):
            start[i] = float(q[i])
        pdef.addStartState(start)
        pdef.setGoal(region)
        planner = og.RRT(self.si)
        planner.setRange(self.range)
        planner.setGoalBias(self.goal_bias)
        planner.setProblemDefinition(pdef)
        planner.setup()
        planner.solve(float(seconds))  # C++ timed condition; never a Python callable
        checks = self.n_checks - checks0
        if not pdef.hasExactSolution():
            return None, -1, checks
        path = np.array([self._vec(s) for s in pdef.getSolutionPath().getStates()], dtype=float)
        path = path.reshape(-1, self.dim)[1:]  # the states after q
        if len(path) == 0:
            return None, -1, checks
        gap = region.gap(path[-1])
        j = int(np.argmin(gap))
        if gap[j] > 0:  # OMPL reported an exact solution: its last state is inside
            return None, -1, checks
        return path, j, checks
