"""One entry point over the planners: PBRM, PBRM* (also with checked shortcuts), PRM and PRM*.

:class:`Planner` (or :func:`make_planner`) builds the offline part once and answers
``plan(start, goal) -> PlanResult`` for one system and world:

==================  ================================================================  ==========================
name                offline                                                           online
==================  ================================================================  ==========================
pbrm                PBRM roadmap (:func:`~nscdf.plan.roadmap.build_roadmap`, 250)     centre path
pbrm_star           same roadmap                                                      corridor program
pbrm_star_shortcut  same roadmap                                                      corridor program, then
                                                                                      checked shortcuts
prm                 OMPL PRM roadmap, fixed at 500 vertices                           10 nearest, Dijkstra
prm_star            none                                                              OMPL PRM*, 1 s budget
==================  ================================================================  ==========================

``pbrm_star_shortcut`` is PBRM* followed by greedy shortcuts between path vertices, each
segment checked by the hybrid checker (:meth:`PBRMPlanner._shortcut
<nscdf.plan.pbrm.PBRMPlanner._shortcut>`): shorter paths that leave the ball corridor
where a shortcut is taken, for a few hundred microseconds more (phase ``shortcut``).
``pbrm_star`` itself cuts the corners of its path by checked segments
(``PlannerSettings.corner_cuts``, ``corner_full``: each corner dropped where its neighbours
see each other, else cut); ``PlannerSettings.hybrid_shortcut`` (off by default since
2026-12-23) also shortens the checked pieces of its path, those through radius-0 hybrid
vertices, RRT states and hybrid ends, which the corridor program cannot move.

PBRM/PBRM* use a distance field (``DistanceField`` protocol): the learned field, or by
default the certified :class:`~nscdf.plan.clearance_field.ClearanceField`. The OMPL
baselines use a validity checker, selectable by name (:data:`CHECKERS`) and reported in
:attr:`Planner.label`: ``"fcl"``, the exact python-fcl checker; ``"batched"``, the numpy
checker (:class:`~nscdf.collision.BatchedChecker`, the same URDF primitives with closed-form
tests); ``"compiled"``, the same tests in one fused numba kernel
(:class:`~nscdf.collision.CompiledChecker`); ``"fastest"``, the project's fastest
exact-equivalent checker (:class:`~nscdf.collision.FastestChecker`, today the compiled one).
The verdicts of all but FCL are identical; they equal FCL's except within 1e-5 m of contact.

Verification. Every returned path is re-checked by the exact python-fcl checker on the path
densified at ``resolution`` planned units (Euclidean), by default
:data:`~nscdf.plan.ompl_adapters.DEFAULT_RESOLUTION` = 0.02, the OMPL adapters'
motion-validation resolution (the same :func:`~nscdf.plan.ompl_adapters.densify`, so never
coarser than what OMPL checked); the verdict is ``PlanResult.fcl_collision_free``. The
verification is not part of ``time_ms``; its duration is :attr:`Planner.last_verify_ms`.

Inputs. ``start`` and ``goal`` must have shape (D,), be finite and inside the planned joint
limits (``ValueError`` naming which), and be collision-free for the exact checker
(``ValueError("start in collision ...")`` / ``"goal in collision ..."``). A free query the
planner cannot connect (e.g. a zero field radius at a joint limit) is a failed
``PlanResult`` with a message, not an exception.

Example:
    >>> import numpy as np
    >>> from nscdf import World, systems
    >>> s = systems.get("sc3")
    >>> w = World("sc3", [{"family": "sphere", "g": [0.3, 0.2, 0.1, 0.05]}])
    >>> p = make_planner("pbrm_star", s, w, n_balls=40, seed=0)
    >>> r = p.plan(np.array([-1.0, 0.5, 0.5]), np.array([1.0, -0.5, 0.5]))
    >>> r.planner, r.fcl_collision_free in (True, None)
    ('pbrm_star', True)
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, fields
from dataclasses import field as dc_field
from pathlib import Path

import numpy as np

from nscdf.collision import BatchedChecker, CompiledChecker, ExactChecker, FastestChecker
from nscdf.plan.corner import corner_cut_validator
from nscdf.plan.field import DistanceField
from nscdf.plan.ompl_adapters import DEFAULT_RESOLUTION, PRMBaseline, PRMStarBaseline, densify
from nscdf.plan.pbrm import PBRMPlanner
from nscdf.plan.result import PlanResult, check_corner_cut, failure
from nscdf.plan.roadmap import (
    Roadmap,
    add_hybrid_vertices,
    bridge_components,
    build_roadmap,
    connect_components,
)
from nscdf.plan.wrist import WristBackend, proxy_world
from nscdf.systems.registry import FreeSpaceError, System
from nscdf.systems.registry import get as get_system
from nscdf.world import World

logger = logging.getLogger(__name__)

__all__ = ["CHECKERS", "PLANNERS", "Planner", "PlannerSettings", "make_planner", "verify_path"]


#: settings whose default (``None`` in :class:`PlannerSettings`) depends on the system:
#: field -> {system id: value}, with the value for every other system under ``None``.
#: mr's PBRM* corners need a larger excess before they are cut: its paths are 3 % shorter
#: than PRM*'s at 0.1, and 0.2 halves its corner cuts' time for paths within 1 % of PRM*'s
#: (docs/design.md, "A per-system corner excess").
SYSTEM_DEFAULTS: dict[str, dict[str | None, object]] = {
    "corner_min_excess": {"mr": 0.2, None: 0.1},
}


@dataclass
class PlannerSettings:
    """Offline and online settings (paper Appendix D defaults).

    Attributes:
        n_balls: PBRM roadmap balls (paper 250).
        prm_vertices: PRM roadmap vertices (paper 500).
        k_neighbors: nearest neighbours tried online by PBRM and PRM (paper 10).
        prm_star_time: PRM* time budget per query in seconds (paper 1 s).
        resolution: motion-validation resolution of the OMPL planners AND of the exact
            re-check of every returned path (planned units, Euclidean).
        checker: validity checker of the OMPL baselines, a key of :data:`CHECKERS`.
        seed: seeds the PBRM roadmap sampling and OMPL's (process-wide) RNG.
        roadmap_kwargs: extra keyword arguments of :func:`build_roadmap`.
        hybrid: PBRM/PBRM* connect a start or goal that the field cannot certify (inside
            the safety margin) to the roadmap with exact-checked segments (paper Sec. 5).
        hybrid_checker: the checker (a key of :data:`CHECKERS`) of those segments and of
            the hybrid edges joining roadmap components; ``"fastest"`` (default) agrees
            with python-fcl (tested) and every returned path is re-checked by python-fcl.
        hybrid_vertices: with ``hybrid``, up to this many free configurations outside every
            ball (free for the hybrid checker) join the roadmap as radius-0 vertices with
            checked edges to their ``hybrid_k`` nearest vertices
            (:func:`~nscdf.plan.roadmap.add_hybrid_vertices`): they cover the free space
            next to obstacles that the conservative field leaves without balls; 500
            (default; 200 before 2026-12-21) lets PBRM* take the narrow passages PRM*
            takes in cluttered worlds (docs/design.md). 0: none.
        hybrid_k: edges tried per hybrid vertex (its nearest vertices); 0: PRM*'s
            ``ceil(e (1 + 1/D) ln N)`` for the ``N`` vertices
            (:func:`~nscdf.plan.roadmap.prm_star_neighbours`, 21-24 for 750; the default
            until 2026-12-25). Default 200 (with ``corner_min_excess`` 0.1): the roadmap's
            paths through the hybrid vertices are straighter, so PBRM*'s corner cuts check
            about half the states for the same length (docs/design.md, "Hybrid vertices
            seen from further").
        hybrid_edge_refine: the offline hybrid edges (hybrid vertices' edges, components
            joined by checked segments or RRT paths) are checked at ``resolution`` over this
            integer (default 4; 1: at ``resolution``). They are long, pass close to the
            obstacles and serve every query, so their states are denser than the online
            checks' (docs/design.md, "Hybrid vertices seen from further").
        max_repairs: when python-fcl rejects a PBRM/PBRM* path (the learned field was wrong
            somewhere), the balls and edges containing the colliding states are removed
            from the planner's roadmap and the query is answered again, up to this many
            times (0: return the rejected path as it is, with ``fcl_collision_free=False``).
            Default 10: in the 10 x 10 benchmark 3 (of 700) sc4 paths still collided after
            3 repairs; after 10 their queries end as failures instead. A repair costs an
            exact check of the rejected path (tens of ms), and only rejected queries pay it.
        rrt_time: with ``hybrid``, seconds of OMPL's RRT from a query end that neither the
            field nor straight checked segments link to the roadmap (motions checked by the
            hybrid checker), until it enters a roadmap ball; 0: such an end fails.
        rrt_bridge_time: with ``hybrid``, seconds of the same RRT from the start into the
            goal's roadmap component when the roadmap holds them apart; 0 (default): off.
            In the cluttered benchmark (sc3, 10 x 10) 0.1 s answered no additional query
            and made the 24 unsolvable ones (for PRM and PRM* too) cost 0.1 s each.
        bridge_time: with ``hybrid``, seconds of OMPL's RRT per roadmap component that no
            straight checked segment joins to the largest one, spent once when the roadmap
            is built (:func:`~nscdf.plan.roadmap.bridge_components`); 0: off.
        bridge_components: at most this many such components are bridged (largest first).
        lazy_links: PBRM/PBRM* trace a query end's candidate links only as the search needs
            them (:class:`~nscdf.plan.pbrm.PBRMPlanner`, ``lazy_links``): the same paths as
            tracing every candidate first, with fewer field evaluations. False: eager.
        hybrid_shortcut: with ``hybrid``, PBRM* shortens the checked pieces of its path (the
            segments through radius-0 hybrid vertices, RRT states and hybrid ends, which the
            corridor program cannot move) by greedy shortcuts checked by the hybrid checker
            (:meth:`~nscdf.plan.pbrm.PBRMPlanner._shortcut_hybrid`, phase ``shortcut``); the
            pieces inside balls stay the corridor program's. Default False since 2026-12-23:
            the corner cuts with ``corner_full`` cover it (they drop a hybrid vertex where
            its neighbours see each other), with shorter paths on five of the benchmark's
            seven system-settings and less time on four (docs/design.md, "Corner cuts").
        corner_cuts: with ``hybrid``, passes of corner cutting over PBRM*'s whole path after
            the shortcuts (:func:`~nscdf.plan.result.corner_cut`, phase ``shortcut``): at a
            corner, a segment checked by the hybrid checker between points on its two
            segments replaces it, so the path leaves the corridor's conservative balls and
            the roadmap's vertices and is pulled towards the taut path around the
            obstacles. Default 2 (since 2026-12-23): on the benchmark's worlds (quick
            fields) PBRM*'s mean length 1.8-7.1 % shorter, within 1.02 of PRM*'s with the
            compiled checker and 1 s in every row (1.00-1.10 before), for 5-90 us more per
            query (docs/design.md, "Corner cuts"). 0: off.
        corner_fraction: how far from the corner the cut segment starts and ends, as a
            fraction of the longer of its two segments (0 < f < 1; default 0.5).
        corner_min_excess: a corner is tried only if its two segments exceed the straight
            line between their far ends by more than this fraction of it. ``None`` (the
            default): the system's value in :data:`SYSTEM_DEFAULTS`, set by
            :meth:`for_system` when a :class:`Planner` is made (mr 0.2, every other
            system 0.1; 0.1 since 2026-12-25, with ``hybrid_k`` 200; 0.05 before).
        corner_full: first try the segment between the corner's two neighbours (the corner
            dropped, as a shortcut would), then the two cuts. Default True since
            2026-12-23.
        corridor_gap: PBRM*'s string-pulled corridor path is returned when its length is
            certified within this fraction of the corridor program's optimum (the dual bound
            of :class:`~nscdf.plan.corridor.CorridorSolver`, ``pull_tol``), else the conic
            program solves the corridor. Default 1e-3 (the solver's own default is 1e-6):
            fewer corridors left to the conic program (the optimize phase's mean 74 -> 16
            us on sc3 paper queries, 126 -> 36 on sc4 paper) for mean path lengths within
            0.02 % after the corner cuts (docs/design.md, "Corridor gap"). In (0, 1).
        compiled_query: PBRM/PBRM* answer a query in one compiled call when the field is
            the learned one and ``hybrid_checker`` is ``"fastest"`` or ``"compiled"``:
            the same results as the op-by-op query (:mod:`nscdf.plan._fused`), which False
            forces (e.g. to compare the two: ``--pbrm compiled_query=false``).
        fold_field: PBRM/PBRM* evaluate the learned field's small batches (query ends,
            traced links and chains) through its networks folded over cells of the joint
            limits (:meth:`~nscdf.learn.field.NeuralSCDF.fold_small_batches`): per cell only
            the neurons whose sign the cell leaves open, the same values up to float32
            rounding. The fold is built once per world when the planner is (about 1 s per
            network and obstacle, reported in ``build_info["fold_s"]`` and in the build
            time); the roadmap itself is grown with the dense field. False: dense.
    """

    n_balls: int = 250
    prm_vertices: int = 500
    k_neighbors: int = 10
    prm_star_time: float = 1.0
    resolution: float = DEFAULT_RESOLUTION
    checker: str = "batched"
    seed: int | None = 0
    roadmap_kwargs: dict = dc_field(default_factory=dict)
    hybrid: bool = True
    hybrid_checker: str = "fastest"
    hybrid_vertices: int = 500
    hybrid_k: int = 200
    hybrid_edge_refine: int = 4
    max_repairs: int = 10
    rrt_time: float = 0.1
    rrt_bridge_time: float = 0.0
    bridge_time: float = 0.1
    bridge_components: int = 8
    lazy_links: bool = True
    hybrid_shortcut: bool = False
    corner_cuts: int = 2
    corner_fraction: float = 0.5
    corner_min_excess: float | None = None
    corner_full: bool = True
    corridor_gap: float = 1e-3
    compiled_query: bool = True
    fold_field: bool = True

    def __post_init__(self) -> None:
        self.validate()

    def validate(self) -> None:
        """Raise ``ValueError`` naming the first invalid setting."""
        for what in ("checker", "hybrid_checker"):
            if getattr(self, what) not in CHECKERS:
                raise ValueError(f"unknown {what} {getattr(self, what)!r}; valid: "
                                 f"{', '.join(CHECKERS)}")
        for what in ("hybrid", "lazy_links", "hybrid_shortcut", "compiled_query", "fold_field"):
            if not isinstance(getattr(self, what), (bool, np.bool_)):
                raise ValueError(f"{what} must be true or false, got {getattr(self, what)!r}")
        for what, low in (("n_balls", 1), ("prm_vertices", 1), ("k_neighbors", 1),
                          ("hybrid_vertices", 0), ("hybrid_k", 0), ("hybrid_edge_refine", 1),
                          ("max_repairs", 0), ("bridge_components", 0)):
            v = getattr(self, what)
            if isinstance(v, bool) or not (isinstance(v, (int, np.integer)) and v >= low):
                raise ValueError(f"{what} must be an integer >= {low}, got {v!r}")
        for what in ("prm_star_time", "rrt_time", "rrt_bridge_time", "bridge_time"):
            v = getattr(self, what)
            if isinstance(v, bool) or not (isinstance(v, (int, float, np.integer, np.floating))
                                           and math.isfinite(v) and v >= 0):
                raise ValueError(f"{what} must be a number of seconds >= 0, got {v!r}")
        check_corner_cut(self.corner_cuts, self.corner_fraction,
                         0.0 if self.corner_min_excess is None else self.corner_min_excess,
                         self.corner_full)
        g = self.corridor_gap
        if isinstance(g, bool) or not (isinstance(g, (int, float, np.integer, np.floating))
                                       and 0.0 < g < 1.0):
            raise ValueError(f"corridor_gap must lie in (0, 1), got {g!r}")
        r = self.resolution
        if isinstance(r, bool) or not (isinstance(r, (int, float, np.integer, np.floating))
                                       and 0 < r <= DEFAULT_RESOLUTION):
            raise ValueError(
                f"resolution must be in (0, {DEFAULT_RESOLUTION}] (no coarser than the OMPL "
                f"adapters' motion validation), got {r!r}"
            )

    @classmethod
    def with_options(cls, options: Mapping | None = None, **base) -> PlannerSettings:
        """Settings from ``base`` keyword arguments updated by ``options`` (e.g. the
        ``benchmark.pbrm`` section of params.yaml); an unknown key is a ``ValueError`` that
        lists the valid ones."""
        opts = dict(options or {})
        valid = {f.name for f in fields(cls)}
        unknown = sorted(set(opts) - valid)
        if unknown:
            raise ValueError(f"unknown planner setting(s) {unknown}; valid: {sorted(valid)}")
        return cls(**{**base, **opts})  # __post_init__ validates

    def for_system(self, system_id: str) -> PlannerSettings:
        """A copy with every setting left at ``None`` set to ``system_id``'s default
        (:data:`SYSTEM_DEFAULTS`); settings given explicitly are kept."""
        values = vars(self).copy()
        for name, by_system in SYSTEM_DEFAULTS.items():
            if values[name] is None:
                values[name] = by_system.get(system_id, by_system[None])
        return type(self)(**values)


def _fcl_validity(system: System, world: World) -> Callable[[np.ndarray], np.ndarray]:
    chk = ExactChecker(system)
    return lambda q: ~chk.in_collision(q, world)


def _batched_validity(system: System, world: World) -> Callable[[np.ndarray], np.ndarray]:
    chk = BatchedChecker(system, n_threads=1)  # small batches: threads only add overhead
    return lambda q: ~chk.in_collision(q, world)


#: uniform samples of the free-space probe before an offline build (a few milliseconds)
FREE_PROBE = 10_000

#: validity checkers of the OMPL baselines: name -> factory(system, world) -> is_valid
CHECKERS: dict[str, Callable[[System, World], Callable[[np.ndarray], np.ndarray]]] = {
    "fcl": _fcl_validity,
    "batched": _batched_validity,
    "compiled": lambda system, world: CompiledChecker(system, n_threads=1).validity(world),
    # the fastest at every batch size (nscdf.collision.hybrid): today the compiled one
    "fastest": lambda system, world: FastestChecker(system, n_threads=1).validity(world),
}


#: checkers that test whole segments in one call (same states as densify, early exit)
_SEGMENT_CHECKERS = {"compiled": CompiledChecker, "fastest": FastestChecker}


# ---------------------------------------------------------------------------- backends
class _PBRMBackend:
    uses_field = True
    uses_checker = False

    def __init__(self, p: Planner, star: bool, shortcut: bool = False) -> None:
        if shortcut and not p.settings.hybrid:
            raise ValueError(f"{p.name} needs hybrid=True: its shortcuts are checked by the "
                             "hybrid checker")
        self.p, self.star, self.shortcut = p, star, shortcut
        self.impl: PBRMPlanner | None = None
        self._valid = None  # hybrid checker, created on first use
        self._seg_checker = None  # its whole-segment form, if it has one
        self._seg_valid = None  # that form's segments_valid, bound to the world
        self._seg_valid_offline = None  # the same at the offline hybrid edges' resolution
        self._seg_short = None  # and its shortcut
        self._seg_corner = None  # and its corner cuts

    def build(self) -> dict:
        p = self.p
        t0 = time.perf_counter()
        if p.roadmap is None:
            p.roadmap = build_roadmap(
                p.field, p.system.lower, p.system.upper, n_balls=p.settings.n_balls,
                rng=p.settings.seed, **p.settings.roadmap_kwargs,
            )
            if p.settings.hybrid:  # checked vertices where the field sees no free space, then
                # join the components the conservative field left apart
                t1 = time.perf_counter()
                if p.settings.hybrid_vertices > 0:
                    rng = np.random.default_rng(p.settings.seed)
                    nv = add_hybrid_vertices(
                        p.roadmap, lambda count: p.system.sample_free(count, p.world, rng),
                        self._segments_free_all, n=p.settings.hybrid_vertices,
                        k=p.settings.hybrid_k or None,
                    )
                    logger.info("PBRM roadmap: %d hybrid vertices", nv)
                n = connect_components(p.roadmap, self._segments_free_all)
                if p.settings.bridge_time > 0 and p.settings.bridge_components > 0:
                    bridge_components(p.roadmap, self._segments_free_all,
                                      seconds=p.settings.bridge_time,
                                      max_components=p.settings.bridge_components,
                                      k=p.settings.k_neighbors, seed=p.settings.seed)
                p.roadmap.stats["time_hybrid_s"] = time.perf_counter() - t1
                p.roadmap.stats["time_total_s"] = p.roadmap.stats.get("time_total_s", 0.0) + (
                    time.perf_counter() - t1)
                logger.info("PBRM roadmap: %d hybrid edges join its components", n)
        else:
            rm = p.roadmap
            if rm.dim != p.system.dof or not (
                np.allclose(rm.lower, p.system.lower) and np.allclose(rm.upper, p.system.upper)
            ):
                raise ValueError(
                    f"roadmap (dim {rm.dim}, limits {rm.lower}..{rm.upper}) does not match "
                    f"system {p.system.id}"
                )
        fold_s = 0.0
        fold = getattr(p.field, "fold_small_batches", None)
        if p.settings.fold_field and fold is not None:  # after the roadmap: grown densely
            fold_s = fold()
        fused = None
        if p.settings.hybrid and p.settings.compiled_query:  # the compiled checker's
            # kernels, for the one-call query
            self._checkers()
            bundle = getattr(self._seg_checker, "kernel_bundle", None)
            fused = bundle(p.world, p.settings.resolution) if bundle is not None else None
        self.impl = PBRMPlanner(
            p.field, p.system.lower, p.system.upper, p.roadmap,
            k_neighbors=p.settings.k_neighbors, star=self.star,
            segment_checker=self._segments_free if p.settings.hybrid else None,
            shortcut=self.shortcut, rrt_time=p.settings.rrt_time,
            hybrid_shortcut=self.star and p.settings.hybrid and p.settings.hybrid_shortcut,
            path_shortcut=(self._path_shortcut if p.settings.hybrid
                           and p.settings.hybrid_checker in _SEGMENT_CHECKERS else None),
            corner_cuts=p.settings.corner_cuts if self.star and p.settings.hybrid else 0,
            corner_fraction=p.settings.corner_fraction,
            corner_min_excess=p.settings.corner_min_excess,
            corner_full=p.settings.corner_full, corridor_gap=float(p.settings.corridor_gap),
            resolution=p.settings.resolution,
            path_corner_cut=(self._path_corner_cut if p.settings.hybrid
                             and p.settings.hybrid_checker in _SEGMENT_CHECKERS else None),
            rrt_bridge_time=p.settings.rrt_bridge_time, lazy_links=p.settings.lazy_links,
            fused_checker=fused, compiled_query=p.settings.compiled_query,
        )
        if p.settings.hybrid:  # the hybrid checker's set-up (feasibility map, world
            # binding, first-call dispatch) is offline work, not the first query's
            self._checkers()
            if self._seg_checker is not None:
                q = np.ascontiguousarray(((p.system.lower + p.system.upper) / 2)[None], dtype=float)
                self._seg_valid(q, q)
                self._seg_short(np.vstack([q, q, q]))
                self._seg_corner(np.vstack([q, q, q]), 1, 0.5, 0.0, p.settings.corner_full)
        return {"build_s": time.perf_counter() - t0, "fold_s": fold_s, **{
            k: v for k, v in p.roadmap.stats.items() if isinstance(v, (int, float, bool))
        }}

    def plan(self, start: np.ndarray, goal: np.ndarray) -> PlanResult:
        return self.impl.plan(start, goal)

    def _checkers(self) -> None:
        """Create the hybrid checker (and its whole-segment form) on first use."""
        p = self.p
        if self._valid is None:
            self._valid = CHECKERS[p.settings.hybrid_checker](p.system, p.world)
            self._seg_checker = _SEGMENT_CHECKERS.get(p.settings.hybrid_checker)
            if self._seg_checker is not None:
                self._seg_checker = self._seg_checker(p.system, n_threads=1)
                self._seg_valid = self._seg_checker.segments_validator(p.world, p.settings.resolution)
                self._seg_valid_offline = self._seg_checker.segments_validator(
                    p.world, p.settings.resolution / p.settings.hybrid_edge_refine)
                self._seg_short = self._seg_checker.shortcut_validator(p.world, p.settings.resolution)
                self._seg_corner = corner_cut_validator(self._seg_checker, p.world,
                                                        p.settings.resolution)

    def _path_shortcut(self, path: np.ndarray) -> tuple[np.ndarray, int]:
        """Greedy checked shortcuts of a path (:meth:`PBRMPlanner._shortcut`) in one call
        of the hybrid checker's whole-segment form (only given to the planner if it has one)."""
        self._checkers()
        return self._seg_short(path)

    def _path_corner_cut(self, path: np.ndarray, passes: int, fraction: float,
                         min_excess: float, full: bool = False) -> tuple[np.ndarray, int]:
        """Corner cutting of a path (:meth:`PBRMPlanner._corner_cut`) in one call of the
        hybrid checker's whole-segment form (only given to the planner if it has one)."""
        self._checkers()
        return self._seg_corner(path, passes, fraction, min_excess, full)

    def _segments_valid(self, a: np.ndarray, b: np.ndarray, first_only: bool,
                        offline: bool = False) -> np.ndarray:
        """(S,) True where the straight segment ``a[k] -> b[k]``, densified at the
        planner's resolution (``offline``: that over ``hybrid_edge_refine``), is free for
        the hybrid checker. With ``first_only`` the segments are checked in order, nearest
        first, and only the first free one is reported (a query end needs one checked
        connection)."""
        p = self.p
        self._checkers()
        res = p.settings.resolution / (p.settings.hybrid_edge_refine if offline else 1)
        if self._seg_checker is not None and len(a):  # one compiled call for all segments
            return (self._seg_valid_offline if offline else self._seg_valid)(a, b, first_only)
        out = np.zeros(len(a), dtype=bool)
        if first_only:
            for k in range(len(a)):
                out[k] = bool(self._valid(densify(np.stack([a[k], b[k]]), res)).all())
                if out[k]:
                    break
            return out
        pts = [densify(np.stack([x, y]), res) for x, y in zip(a, b)]
        if not pts:
            return out
        ok = self._valid(np.vstack(pts))
        ends = np.cumsum([len(q) for q in pts])
        return np.logical_and.reduceat(ok, np.concatenate([[0], ends[:-1]]))

    def _segments_free_all(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """Hybrid roadmap edges, offline: every segment checked, at the finer offline
        resolution (see :meth:`_segments_valid`)."""
        return self._segments_valid(a, b, first_only=False, offline=True)

    def _segments_free(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """Hybrid connection of a query end (paper Sec. 5), nearest centre first."""
        return self._segments_valid(a, b, first_only=True)


def _segment_form(p: Planner):
    """The OMPL baselines' motion validation: the checker's compiled segment form (the
    same states, one call per motion, stopping at the first colliding state) for the
    checkers that have one, else None (every state of a motion in one batch)."""
    cls = _SEGMENT_CHECKERS.get(p.settings.checker)
    if cls is None:
        return None
    return cls(p.system, n_threads=1).segments_validator(p.world, p.settings.resolution)


class _PRMBackend:
    uses_field = False
    uses_checker = True

    def __init__(self, p: Planner) -> None:
        self.p = p
        self.impl = PRMBaseline(
            p.system.lower, p.system.upper, CHECKERS[p.settings.checker](p.system, p.world),
            resolution=p.settings.resolution, k_neighbors=p.settings.k_neighbors,
            segment_valid=_segment_form(p),
        )

    def build(self) -> dict:
        t0 = time.perf_counter()
        self.impl.build(n_vertices=self.p.settings.prm_vertices, seed=self.p.settings.seed)
        return {"build_s": time.perf_counter() - t0, **self.impl.build_info}

    def plan(self, start: np.ndarray, goal: np.ndarray) -> PlanResult:
        return self.impl.plan(start, goal)


class _PRMStarBackend:
    uses_field = False
    uses_checker = True

    def __init__(self, p: Planner) -> None:
        self.p = p
        self.impl = PRMStarBaseline(
            p.system.lower, p.system.upper, CHECKERS[p.settings.checker](p.system, p.world),
            resolution=p.settings.resolution, seed=p.settings.seed,
            segment_valid=_segment_form(p),
        )

    def build(self) -> dict:
        return {"build_s": 0.0}

    def plan(self, start: np.ndarray, goal: np.ndarray) -> PlanResult:
        return self.impl.plan(start, goal, time_limit=self.p.settings.prm_star_time)


#: planner name -> backend factory(Planner)
PLANNERS: dict[str, Callable[[Planner], object]] = {
    "pbrm": lambda p: _PBRMBackend(p, star=False),
    "pbrm_star": lambda p: _PBRMBackend(p, star=True),
    "pbrm_star_shortcut": lambda p: _PBRMBackend(p, star=True, shortcut=True),
    "prm": _PRMBackend,
    "prm_star": _PRMStarBackend,
}


def verify_path(checker: ExactChecker, world: World, path: np.ndarray, resolution: float) -> bool:
    """Exact verdict on a whole path: every state of ``densify(path, resolution)`` is free."""
    path = np.asarray(path, dtype=float)
    if len(path) == 0:
        return False
    return not bool(checker.in_collision(densify(path, resolution), world).any())


class Planner:
    """One planner (a key of :data:`PLANNERS`) for one system and world.

    Args:
        name: a key of :data:`PLANNERS` (``"pbrm"``, ``"pbrm_star"``, ``"pbrm_star_shortcut"``,
            ``"prm"``, ``"prm_star"``).
        system: the robot system.
        world: a world of that system.
        field: distance field of PBRM/PBRM* (default: a new ClearanceField); ignored by
            the OMPL planners. For a system with a proxy (:attr:`System.proxy
            <nscdf.systems.System.proxy>`, arm6's ``ws``), a field of the proxy's dimension
            (the default: the proxy's ClearanceField) plans through the proxy
            (:class:`~nscdf.plan.wrist.WristHybridPlanner`: the proxy's roadmap, the other
            joints lifted onto its path; :attr:`proxy` names the proxy), a field of the
            system's own dimension plans in all its joints.
        roadmap: a prebuilt PBRM roadmap (e.g. :meth:`Roadmap.load`) to use instead of
            building one; it must belong to this field and world (the proxy's, when planning
            through a proxy).
        settings: :class:`PlannerSettings`; keyword arguments override its fields.
        build: build the offline part now (default); else call :meth:`build` later.

    Attributes:
        label: name, plus ``"_<checker>"`` for the OMPL baselines (e.g. ``prm_star_fcl``).
        build_info: offline statistics, ``build_s`` = offline time in seconds.
        exact: the python-fcl checker used for inputs and path verification.
        last_verify_ms: duration of the last exact path re-check.
        proxy: the proxy system's id when PBRM/PBRM* plan through it, else None.
    """

    def __init__(
        self,
        name: str,
        system: System,
        world: World,
        field: DistanceField | None = None,
        roadmap: Roadmap | None = None,
        settings: PlannerSettings | None = None,
        build: bool = True,
        **overrides,
    ) -> None:
        if name not in PLANNERS:
            raise ValueError(f"unknown planner {name!r}; valid: {', '.join(PLANNERS)}")
        system.check_world(world)
        # the caller's settings object is not modified; the copy is validated, and the
        # settings left to the system get its values
        settings = PlannerSettings.with_options(
            overrides, **vars(settings or PlannerSettings())).for_system(system.id)
        self.name, self.system, self.world, self.settings = name, system, world, settings
        self.exact = ExactChecker(system)
        self.roadmap = roadmap
        self._backend = None
        self.field = None
        self.proxy: str | None = None  # the system whose field and roadmap PBRM plans in
        if name.startswith("pbrm"):
            proxy = get_system(system.proxy) if system.proxy is not None else None
            if field is None:
                from nscdf.plan.clearance_field import ClearanceField

                field = (ClearanceField(proxy, proxy_world(system, world)) if proxy is not None
                         else ClearanceField(system, world))
            if proxy is not None and int(field.dim) == proxy.dof:
                self.proxy = proxy.id  # hybrid planning through the proxy (nscdf.plan.wrist)
            elif int(field.dim) != system.dof:
                raise ValueError(f"field dimension {field.dim} != system {system.id} dof {system.dof}"
                                 + (f" or its proxy {proxy.id}'s {proxy.dof}" if proxy else ""))
            self.field = field
        self.label = name if name.startswith("pbrm") else f"{name}_{settings.checker}"
        self.build_info: dict = {}
        self.last_verify_ms = 0.0
        if build:
            self.build()

    @property
    def field_name(self) -> str | None:
        """Name of the distance field (``"clearance"``, ``"learned"``, ...) or None."""
        if self.field is None:
            return None
        return getattr(self.field, "name", type(self.field).__name__)

    def build(self) -> dict:
        """Build the offline part (PBRM roadmap / PRM roadmap); returns :attr:`build_info`.

        Raises:
            FreeSpaceError: the world leaves (almost) no collision-free configuration to
                build on: none of :data:`FREE_PROBE` uniform samples is free (decided in
                milliseconds, before any roadmap work), or the roadmap could not be filled.
        """
        if self.roadmap is None:
            probe = self.system.sample_uniform(FREE_PROBE, np.random.default_rng(self.settings.seed))
            if self.system.compiled_checker.in_collision(probe, self.world).all():
                raise FreeSpaceError(
                    f"none of {FREE_PROBE} uniformly sampled configurations of {self.system.id} is "
                    f"collision-free in this world (obstacles or self-collision): no roadmap to build")
        self._backend = WristBackend(self) if self.proxy else PLANNERS[self.name](self)
        self.build_info = self._backend.build()
        return self.build_info

    def save_roadmap(self, path: str | Path) -> None:
        """Save the PBRM roadmap (``.npz``); ValueError for the OMPL planners."""
        if self.roadmap is None:
            raise ValueError(f"planner {self.name} has no PBRM roadmap to save")
        self.roadmap.save(path)

    def check_query(self, start, goal) -> tuple[np.ndarray, np.ndarray]:
        """Validate a query before any offline work: ``(start, goal)`` as float arrays.

        Raises:
            ValueError: a malformed start or goal (shape, non-finite, outside the limits) or
                one in collision for the exact checker, named.
        """
        return self._check_input(start, "start"), self._check_input(goal, "goal")

    def _check_input(self, q, what: str) -> np.ndarray:
        arr = np.asarray(q, dtype=float)
        if arr.shape != (self.system.dof,):
            raise ValueError(
                f"{what} must have shape ({self.system.dof},) for joints "
                f"{self.system.joint_names}, got {np.shape(q)}"
            )
        arr = self.system.check_q(arr, what)[0]  # non-finite / outside limits, named
        if self.exact.in_collision(arr[None], self.world)[0]:
            raise ValueError(f"{what} in collision (exact checker): {arr.tolist()}")
        return arr

    def plan(self, start, goal) -> PlanResult:
        """Answer one query; the result carries the exact checker's verdict on the path.

        Raises:
            RuntimeError: offline part not built.
            ValueError: malformed start/goal (shape, non-finite, outside limits) or start /
                goal in collision for the exact checker.
        """
        if self._backend is None:
            raise RuntimeError("call build() before plan()")
        start, goal = self.check_query(start, goal)
        t0 = time.perf_counter()
        try:
            res = self._backend.plan(start, goal)
        except ValueError as exc:  # inputs are valid and free: the planner cannot use them
            res = failure(
                self.name, self.system.dof, (time.perf_counter() - t0) * 1e3,
                f"free for the exact checker but not usable by {self.name}: {exc}",
            )
        res.planner = self.name
        t1 = time.perf_counter()
        res.fcl_collision_free = (
            verify_path(self.exact, self.world, res.path, self.settings.resolution)
            if res.success
            else None
        )
        self.last_verify_ms = (time.perf_counter() - t1) * 1e3
        if res.success and not res.fcl_collision_free and self.name.startswith("pbrm"):
            res = self._repair(start, goal, res)
        return res

    def _repair(self, start: np.ndarray, goal: np.ndarray, res: PlanResult) -> PlanResult:
        """Lazy repair of a PBRM/PBRM* answer the exact checker rejected: the balls and
        ball chains containing the colliding states are removed from the planner's roadmap
        (:meth:`PBRMPlanner.invalidate`) and the query is answered again, at most
        ``settings.max_repairs`` times. A collision outside the roadmap (in a query end's ball
        or traced link) is answered again with both ends linked by checked segments
        (``PBRMPlanner.plan(checked_ends=True)``), with the hybrid checker only. The time
        of the rejected attempts, of their exact checks and of the repairs is added to the
        result (phase ``repair``)."""
        spent = res.time_ms + self.last_verify_ms
        impl = self._backend.impl
        checked_ends = False
        for _ in range(self.settings.max_repairs):
            t_fix = time.perf_counter()
            pts = densify(res.path, self.settings.resolution)
            bad = pts[self.exact.in_collision(pts, self.world)]
            if impl.invalidate(bad) == 0:
                # the collision is outside the roadmap (an end's ball or traced link): once,
                # answer again with both ends linked by conventionally checked segments
                if checked_ends or impl.segment_checker is None:
                    break
                checked_ends = True
            t0 = time.perf_counter()
            spent += (t0 - t_fix) * 1e3  # locating the collision and repairing count too
            try:
                new = impl.plan(start, goal, checked_ends=checked_ends)
            except ValueError as exc:
                new = failure(self.name, self.system.dof, (time.perf_counter() - t0) * 1e3,
                              f"not usable by {self.name} after roadmap repair: {exc}")
            new.planner = self.name
            t1 = time.perf_counter()
            new.fcl_collision_free = (
                verify_path(self.exact, self.world, new.path, self.settings.resolution)
                if new.success else None
            )
            self.last_verify_ms = (time.perf_counter() - t1) * 1e3
            new.phases_ms = {**new.phases_ms, "repair": spent}
            new.time_ms += spent
            res = new
            if not res.success or res.fcl_collision_free:
                break
            spent = res.time_ms + self.last_verify_ms
        return res


def make_planner(
    name: str,
    system: System,
    world: World,
    field: DistanceField | None = None,
    roadmap: Roadmap | None = None,
    build: bool = True,
    **settings,
) -> Planner:
    """A :class:`Planner`, its offline part built unless ``build=False``; ``settings`` are
    :class:`PlannerSettings` fields (``n_balls``, ``prm_vertices``, ``k_neighbors``,
    ``prm_star_time``, ``resolution``, ``checker``, ``seed``, ``roadmap_kwargs``)."""
    return Planner(name, system, world, field=field, roadmap=roadmap, build=build, **settings)
