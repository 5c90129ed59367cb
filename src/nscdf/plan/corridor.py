"""Shortest path inside a ball corridor (paper Appendix E, eq. ``eq:cvx``).

Given overlapping balls ``B_1, ..., B_n`` with the start in ``B_1`` and the goal in ``B_n``,
solve

    min_{x_1..x_{n+1}}  sum_i |x_{i+1} - x_i|
    s.t.  x_1 = start,  x_{n+1} = goal,
          x_i in B_{i-1} ∩ B_i  (i = 2..n),  lower <= x_i <= upper.

Every segment ``x_i -> x_{i+1}`` then lies in the convex ball ``B_i``, so the path is free.
Two backends solve the same second-order cone program:

* ``"clarabel"`` (default, faster): the conic form ``min c^T z  s.t.  b - A z in K`` is
  built directly; ``A`` and the cones depend only on the corridor length and dimension, so
  one solver per ``(n, D)`` is kept and per query only ``b`` is updated.
* ``"cvxpy"``: a vectorised DPP problem with Parameters for centres, radii, start, goal
  and limits, cached per ``(n, D)`` so that a query only re-solves.

Before either, the straight segment from start to goal is tested against the lenses
(:func:`straight_through_lenses`): when it passes through all of them in order it is the
optimum (its length is the program's lower bound) and no program is solved. Corridor runs
between checked path pieces are often like that: 41 of 51 runs in 40 sc4 and wd paper
queries, each a 0.2-0.7 ms Clarabel solve before.

Otherwise the solver first pulls the string (``pull=True``, the default of the Clarabel
backend): Gauss-Seidel sweeps move each lens point to the best place between its
neighbours (:func:`~nscdf.plan._kernels.pull_corridor`), and the program's Lagrange dual,
evaluated at the path's own segment directions, bounds the optimum from below in closed
form (the minimum of a linear function over a lens of two balls,
:func:`~nscdf.plan._kernels.corridor_bound`). When the path's length is within
``pull_tol`` (relative, default 1e-6) of that bound it is returned, certified (status
``"certified"``, ``CorridorSolution.bound``); no conic program is solved. On 129 corridors
recorded from sc4, mr and wd queries 121 were certified, in 10-80 sweeps, lengths within
5e-9 of cvxpy's optimum; the median corridor took 0.05 ms instead of 0.4-0.7 ms.

Corridors it does not certify (a joint limit active, a slow pull) go to the conic
program: the Clarabel backend first solves a reduced program (``reduce=True``): the same
program over only the lenses where a guessed shortest path bends (a few sweeps of string
pulling, :func:`~nscdf.plan._kernels.bend_lenses`). Dropping points never lengthens a
path, so its optimum is a lower bound; where every straight piece between consecutive kept
points passes through the dropped lenses in order (the test of the straight segment, piece
by piece), points on the pieces complete a feasible solution of the full program of that
length, which is then the full program's optimum. Missed lenses are added and the program
re-solved (at most ``max_rounds``, then the full program). On 28 mr corridors of 4-28
balls the programs kept 6 of 11.7 lenses on average (1.2 solves per corridor), 0.90 ->
0.70 ms median per corridor.

The solution is post-checked: intermediate points outside a ball are projected back into
the lens ``B_{i-1} ∩ B_i``; if that fails, ``ok`` is False and callers must fall back.

Example:
    >>> import numpy as np
    >>> cs = CorridorSolver()
    >>> sol = cs.solve(np.array([0.0, 0.0]), np.array([2.0, 0.0]),
    ...                np.array([[0.0, 0.0], [1.0, 0.5], [2.0, 0.0]]), np.array([0.8, 0.8, 0.8]))
    >>> bool(sol.ok), round(sol.length, 6)
    (True, 2.0)
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass

import numpy as np
from scipy import sparse

from nscdf.plan._kernels import (
    bend_lenses,
    fill_lens_pieces,
    lens_inside,
    lens_pair_inside,
    pull_corridor,
    straight_lens_points,
    straight_or_pulled,
)

__all__ = ["CorridorSolution", "CorridorSolver", "project_into_lens", "straight_through_lenses"]

logger = logging.getLogger(__name__)

BACKENDS = ("clarabel", "cvxpy")
# a lens where the guessed path saves more than this times the two radii by cutting the
# corner is kept in the reduced program (a wrong guess costs a round, never optimality)
_BEND_TOL = 1e-4


@dataclass
class CorridorSolution:
    """Result of one corridor program.

    Attributes:
        points: (n + 1, D) waypoints, start first, goal last (verified when ``ok``).
        length: path length of ``points``.
        ok: whether the solver succeeded and every post-check passed.
        status: solver status or the reason for ``ok == False``.
        backend: ``"clarabel"`` or ``"cvxpy"``.
        solve_ms: wall-clock time of build/update plus solve, in milliseconds.
        n_projected: intermediate points that had to be projected back into their lens.
        n_lenses: lenses (points) in the conic program solved last: fewer than ``n - 1``
            when the reduced program decided it, 0 without a program (straight, trivial,
            certified).
        bound: a lower bound of the program's optimum: ``length`` for straight and
            trivial corridors, the dual bound for certified ones (``length - bound`` is
            the certified optimality gap), NaN after a conic program (its solver's own
            tolerances apply).
    """

    points: np.ndarray
    length: float
    ok: bool
    status: str
    backend: str
    solve_ms: float
    n_projected: int = 0
    n_lenses: int = 0
    bound: float = math.nan


def _lens_point(ca: np.ndarray, ra: np.ndarray, cb: np.ndarray, rb: np.ndarray) -> np.ndarray:
    """(K, D) midpoint of the chord of ``B(ca, ra) ∩ B(cb, rb)`` along the centre line."""
    delta = cb - ca
    d = np.linalg.norm(delta, axis=1)
    u = delta / np.where(d > 0, d, 1.0)[:, None]
    s_lo = np.maximum(d - rb, -ra)
    s_hi = np.minimum(ra, d + rb)
    return ca + 0.5 * (s_lo + s_hi)[:, None] * u


def _max_step_in_ball(w: np.ndarray, v: np.ndarray, r: np.ndarray) -> np.ndarray:
    """Largest ``lam >= 0`` with ``|w + lam v| <= r`` for ``|w| < r`` (rowwise, (K,))."""
    vv = np.einsum("kd,kd->k", v, v)
    wv = np.einsum("kd,kd->k", w, v)
    ww = np.einsum("kd,kd->k", w, w)
    disc = np.sqrt(np.maximum(wv * wv - vv * (ww - r * r), 0.0))
    return np.where(vv > 0, (-wv + disc) / np.where(vv > 0, vv, 1.0), np.inf)


def project_into_lens(
    x: np.ndarray, ca: np.ndarray, ra: np.ndarray, cb: np.ndarray, rb: np.ndarray, shrink: float
) -> np.ndarray:
    """Move points into ``B(ca, ra - shrink) ∩ B(cb, rb - shrink)`` along a chord.

    Each point is pulled towards the lens midpoint on the centre line until it lies in both
    (shrunken) balls; points already inside are unchanged.

    Args:
        x: (K, D) points; ca, cb: (K, D) centres; ra, rb: (K,) radii.
        shrink: radius reduction kept as a safety slack.

    Returns:
        (K, D) projected points (only meaningful where the lens is non-empty).
    """
    ra_s, rb_s = ra - shrink, rb - shrink
    p = _lens_point(ca, ra_s, cb, rb_s)
    v = x - p
    lam = np.minimum(_max_step_in_ball(p - ca, v, ra_s), _max_step_in_ball(p - cb, v, rb_s))
    lam = np.clip(lam, 0.0, 1.0)
    return p + lam[:, None] * v


def straight_through_lenses(
    start: np.ndarray,
    goal: np.ndarray,
    centres: np.ndarray,
    radii: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
    shrink: float = 1e-7,
    tol: float = 1e-12,
) -> np.ndarray | None:
    """Intermediate points of the straight segment ``start -> goal`` if it passes through
    every lens ``B_{i-1} ∩ B_i`` (radii reduced by ``shrink``) in order, else None.

    The segment ``s + t (g - s)`` meets each ball in a parameter interval, so lens i holds
    the interval ``[lo_i, hi_i]``; points at non-decreasing ``t_i`` exist iff the running
    maximum of ``lo`` stays below ``hi``. Then each piece ``x_i -> x_{i+1}`` lies in the
    convex ball ``B_i`` and the path has length ``|g - s|``, the lower bound of the corridor
    program: it is the program's optimum, no solver needed. The points are checked like a
    solver's (true radii plus ``tol``, inside ``[lower, upper]``).

    Returns:
        (n - 1, D) points ``x_2..x_n`` (the program's variables), or None.
    """
    out = np.empty((len(radii) - 1, len(start)))
    f = np.ascontiguousarray
    ok = straight_lens_points(f(start, dtype=float), f(goal, dtype=float), f(centres, dtype=float),
                              f(radii, dtype=float), float(shrink), f(lower, dtype=float),
                              f(upper, dtype=float), float(tol), out)
    return out if ok else None


class _ClarabelCorridor:
    """Conic corridor program for a fixed ``(n, D)``: ``A``, cones and solver built once.
    Without ``box`` the joint-limit rows are left out (for corridors whose balls all lie
    inside the limits, where they cannot be active)."""

    def __init__(self, n: int, dim: int, box: bool = True) -> None:
        import clarabel

        self.n, self.dim, self.box = n, dim, box
        nx = (n - 1) * dim
        nz = nx + n
        self.nx = nx
        rows, cols, vals = [], [], []
        if box:  # s = x - lo >= 0 (A = -I) and s = hi - x >= 0 (A = +I)
            idx = np.arange(nx)
            rows += [idx, nx + idx]
            cols += [idx, idx]
            vals += [-np.ones(nx), np.ones(nx)]
        # segment cones (t_j, x_{j+1} - x_j), j = 0..n-1; point k in 1..n-1 is variable k-1
        self.off_seg = 2 * nx if box else 0
        d_idx = np.arange(dim)
        for j in range(n):
            r0 = self.off_seg + j * (dim + 1)
            rows.append(np.array([r0]))
            cols.append(np.array([nx + j]))
            vals.append(np.array([-1.0]))
            if j + 1 <= n - 1:  # x_{j+1} variable: s = +x_{j+1} -> A = -1
                rows.append(r0 + 1 + d_idx)
                cols.append(j * dim + d_idx)
                vals.append(-np.ones(dim))
            if j >= 1:  # x_j variable: s = -x_j -> A = +1
                rows.append(r0 + 1 + d_idx)
                cols.append((j - 1) * dim + d_idx)
                vals.append(np.ones(dim))
        # ball cones (r, x_i - c) for intermediate i in both B_{i-1} and B_i
        self.off_ball = self.off_seg + n * (dim + 1)
        for k, i in enumerate(np.repeat(np.arange(n - 1), 2)):
            r0 = self.off_ball + k * (dim + 1)
            rows.append(r0 + 1 + d_idx)
            cols.append(i * dim + d_idx)
            vals.append(-np.ones(dim))
        n_rows = self.off_ball + 2 * (n - 1) * (dim + 1)
        self.n_rows = n_rows
        self.A = sparse.csc_matrix(
            (np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
            shape=(n_rows, nz),
        )
        self.P = sparse.csc_matrix((nz, nz))
        self.q = np.concatenate([np.zeros(nx), np.ones(n)])
        self.cones = [clarabel.NonnegativeConeT(2 * nx)] * box + [
            clarabel.SecondOrderConeT(dim + 1) for _ in range(n + 2 * (n - 1))
        ]
        settings = clarabel.DefaultSettings()
        settings.verbose = False
        settings.presolve_enable = False  # required for data updates
        # 1e-7 (default 1e-8): fewer interior-point iterations; points the looser
        # feasibility leaves outside a ball are projected into their lens by the post-check.
        # Lengths within 2e-6 of cvxpy's (1e-8) on 28 mr corridors, reduced programs
        # included; at 1e-6 the reduced programs were up to 2.3e-5 longer, at no measurable
        # time saved (paired, same corridors)
        settings.tol_gap_abs = settings.tol_gap_rel = settings.tol_feas = 1e-7
        # iterative refinement of each KKT solve to 1e-8 (default 1e-12 / 1e-13) is ample
        # for the interior-point tolerance: 13-17 % less per solve, same iterations and the
        # same length to 7 digits (measured at a 1e-6 tolerance on 11- and 27-ball
        # corridors in 3 and 4 D)
        settings.iterative_refinement_reltol = settings.iterative_refinement_abstol = 1e-8
        self.settings = settings
        self.solver = None
        self._clarabel = clarabel

    def rhs(self, start, goal, centres, radii, lower, upper) -> np.ndarray:
        """Assemble ``b`` (vectorised) for one query: lens k is ``B_k ∩ B_{k+1}``."""
        return self.rhs_lenses(start, goal, centres[:-1], radii[:-1], centres[1:], radii[1:],
                               lower, upper)

    def rhs_lenses(self, start, goal, ca, ra, cb, rb, lower, upper) -> np.ndarray:
        """``b`` for ``n - 1`` points, point k in ``B(ca_k, ra_k) ∩ B(cb_k, rb_k)`` (any
        lenses, not necessarily of consecutive balls: the reduced programs of
        :meth:`CorridorSolver.solve`)."""
        n, dim, nx = self.n, self.dim, self.nx
        b = np.zeros(self.n_rows)
        if self.box:
            b[:nx] = -np.tile(lower, n - 1)
            b[nx : 2 * nx] = np.tile(upper, n - 1)
        b[self.off_seg + 1 : self.off_seg + 1 + dim] = -start
        last = self.off_seg + (n - 1) * (dim + 1)
        b[last + 1 : last + 1 + dim] += goal
        blk = b[self.off_ball :].reshape(n - 1, 2, dim + 1)  # a view: (point, ball, cone row)
        blk[:, 0, 0], blk[:, 0, 1:] = ra, -ca
        blk[:, 1, 0], blk[:, 1, 1:] = rb, -cb
        return b

    def solve(self, b: np.ndarray) -> tuple[np.ndarray | None, str]:
        if self.solver is None:
            self.solver = self._clarabel.DefaultSolver(
                self.P, self.q, self.A, b, self.cones, self.settings
            )
        else:
            self.solver.update(b=b)
        sol = self.solver.solve()
        status = str(sol.status)
        if not status.endswith("Solved"):  # Solved / AlmostSolved
            return None, status
        return np.asarray(sol.x)[: self.nx].reshape(self.n - 1, self.dim), status


class _CvxpyCorridor:
    """Vectorised DPP corridor program for a fixed ``(n, D)``."""

    def __init__(self, n: int, dim: int) -> None:
        import cvxpy as cp

        self.cp = cp
        self.X = cp.Variable((n - 1, dim))
        self.C = cp.Parameter((n, dim))
        self.R = cp.Parameter(n)
        self.s = cp.Parameter(dim)
        self.g = cp.Parameter(dim)
        self.lo = cp.Parameter(dim)
        self.hi = cp.Parameter(dim)
        pts = cp.vstack(
            [
                cp.reshape(self.s, (1, dim), order="C"),
                self.X,
                cp.reshape(self.g, (1, dim), order="C"),
            ]
        )
        objective = cp.Minimize(cp.sum(cp.norm(pts[1:] - pts[:-1], axis=1)))
        constraints = [
            cp.norm(self.X - self.C[:-1], axis=1) <= self.R[:-1],
            cp.norm(self.X - self.C[1:], axis=1) <= self.R[1:],
            self.X >= self.lo,
            self.X <= self.hi,
        ]
        self.problem = cp.Problem(objective, constraints)
        if not self.problem.is_dpp():  # guards the cached re-solve path
            raise RuntimeError("corridor program is not DPP")

    def solve(self, start, goal, centres, radii, lower, upper) -> tuple[np.ndarray | None, str]:
        cp = self.cp
        self.C.value, self.R.value = centres, radii
        self.s.value, self.g.value = start, goal
        self.lo.value, self.hi.value = lower, upper
        try:
            self.problem.solve(solver=cp.CLARABEL, canon_backend=cp.SCIPY_CANON_BACKEND)
        except cp.error.SolverError as exc:  # numerical failure: report, never raise
            return None, f"solver error: {exc}"
        status = str(self.problem.status)
        if status not in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE) or self.X.value is None:
            return None, status
        return np.asarray(self.X.value, dtype=float), status


_SHARED_PROGRAMS: dict[str, dict[tuple[int, int, bool], object]] = {}
_WARM: set[tuple[int, int]] = set()  # (dimension, max_balls) of the warm-ups done


class CorridorSolver:
    """Solve the Appendix E corridor program, caching one problem per corridor length.

    Args:
        backend: ``"clarabel"`` (direct conic form, default) or ``"cvxpy"`` (DPP).
        shrink: radii are reduced by this amount inside the program, so that solver
            tolerance cannot push points outside the true balls.
        tol: slack allowed in the final containment check (floating point only).
        straight: first test whether the straight segment passes through every lens in
            order (:func:`straight_through_lenses`); if so it is the optimum and no program
            is solved (status ``"straight"``).
        reduce: (Clarabel) solve the program over the lenses where the path bends first
            and certify it (module docstring); False: always the full program.
        bend_sweeps: string-pulling sweeps of the guess of those lenses; 0: no guess (the
            rounds add every lens the pieces miss).
        max_rounds: reduced programs per corridor before the full program is solved.
        pull: certified string pulling before any conic program (module docstring);
            default True for ``"clarabel"`` and False for ``"cvxpy"`` (the reference).
        pull_tol: relative optimality gap the pulled path must be certified within.
        pull_sweeps: sweeps before the pull gives up.
        pull_check: sweeps between two evaluations of the dual bound (each costs about a
            sweep; a corridor stops at the first evaluation that certifies it).
        pull_relax: over-relaxation of the sweeps' moves, in [1, 2) (1: plain Gauss-Seidel;
            :func:`~nscdf.plan._kernels._pull_sweeps`). The defaults (4, 1.25) against (10,
            1.0): PBRM*'s optimize phase 1.4-1.5x faster in total on wd paper queries (fewer
            corridors left to the conic program), 1.02-1.1x on sc3 and sc4, paths the same
            to 3e-7 (paired, docs/design.md).
    """

    def __init__(self, backend: str = "clarabel", shrink: float = 1e-7, tol: float = 1e-12,
                 straight: bool = True, reduce: bool = True, bend_sweeps: int = 20,
                 max_rounds: int = 8, pull: bool | None = None, pull_tol: float = 1e-6,
                 pull_sweeps: int = 80, pull_check: int = 4, pull_relax: float = 1.25) -> None:
        if backend not in BACKENDS:
            raise ValueError(f"unknown corridor backend {backend!r}; choose one of {BACKENDS}")
        if bend_sweeps < 0 or max_rounds < 1:
            raise ValueError(f"bend_sweeps must be >= 0 and max_rounds >= 1, got {bend_sweeps}, "
                             f"{max_rounds}")
        if not (0.0 < pull_tol < 1.0) or pull_sweeps < 1:
            raise ValueError(f"pull_tol must be in (0, 1) and pull_sweeps >= 1, got {pull_tol}, "
                             f"{pull_sweeps}")
        if isinstance(pull_check, bool) or not (isinstance(pull_check, (int, np.integer))
                                                  and pull_check >= 1):
            raise ValueError(f"pull_check must be a positive integer, got {pull_check!r}")
        if not (1.0 <= pull_relax < 2.0):
            raise ValueError(f"pull_relax must be in [1, 2), got {pull_relax}")
        self.pull_check = int(pull_check)
        self.pull_relax = float(pull_relax)
        self.pull = backend == "clarabel" if pull is None else bool(pull)
        self.pull_tol = float(pull_tol)
        self.pull_sweeps = int(pull_sweeps)
        self.backend = backend
        self.straight = bool(straight)
        self.reduce = bool(reduce)
        self.bend_sweeps = int(bend_sweeps)
        self.max_rounds = int(max_rounds)
        self.shrink = float(shrink)
        self.tol = float(tol)
        # programs depend only on (corridor length, D, backend): shared by every solver in
        # the process, so a new planner (new world) starts with warm programs
        self._cache = _SHARED_PROGRAMS.setdefault(backend, {})

    def _program(self, n: int, dim: int, box: bool = True):
        key = (n, dim, box)
        prog = self._cache.get(key)
        if prog is None:
            prog = (
                _ClarabelCorridor(n, dim, box) if self.backend == "clarabel"
                else _CvxpyCorridor(n, dim)
            )
            self._cache[key] = prog
        return prog

    def warm_up(self, dim: int, max_balls: int = 32) -> None:
        """Build (and solve once) the Clarabel programs of every corridor length up to
        ``max_balls``, with and without limit rows, so that a first query of a length pays
        no set-up (0.4-2 ms each); once per process and dimension, shared by all solvers.
        Nothing for the cvxpy backend (its compilation is slower than the queries it
        would save)."""
        if self.backend != "clarabel" or (dim, max_balls) in _WARM:
            return
        _WARM.add((dim, max_balls))
        e = np.zeros(dim)
        e[0] = 1.0
        straight, reduce, pull = self.straight, self.reduce, self.pull
        try:  # these corridors are straight: solve their full programs
            self.straight = self.reduce = self.pull = False
            for n in range(2, max_balls + 1):
                c = np.arange(n)[:, None] * e  # balls of radius 1 on a line, 1 apart
                for lo in (-np.full(dim, 1e3), np.full(dim, -0.5)):  # without / with limit rows
                    self.solve(c[0], c[-1], c, np.ones(n), lo, np.full(dim, 1e3))
            if dim >= 2:  # an L-shaped corridor: the reduced program's kernels, the pull's.
                # Seven balls, so that the reduced program keeps the corner's lens and fills
                # the straight ones (a three-ball L keeps both lenses and never reaches the
                # filling and containment kernels, whose cache load then cost the first
                # query that needed them 5-12 ms, measured)
                e = np.eye(dim)[:2]
                c = np.array([i * e[0] for i in range(4)] + [3 * e[0] + j * e[1] for j in (1, 2, 3)])
                for self.reduce, self.pull, self.straight in ((reduce, False, False),
                                                              (False, pull, True)):
                    if self.reduce or self.pull:  # (the second: the fused closed forms)
                        self.solve(c[0], c[-1], c, np.full(len(c), 0.6))
        finally:
            self.straight, self.reduce, self.pull = straight, reduce, pull

    def solve(
        self,
        start: np.ndarray,
        goal: np.ndarray,
        centres: np.ndarray,
        radii: np.ndarray,
        lower: np.ndarray | None = None,
        upper: np.ndarray | None = None,
    ) -> CorridorSolution:
        """Shortest path through the corridor (paper eq. ``eq:cvx``).

        Args:
            start: (D,) start, inside ``B_1``.
            goal: (D,) goal, inside ``B_n``.
            centres: (n, D) ball centres, consecutive balls overlapping.
            radii: (n,) ball radii.
            lower: (D,) joint lower limits (default: a box around all balls).
            upper: (D,) joint upper limits.

        Returns:
            The verified solution, or ``ok == False`` with the reason in ``status``.
        """
        t0 = time.perf_counter()
        start = np.ascontiguousarray(start, dtype=float)
        goal = np.ascontiguousarray(goal, dtype=float)
        centres = np.ascontiguousarray(np.atleast_2d(np.asarray(centres, dtype=float)))
        radii = np.ascontiguousarray(np.asarray(radii, dtype=float).reshape(-1))
        n, dim = centres.shape
        if lower is None:
            lower = (centres - radii[:, None]).min(axis=0) - 1.0
        if upper is None:
            upper = (centres + radii[:, None]).max(axis=0) + 1.0
        lower = np.ascontiguousarray(lower, dtype=float)
        upper = np.ascontiguousarray(upper, dtype=float)
        if n == 1:
            pts = np.stack([start, goal])
            return CorridorSolution(
                pts,
                float(np.linalg.norm(goal - start)),
                True,
                "trivial",
                self.backend,
                (time.perf_counter() - t0) * 1e3,
            )
        r_prog = radii - self.shrink
        if self.straight:  # the closed-form answers first: straight, then the pulled path
            X = np.empty((n - 1, dim))
            code, length, bound = straight_or_pulled(
                start, goal, centres, radii, self.shrink, lower, upper,
                self.tol, self.pull_tol, self.pull_sweeps if self.pull else 0, self.pull_check,
                self.pull_relax, X)
            if code >= 0:
                return CorridorSolution(np.vstack([start, X, goal]), length, True,
                                        ("straight", "certified")[code], self.backend,
                                        (time.perf_counter() - t0) * 1e3, bound=bound)
        elif self.pull:
            sol = self._pulled(start, goal, centres, radii, lower, upper, t0)
            if sol is not None:
                return sol
        # balls inside the limits: every lens point is, so the box rows can go (clarabel)
        box = self.backend != "clarabel" or bool(
            np.any(centres - radii[:, None] < lower) or np.any(centres + radii[:, None] > upper))
        n_lenses = n - 1
        if self.backend == "clarabel" and self.reduce and n > 2:
            X, status, n_lenses = self._solve_reduced(start, goal, centres, radii, lower, upper, box)
        else:
            X = None
        if X is None and n_lenses == n - 1:  # the full program
            prog = self._program(n, dim, box)
            if self.backend == "clarabel":
                X, status = prog.solve(prog.rhs(start, goal, centres, r_prog, lower, upper))
            else:
                X, status = prog.solve(start, goal, centres, r_prog, lower, upper)
        if X is None:
            return self._fail(start, goal, dim, status, t0)
        X, n_proj, ok = self._verify(X, centres, radii, lower, upper)
        if not ok:
            return self._fail(start, goal, dim, "post-check failed: point outside its lens", t0)
        pts = np.vstack([start, X, goal])
        length = float(np.linalg.norm(np.diff(pts, axis=0), axis=1).sum())
        return CorridorSolution(
            pts, length, True, status, self.backend, (time.perf_counter() - t0) * 1e3, n_proj,
            n_lenses,
        )

    def _pulled(self, start, goal, centres, radii, lower, upper, t0) -> CorridorSolution | None:
        """The certified string-pulled path (module docstring), or None (not certified
        within ``pull_sweeps``, a point outside the limits, or the containment check)."""
        X = np.empty((len(radii) - 1, len(start)))
        status, length, bound, _ = pull_corridor(start, goal, centres, radii, self.shrink, lower,
                                                 upper, self.pull_tol, self.pull_check,
                                                 self.pull_sweeps, self.pull_relax, X)
        if status != 1:
            return None
        X, n_proj, ok = self._verify(X, centres, radii, lower, upper)
        if not ok or n_proj:  # the pulled points lie in the shrunken lenses: never expected
            return None
        return CorridorSolution(np.vstack([start, X, goal]), length, True, "certified",
                                self.backend, (time.perf_counter() - t0) * 1e3, bound=bound)

    def _solve_reduced(self, start, goal, centres, radii, lower, upper, box):
        """The program over the lenses where the path bends only (Clarabel).

        A guess of those lenses (:func:`~nscdf.plan._kernels.bend_lenses`) is solved as a
        smaller program (points in the kept lenses only); its optimum is a lower bound of
        the full program's (dropping points never lengthens a path). Where every straight
        piece between consecutive kept points passes through the dropped lenses in order
        (:func:`~nscdf.plan._kernels.fill_lens_pieces`), points on the pieces complete a
        feasible solution of the full program with that length, hence its optimum; else
        the missed lenses are added and the program re-solved, up to ``max_rounds``.

        Returns:
            ``(X (n-1, D) or None, status, lenses in the last program solved)``; the count
            is ``n - 1`` when the caller must solve the full program (rounds exhausted).
        """
        n, dim = centres.shape
        L = n - 1
        kept = np.zeros(L, dtype=np.bool_)
        if self.bend_sweeps:  # else no guess: the rounds add every lens the pieces miss
            bend_lenses(start, goal, centres, radii, self.shrink, self.bend_sweeps, _BEND_TOL, kept)
        X = np.empty((L, dim))
        missed = np.zeros(L, dtype=np.bool_)
        status = "straight"  # no lens kept: the straight segment (then it misses some)
        for _ in range(self.max_rounds):
            idx = np.flatnonzero(kept)
            k = len(idx)
            if k == L:
                return None, status, L
            if k:
                prog = self._program(k + 1, dim, box)
                ia, ib = idx, idx + 1
                Xk, status = prog.solve(prog.rhs_lenses(
                    start, goal, centres[ia], radii[ia] - self.shrink, centres[ib],
                    radii[ib] - self.shrink, lower, upper))
                if Xk is None:  # a relaxation: the full program decides (and reports)
                    return None, status, L
                # the kept points into their lenses first: the pieces are drawn between them
                bad = ~lens_pair_inside(Xk, centres[ia], radii[ia], centres[ib], radii[ib],
                                        lower, upper, self.tol)
                if bad.any():
                    Xk[bad] = np.clip(project_into_lens(
                        Xk[bad], centres[ia][bad], radii[ia][bad], centres[ib][bad],
                        radii[ib][bad], self.shrink), lower, upper)
                X[idx] = Xk
            missed[:] = False
            if fill_lens_pieces(start, goal, centres, radii, self.shrink, kept, X, missed) == 0:
                return X, status, k
            kept |= missed
        return None, status, L

    def _fail(self, start, goal, dim, status, t0) -> CorridorSolution:
        logger.debug("corridor program failed: %s", status)
        return CorridorSolution(
            np.zeros((0, dim)),
            float("inf"),
            False,
            status,
            self.backend,
            (time.perf_counter() - t0) * 1e3,
        )

    def _verify(self, X, centres, radii, lower, upper) -> tuple[np.ndarray, int, bool]:
        """Containment post-check; project violators into their lens, then re-check."""
        ca, cb, ra, rb = centres[:-1], centres[1:], radii[:-1], radii[1:]

        def inside(P):
            return lens_inside(np.ascontiguousarray(P, dtype=float), centres, radii, lower,
                               upper, self.tol)

        good = inside(X)
        n_proj = int((~good).sum())
        if n_proj:
            bad = ~good
            X = X.copy()
            X[bad] = np.clip(
                project_into_lens(X[bad], ca[bad], ra[bad], cb[bad], rb[bad], self.shrink),
                lower,
                upper,
            )
            good = inside(X)
            logger.debug("corridor post-check projected %d points", n_proj)
        return X, n_proj, bool(np.all(good))
