"""Offline stage of the Probabilistic Bubble RoadMap (PBRM, paper Sec. 4.2).

Vertices are collision-free balls (paper eq. ``eq:ball``) whose radius is the effective
radius of :func:`nscdf.plan.tracing.effective_radius` (field minus margin, limited by the
joint-limit box). Construction follows "Vertices distribution" and "Edge creation":

1. sample configurations uniformly in the limits, keep those with positive radius that are
   not covered by an existing ball, until ``n_balls`` balls exist;
2. grow each ball by stepping its centre along the gradient while the radius grows;
3. ball edges between every pair of intersecting balls;
4. polytope edges: around each centre, one approximate separating half-space per field
   component; every not-yet-connected centre inside that polytope whose straight segment
   is proven free by sphere tracing gets an edge;
5. each polytope edge is covered once, offline, by a chain of overlapping free balls
   (:func:`~nscdf.plan.tracing.trace_chains`), stored with the roadmap, so PBRM* queries
   get their corridor across polytope edges without tracing.

Example:
    >>> import numpy as np
    >>> from nscdf.plan.analytic import SphereWorldField
    >>> f = SphereWorldField(np.array([[0.0, 0.0]]), np.array([0.3]))
    >>> rm = build_roadmap(f, -np.ones(2), np.ones(2), n_balls=30, rng=0)
    >>> rm.centres.shape
    (30, 2)
"""

from __future__ import annotations

import json
import logging
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from nscdf.plan.field import DistanceField
from nscdf.plan.tracing import (
    effective_radius,
    effective_radius_and_grad,
    segments_free,
    trace_chains,
)

__all__ = ["EDGE_BALL", "EDGE_HYBRID", "EDGE_POLYTOPE", "Roadmap", "add_hybrid_vertices", "balls_overlap",
           "bridge_components", "build_roadmap", "connect_components", "prm_star_neighbours"]

logger = logging.getLogger(__name__)

EDGE_BALL = 0
"""Edge kind: the two balls intersect (the centre segment is covered by their union)."""
EDGE_POLYTOPE = 1
"""Edge kind: found through the approximate free polytope, segment proven by tracing."""
EDGE_HYBRID = 2
"""Edge kind: segment proven free by a conventional collision checker (hybrid roadmap)."""

OVERLAP_TOL = 1e-6
"""Balls count as intersecting only if ``|c_i - c_j| < r_i + r_j - OVERLAP_TOL``."""


def balls_overlap(
    ca: np.ndarray, ra: np.ndarray, cb: np.ndarray, rb: np.ndarray, tol: float = OVERLAP_TOL
) -> np.ndarray:
    """Elementwise ball intersection test ``|ca - cb| < ra + rb - tol``.

    Args:
        ca: (..., D) centres; cb: (..., D) centres (broadcastable).
        ra: (...,) radii; rb: (...,) radii.
        tol: required overlap depth.

    Returns:
        (...,) bool.
    """
    return np.linalg.norm(ca - cb, axis=-1) < ra + rb - tol


@dataclass
class Roadmap:
    """A PBRM roadmap: balls, undirected edges and how they were built.

    Attributes:
        centres: (m, D) ball centres in planned coordinates.
        radii: (m,) effective ball radii; 0 for hybrid vertices (free configurations proven
            by a conventional checker, see :func:`add_hybrid_vertices`).
        edges: (E, 2) int vertex index pairs, ``i < j``.
        edge_kinds: (E,) int8, :data:`EDGE_BALL` or :data:`EDGE_POLYTOPE`.
        lower: (D,) joint lower limits the roadmap was built for.
        upper: (D,) joint upper limits.
        margin: field margin used for the radii.
        stats: build statistics and timings (seconds), JSON-serialisable.
        chain_ptr: (E + 1,) int64 offsets into ``chain_centres``/``chain_radii``: the balls
            ``chain_ptr[e]:chain_ptr[e + 1]`` cover edge ``e`` from ``edges[e, 0]`` toward
            ``edges[e, 1]`` (the end balls excluded; consecutive balls overlap, the first
            overlaps ball ``edges[e, 0]``, the last ball ``edges[e, 1]``). Empty for ball
            and hybrid edges and where no chain was found. None: no chains stored.
        chain_centres: (N, D) chain ball centres.
        chain_radii: (N,) chain ball radii (field minus margin).
    """

    centres: np.ndarray
    radii: np.ndarray
    edges: np.ndarray
    edge_kinds: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    margin: float = 0.0
    stats: dict = field(default_factory=dict)
    chain_ptr: np.ndarray | None = None
    chain_centres: np.ndarray | None = None
    chain_radii: np.ndarray | None = None

    def __post_init__(self) -> None:
        if self.chain_ptr is None:
            return
        self.chain_ptr = np.asarray(self.chain_ptr, dtype=np.int64).reshape(-1)
        n_e = len(self.edges.reshape(-1, 2))
        if self.chain_ptr.shape != (n_e + 1,) or self.chain_centres is None or self.chain_radii is None:
            raise ValueError(f"chain_ptr must have shape ({n_e + 1},) with chain_centres and "
                             f"chain_radii, got {self.chain_ptr.shape}")
        n = int(self.chain_ptr[-1])
        self.chain_centres = np.asarray(self.chain_centres, dtype=float).reshape(n, self.dim)
        self.chain_radii = np.asarray(self.chain_radii, dtype=float).reshape(n)

    def edge_chain(self, e: int) -> tuple[np.ndarray, np.ndarray] | None:
        """Stored ball chain ``(centres (k, D), radii (k,))`` of edge ``e``, or None."""
        if self.chain_ptr is None:
            return None
        a, b = int(self.chain_ptr[e]), int(self.chain_ptr[e + 1])
        if a == b:
            return None
        return self.chain_centres[a:b], self.chain_radii[a:b]

    def add_edges(self, edges: np.ndarray, kind: int) -> None:
        """Append edges (no chains) of one kind, keeping the chain offsets aligned."""
        edges = np.asarray(edges, dtype=np.int64).reshape(-1, 2)
        self.edges = np.concatenate([self.edges.reshape(-1, 2).astype(np.int64), edges])
        self.edge_kinds = np.concatenate([self.edge_kinds, np.full(len(edges), kind, np.int8)])
        if self.chain_ptr is not None:
            self.chain_ptr = np.concatenate(
                [self.chain_ptr, np.full(len(edges), self.chain_ptr[-1], np.int64)])

    def add_vertices(self, centres: np.ndarray, radii: np.ndarray) -> np.ndarray:
        """Append vertices; returns their indices."""
        centres = np.asarray(centres, dtype=float).reshape(-1, self.dim)
        radii = np.asarray(radii, dtype=float).reshape(len(centres))
        first = len(self.radii)
        self.centres = np.concatenate([self.centres, centres])
        self.radii = np.concatenate([self.radii, radii])
        return np.arange(first, first + len(centres))

    @property
    def n_balls(self) -> int:
        """Number of vertices m."""
        return int(self.centres.shape[0])

    @property
    def dim(self) -> int:
        """Configuration dimension D."""
        return int(self.centres.shape[1])

    def save(self, path: str | Path) -> None:
        """Write the roadmap as an ``.npz`` archive without pickled objects."""
        np.savez(
            path,
            centres=self.centres,
            radii=self.radii,
            edges=self.edges.astype(np.int64),
            edge_kinds=self.edge_kinds.astype(np.int8),
            lower=self.lower,
            upper=self.upper,
            margin=np.array(self.margin, dtype=float),
            stats=np.array(json.dumps(self.stats)),
            **({} if self.chain_ptr is None else {
                "chain_ptr": self.chain_ptr.astype(np.int64),
                "chain_centres": self.chain_centres,
                "chain_radii": self.chain_radii,
            }),
        )

    @classmethod
    def load(cls, path: str | Path) -> Roadmap:
        """Read a roadmap written by :meth:`save` (``allow_pickle=False``)."""
        with np.load(path, allow_pickle=False) as data:
            return cls(
                centres=data["centres"].astype(float),
                radii=data["radii"].astype(float),
                edges=data["edges"].astype(np.int64).reshape(-1, 2),
                edge_kinds=data["edge_kinds"].astype(np.int8),
                lower=data["lower"].astype(float),
                upper=data["upper"].astype(float),
                margin=float(data["margin"]),
                stats=json.loads(str(data["stats"])),
                **({} if "chain_ptr" not in data.files else {
                    "chain_ptr": data["chain_ptr"],
                    "chain_centres": data["chain_centres"].astype(float),
                    "chain_radii": data["chain_radii"].astype(float),
                }),
            )


def _sample_balls(
    field: DistanceField,
    lower: np.ndarray,
    upper: np.ndarray,
    n_balls: int,
    rng: np.random.Generator,
    max_attempts: int,
    batch: int,
    min_radius: float,
) -> tuple[np.ndarray, np.ndarray, dict]:
    """Sequential uniform sampling with coverage rejection (paper "Vertices distribution").

    Candidates are drawn and evaluated in batches (one field call per batch); acceptance
    stays sequential: a candidate is rejected if any ball accepted before it covers it.
    """
    dim = lower.shape[0]
    centres = np.empty((n_balls, dim))
    radii = np.empty(n_balls)
    count = attempts = n_collision = n_covered = 0
    while count < n_balls and attempts < max_attempts:
        size = min(batch, max_attempts - attempts)
        cand = rng.uniform(lower, upper, size=(size, dim))
        r = effective_radius(field, cand, lower, upper)
        # first free candidate index beyond which we stop counting attempts
        ok = r > min_radius
        if count:
            d2 = ((cand[:, None, :] - centres[None, :count, :]) ** 2).sum(axis=2)
            covered_old = (d2 <= radii[None, :count] ** 2).any(axis=1)
        else:
            covered_old = np.zeros(size, dtype=bool)
        start_count = count
        for i in range(size):
            attempts += 1
            if not ok[i]:
                n_collision += 1
                continue
            if covered_old[i]:
                n_covered += 1
                continue
            if count > start_count:  # balls accepted earlier in this batch
                new = centres[start_count:count]
                if np.any(((new - cand[i]) ** 2).sum(axis=1) <= radii[start_count:count] ** 2):
                    n_covered += 1
                    continue
            centres[count], radii[count] = cand[i], r[i]
            count += 1
            if count == n_balls:
                break
    info = {
        "n_attempts": attempts,
        "n_rejected_collision": n_collision,
        "n_rejected_covered": n_covered,
        "saturated": count < n_balls,
    }
    if count < n_balls:
        logger.warning(
            "PBRM sampling saturated: %d of %d balls after %d attempts "
            "(%d in collision, %d already covered)",
            count,
            n_balls,
            attempts,
            n_collision,
            n_covered,
        )
    return centres[:count], radii[:count], info


def _grow_balls(
    field: DistanceField,
    lower: np.ndarray,
    upper: np.ndarray,
    centres: np.ndarray,
    radii: np.ndarray,
    grow_steps: int,
    step_fraction: float,
) -> tuple[np.ndarray, np.ndarray, int]:
    """Grow balls by gradient ascent on the effective radius, keeping the best centre.

    Each ball starts with step ``step_fraction * r``; an improving step is accepted, a
    non-improving one halves that ball's step. One batched field call per iteration.
    """
    c = centres.copy()
    if grow_steps <= 0 or len(c) == 0:
        return c, radii.copy(), 0
    r, g = effective_radius_and_grad(field, c, lower, upper)
    n_evals = len(c)
    step = step_fraction * r
    min_step = 1e-6
    for _ in range(grow_steps):
        act = np.flatnonzero(step > min_step)
        if act.size == 0:
            break
        gn = np.linalg.norm(g[act], axis=1)
        flat = gn <= 1e-12
        step[act[flat]] = 0.0
        act, gn = act[~flat], gn[~flat]
        if act.size == 0:
            break
        prop = c[act] + step[act, None] * g[act] / gn[:, None]
        rp, gp = effective_radius_and_grad(field, prop, lower, upper)
        n_evals += act.size
        better = rp > r[act]
        idx = act[better]
        c[idx], r[idx], g[idx] = prop[better], rp[better], gp[better]
        step[act[~better]] *= 0.5
    return c, r, n_evals


def _polytope_candidates(
    field: DistanceField, centres: np.ndarray, margin: float, chunk: int = 64
) -> np.ndarray:
    """Pairs (i, j), i < j, with one centre inside the other's approximate free polytope.

    Around ``c_i``, component k with value ``d_k`` and normalised gradient ``n_k`` (pointing
    away from obstacle k) gives the separating half-space ``-n_k . (q - c_i) <= d_k - margin``
    (paper "Edge creation"); the polytope is their intersection.

    Returns:
        (P, 2) int64 unique undirected pairs.
    """
    m = centres.shape[0]
    vals, grads = field.components(centres)
    vals = np.asarray(vals, dtype=float)
    grads = np.asarray(grads, dtype=float)
    norms = np.linalg.norm(grads, axis=2, keepdims=True)
    normals = grads / np.where(norms > 1e-12, norms, 1.0)
    offsets = vals - margin  # (m, M)
    base = np.einsum("ikd,id->ik", normals, centres)  # n_k . c_i
    pairs = []
    for s in range(0, m, chunk):
        e = min(s + chunk, m)
        proj = np.einsum("ikd,jd->ijk", normals[s:e], centres) - base[s:e, None, :]
        inside = np.all(-proj <= offsets[s:e, None, :], axis=2)  # (chunk, m)
        inside[np.arange(e - s), np.arange(s, e)] = False
        ii, jj = np.nonzero(inside)
        ii = ii + s
        pairs.append(np.stack([np.minimum(ii, jj), np.maximum(ii, jj)], axis=1))
    if not pairs:
        return np.zeros((0, 2), dtype=np.int64)
    return np.unique(np.concatenate(pairs).astype(np.int64), axis=0)


def build_roadmap(
    field: DistanceField,
    lower: np.ndarray,
    upper: np.ndarray,
    n_balls: int = 250,
    rng: np.random.Generator | int | None = None,
    grow_steps: int = 20,
    grow_step_fraction: float = 0.5,
    max_attempts: int | None = None,
    sample_batch: int = 256,
    min_radius: float = 1e-4,
    polytope_edges: bool = True,
    trace_eps: float = 1e-4,
    trace_max_steps: int = 2000,
    trace_batch: int = 4096,
    edge_chains: bool = True,
) -> Roadmap:
    """Build a PBRM roadmap (paper Sec. 4.2, "Vertices distribution" and "Edge creation").

    Args:
        field: signed distance field (``DistanceField`` protocol).
        lower: (D,) joint lower limits.
        upper: (D,) joint upper limits.
        n_balls: number of balls m to distribute.
        rng: numpy Generator or seed.
        grow_steps: gradient growth iterations per ball (0 disables growth).
        grow_step_fraction: initial growth step as a fraction of the ball radius.
        max_attempts: sampling guard; default ``200 * n_balls``. If reached, fewer balls are
            returned and a warning is logged (``stats["saturated"]``).
        sample_batch: candidates evaluated per field call while sampling.
        min_radius: smallest accepted effective radius.
        polytope_edges: also create polytope edges.
        trace_eps: sphere-tracing failure radius for polytope edges.
        trace_max_steps: sphere-tracing step limit.
        trace_batch: segments traced per batched tracing call.
        edge_chains: cover every polytope edge by a stored chain of free balls (step 5).

    Returns:
        The roadmap, with timings (seconds) and counts in ``stats``.
    """
    lower = np.asarray(lower, dtype=float).reshape(-1)
    upper = np.asarray(upper, dtype=float).reshape(-1)
    if lower.shape != (field.dim,) or upper.shape != (field.dim,) or np.any(lower >= upper):
        raise ValueError("lower/upper must be (D,) with lower < upper")
    rng = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
    max_attempts = 200 * n_balls if max_attempts is None else int(max_attempts)
    margin = float(field.margin)
    t0 = time.perf_counter()

    centres, radii, info = _sample_balls(
        field, lower, upper, n_balls, rng, max_attempts, sample_batch, min_radius
    )
    t1 = time.perf_counter()
    centres, radii, grow_evals = _grow_balls(
        field, lower, upper, centres, radii, grow_steps, grow_step_fraction
    )
    t2 = time.perf_counter()

    m = len(centres)
    if m >= 2:
        tree = cKDTree(centres)
        pairs = tree.query_pairs(r=2.0 * float(radii.max()), output_type="ndarray").astype(np.int64)
        pairs = np.sort(pairs, axis=1)
        keep = balls_overlap(
            centres[pairs[:, 0]], radii[pairs[:, 0]], centres[pairs[:, 1]], radii[pairs[:, 1]]
        )
        ball_edges = pairs[keep]
    else:
        ball_edges = np.zeros((0, 2), dtype=np.int64)
    t3 = time.perf_counter()

    poly_edges = np.zeros((0, 2), dtype=np.int64)
    n_candidates = trace_evals = 0
    if polytope_edges and m >= 2:
        cand = _polytope_candidates(field, centres, margin)
        if len(ball_edges):
            connected = np.isin(
                cand[:, 0] * m + cand[:, 1], ball_edges[:, 0] * m + ball_edges[:, 1]
            )
            cand = cand[~connected]
        n_candidates = len(cand)
        free = np.zeros(n_candidates, dtype=bool)
        for s in range(0, n_candidates, trace_batch):
            e = min(s + trace_batch, n_candidates)
            free[s:e], n = segments_free(
                field,
                centres[cand[s:e, 0]],
                centres[cand[s:e, 1]],
                lower,
                upper,
                margin,
                trace_eps,
                trace_max_steps,
                end_radius=radii[cand[s:e, 1]],  # the end ball is already proven free
            )
            trace_evals += n
        poly_edges = cand[free]
    t4 = time.perf_counter()
    chain_ptr = chain_c = chain_r = None
    n_chain_fail = 0
    if edge_chains:
        counts = np.zeros(len(ball_edges) + len(poly_edges), dtype=np.int64)
        parts_c, parts_r = [np.zeros((0, field.dim))], [np.zeros(0)]
        for s in range(0, len(poly_edges), trace_batch):
            pe = poly_edges[s : s + trace_batch]
            chains = trace_chains(field, centres[pe[:, 0]], centres[pe[:, 1]], margin,
                                  eps=trace_eps, end_radius=radii[pe[:, 1]],
                                  start_radius=radii[pe[:, 0]])
            for k, ch in enumerate(chains):
                if ch is None:
                    n_chain_fail += 1
                    continue
                parts_c.append(ch[0][1:])  # ch[0] is the start ball's own centre
                parts_r.append(ch[1][1:])
                counts[len(ball_edges) + s + k] = len(ch[1]) - 1
        chain_ptr = np.concatenate([[0], np.cumsum(counts)])
        chain_c, chain_r = np.vstack(parts_c), np.concatenate(parts_r)
    t5 = time.perf_counter()

    edges = np.concatenate([ball_edges, poly_edges]).astype(np.int64).reshape(-1, 2)
    kinds = np.concatenate(
        [
            np.full(len(ball_edges), EDGE_BALL, np.int8),
            np.full(len(poly_edges), EDGE_POLYTOPE, np.int8),
        ]
    )
    stats = {
        **info,
        "n_balls": m,
        "n_balls_requested": int(n_balls),
        "n_ball_edges": len(ball_edges),
        "n_polytope_candidates": int(n_candidates),
        "n_polytope_edges": len(poly_edges),
        "n_grow_evals": int(grow_evals),
        "n_trace_evals": int(trace_evals),
        "time_sample_s": t1 - t0,
        "time_grow_s": t2 - t1,
        "time_ball_edges_s": t3 - t2,
        "time_polytope_edges_s": t4 - t3,
        "time_edge_chains_s": t5 - t4,
        "n_chain_balls": 0 if chain_r is None else len(chain_r),
        "n_chain_failures": n_chain_fail,
        "time_total_s": t5 - t0,
    }
    logger.info(
        "PBRM roadmap: %d balls, %d ball edges, %d polytope edges (%d candidates) in %.3f s",
        m,
        len(ball_edges),
        len(poly_edges),
        n_candidates,
        t5 - t0,
    )
    return Roadmap(centres, radii, edges, kinds, lower.copy(), upper.copy(), margin, stats,
                   chain_ptr, chain_c, chain_r)


def connect_components(roadmap: Roadmap, segments_free, k: int = 20) -> int:
    """Join the roadmap's connected components with segments proven free by a
    conventional checker (hybrid planning, paper Sec. 5, applied offline).

    Where the field is conservative (inside its safety margin) balls stay apart and the
    roadmap splits into components. For every component but the largest, the ``k`` ball
    pairs to the rest of the roadmap with the smallest gap between their surfaces
    (``|c_a - c_b| - r_a - r_b``) are checked in one call of
    ``segments_free(a (S, D), b (S, D)) -> (S,) bool``; the free one with the smallest gap
    becomes an :data:`EDGE_HYBRID` edge ``(a, b)``. The whole centre segment is checked
    (not only its part between the balls), so a PBRM path along the edge is sampled by the
    final exact check exactly where the edge was checked. Repeats until no component can be
    joined.

    Returns:
        Number of edges added (``roadmap`` is updated in place; ``stats`` records it).
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components
    from scipy.spatial import cKDTree

    m = len(roadmap.radii)
    c_all, r_all = roadmap.centres, roadmap.radii
    added = 0
    tried: set[tuple[int, int]] = set()
    while m > 1:
        e = roadmap.edges.reshape(-1, 2)
        adj = coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(m, m))
        n_comp, label = connected_components(adj, directed=False)
        if n_comp <= 1:
            break
        sizes = np.bincount(label)
        new_edges = []
        for c in np.argsort(sizes):  # smallest components first
            if sizes[c] == sizes.max() and c == np.argmax(sizes):
                continue
            inside = np.flatnonzero(label == c)
            outside = np.flatnonzero(label != c)
            tree = cKDTree(c_all[outside])
            d, j = tree.query(c_all[inside], k=min(k, len(outside)))
            d, j = d.reshape(len(inside), -1), j.reshape(len(inside), -1)
            ia = np.repeat(inside, d.shape[1])
            ib = outside[j.reshape(-1)]
            gap = d.reshape(-1) - r_all[ia] - r_all[ib]
            order = np.argsort(gap, kind="stable")
            pairs = [(int(ia[o]), int(ib[o])) for o in order]
            pairs = [p for p in pairs if (min(p), max(p)) not in tried][:k]
            if not pairs:
                continue
            tried.update((min(p), max(p)) for p in pairs)
            pa, pb = np.array([p[0] for p in pairs]), np.array([p[1] for p in pairs])
            # the whole centre segment, sampled as the path check will sample it
            free = np.asarray(segments_free(c_all[pa], c_all[pb]), dtype=bool)
            if free.any():
                f = int(np.flatnonzero(free)[0])
                new_edges.append((min(pairs[f]), max(pairs[f])))
        if not new_edges:
            break
        roadmap.add_edges(np.array(sorted(set(new_edges))), EDGE_HYBRID)
        added += len(set(new_edges))
    roadmap.stats["n_hybrid_edges"] = int(roadmap.stats.get("n_hybrid_edges", 0)) + added
    return added


def prm_star_neighbours(n: int, dim: int) -> int:
    """PRM*'s number of nearest neighbours for a roadmap of ``n`` vertices in ``dim``
    dimensions, ``ceil(e (1 + 1 / dim) ln n)`` (Karaman and Frazzoli's ``k_PRM*``, the
    constant of OMPL's ``KStarStrategy``): enough neighbours for asymptotically optimal
    paths; 21 (D = 6) to 24 (D = 3) for 250 balls and 500 hybrid vertices."""
    if n < 2 or dim < 1:
        return 1
    return max(1, math.ceil(math.e * (1.0 + 1.0 / dim) * math.log(n)))


def add_hybrid_vertices(
    roadmap: Roadmap,
    sample_free,
    segments_free,
    n: int = 200,
    k: int | None = None,
    max_batches: int = 20,
) -> int:
    """Cover the free space the field cannot certify with checked vertices (hybrid
    planning, paper Sec. 5, applied offline).

    Next to obstacles the conservative field (inside its safety margin) grows no balls, so
    cluttered free space is invisible to the ball roadmap, and query ends there have no
    straight link to any ball. This adds up to ``n`` vertices of radius 0: configurations
    ``sample_free(count) -> (count, D)`` (free for a conventional checker) that lie in no
    ball, each joined by :data:`EDGE_HYBRID` edges to its ``k`` nearest vertices (balls and
    other hybrid vertices) whose whole centre segment ``segments_free(a, b) -> (S,) bool``
    proves free (all candidate segments in one call). ``k`` None (default): PRM*'s number of
    neighbours for the ``N`` vertices (balls and candidates), :func:`prm_star_neighbours`.
    Vertices without any free edge are dropped. A query then links to a hybrid vertex like
    to a ball surface (a checked segment), and PBRM paths run through it along checked
    segments.

    Returns:
        Number of vertices added (``roadmap`` is updated in place; ``stats`` records the
        vertices and edges).
    """
    if n <= 0 or len(roadmap.radii) == 0:
        return 0
    c0, r0 = roadmap.centres, roadmap.radii
    picked: list[np.ndarray] = []
    have = 0
    for _ in range(max_batches):
        q = np.asarray(sample_free(2 * n), dtype=float).reshape(-1, roadmap.dim)
        inside = np.any(np.linalg.norm(q[:, None, :] - c0[None], axis=2) < r0[None], axis=1)
        q = q[~inside]
        picked.append(q[: n - have])
        have += len(picked[-1])
        if have >= n:
            break
    h = np.concatenate(picked) if picked else np.zeros((0, roadmap.dim))
    if len(h) == 0:
        return 0
    allc = np.concatenate([c0, h])
    tree = cKDTree(allc)
    if k is None:
        k = prm_star_neighbours(len(allc), roadmap.dim)
    kk = min(int(k) + 1, len(allc))
    _, nb = tree.query(h, k=kk)
    nb = nb.reshape(len(h), -1)
    hid = len(c0) + np.arange(len(h))
    pairs = {(min(int(a), int(b)), max(int(a), int(b))) for a, row in zip(hid, nb) for b in row if a != b}
    pairs = np.array(sorted(pairs), dtype=np.int64).reshape(-1, 2)
    free = np.asarray(segments_free(allc[pairs[:, 0]], allc[pairs[:, 1]]), dtype=bool)
    edges = pairs[free]
    # keep the hybrid vertices that got an edge; renumber them after the balls
    used = np.unique(edges[edges >= len(c0)])
    remap = np.full(len(allc), -1, dtype=np.int64)
    remap[: len(c0)] = np.arange(len(c0))
    remap[used] = len(c0) + np.arange(len(used))
    roadmap.add_vertices(allc[used], np.zeros(len(used)))
    edges = remap[edges]
    roadmap.add_edges(edges, EDGE_HYBRID)
    roadmap.stats["n_hybrid_vertices"] = int(roadmap.stats.get("n_hybrid_vertices", 0)) + len(used)
    roadmap.stats["n_hybrid_vertex_edges"] = int(roadmap.stats.get("n_hybrid_vertex_edges", 0)) + len(edges)
    return len(used)


def _component_labels(roadmap: Roadmap) -> tuple[int, np.ndarray]:
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    m = roadmap.n_balls
    e = roadmap.edges.reshape(-1, 2)
    adj = coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(m, m))
    return connected_components(adj, directed=False)


def bridge_components(
    roadmap: Roadmap,
    segments_free,
    seconds: float = 0.1,
    max_components: int = 8,
    k: int = 10,
    seed: int | None = 0,
    entry: float = 0.9,
    reach_hybrid: float = 0.05,
) -> int:
    """Join components that no straight checked segment joins (:func:`connect_components`
    ran first) by paths of OMPL's RRT, offline.

    In cluttered worlds a component can sit behind an obstacle: every straight segment to
    the rest of the roadmap collides, while a bent path around the obstacle is free (PRM
    finds it, since its vertices need no clearance). For up to ``max_components``
    components other than the largest, largest first, OMPL's RRT
    (:class:`~nscdf.plan.ompl_adapters.BallRegionRRT`, every motion checked by
    ``segments_free(a (S, D), b (S, D)) -> (S,) bool``, at most ``seconds`` each) grows from
    the component's vertex nearest to the largest component (the nearest one the checker
    finds free: a zero-length segment checks one configuration) until a state enters one of
    its balls (``entry`` of the radius from the centre) or comes within ``reach_hybrid``
    of one of its radius-0 vertices. The RRT's states become radius-0 vertices joined in
    order by :data:`EDGE_HYBRID` edges: from the component's vertex through the states to
    the reached vertex (that last segment is checked too). A PBRM path along them is
    sampled by the final exact check where the RRT checked it.

    Determinism: with ``seed`` OMPL's process-wide seed is set first (see
    :mod:`nscdf.plan.ompl_adapters`), so the same roadmap gives the same bridges unless a
    search ends at its time limit.

    Returns:
        Number of components joined (``roadmap`` is updated in place; ``stats`` records the
        bridges, their vertices and the time spent).
    """
    from nscdf.plan.ompl_adapters import BallRegionRRT, _seed_ompl

    if not (seconds > 0 and np.isfinite(seconds)):
        raise ValueError(f"seconds must be a positive number, got {seconds}")
    t0 = time.perf_counter()
    joined = n_states = 0
    rrt = None
    tried: set[int] = set()  # a vertex of each component tried (labels change as we join)
    for attempt in range(max(int(max_components), 0)):
        n_comp, label = _component_labels(roadmap)
        if n_comp <= 1:
            break
        sizes = np.bincount(label)
        main = int(np.argmax(sizes))
        order = [int(c) for c in np.argsort(-sizes, kind="stable") if c != main
                 and not tried.intersection(np.flatnonzero(label == c).tolist())]
        if not order:
            break
        comp = np.flatnonzero(label == order[0])
        tried.add(int(comp[0]))
        c_all, r_all = roadmap.centres, roadmap.radii
        main_ids = np.flatnonzero(label == main)
        tree = cKDTree(c_all[main_ids])
        d, _ = tree.query(c_all[comp], k=1)
        # the vertices nearest to the largest component; the first one the checker finds
        # free starts the tree (a ball centre can collide where the learned field is wrong)
        cand = comp[np.argsort(np.asarray(d) - r_all[comp], kind="stable")[:k]]
        valid = np.flatnonzero(np.asarray(segments_free(c_all[cand], c_all[cand]), dtype=bool))
        if valid.size == 0:
            continue
        v0 = int(cand[valid[0]])
        gap = np.linalg.norm(c_all[main_ids] - c_all[v0], axis=1) - r_all[main_ids]
        near = np.argsort(gap, kind="stable")[:k]
        reach = np.where(r_all[main_ids] > 0, entry * r_all[main_ids], reach_hybrid)
        if rrt is None:
            rrt = BallRegionRRT(roadmap.lower, roadmap.upper, segments_free)
            if seed is not None:
                _seed_ompl(int(seed) + 1)
        pts, j, _ = rrt.plan(c_all[v0], c_all[main_ids], reach, sample_ids=near,
                             seconds=seconds, seed=(0 if seed is None else int(seed)) + attempt)
        if pts is None:
            continue
        target = int(main_ids[j])
        if not bool(np.asarray(segments_free(pts[-1:], c_all[target][None]), dtype=bool)[0]):
            continue
        ids = roadmap.add_vertices(pts, np.zeros(len(pts)))
        chain = np.concatenate([[v0], ids, [target]])
        roadmap.add_edges(np.sort(np.stack([chain[:-1], chain[1:]], axis=1), axis=1), EDGE_HYBRID)
        joined += 1
        n_states += len(pts)
    st = roadmap.stats
    st["n_bridges"] = int(st.get("n_bridges", 0)) + joined
    st["n_bridge_vertices"] = int(st.get("n_bridge_vertices", 0)) + n_states
    st["time_bridge_s"] = float(st.get("time_bridge_s", 0.0)) + time.perf_counter() - t0
    if joined:
        logger.info("PBRM roadmap: %d components joined by RRT bridges (%d checked states)",
                    joined, n_states)
    return joined
