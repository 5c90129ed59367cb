"""Numerical signed configuration distance for one obstacle (paper Appendix A).

The configuration box ``[lower, upper]`` (planned coordinates, Euclidean metric) is
sampled by a regular grid with ``N`` points per axis, axis ``j`` being
``np.linspace(lower[j], upper[j], N)``. Given the collision verdicts on the grid:

1. every pair of grid neighbours (along one axis) with different verdicts brackets the
   boundary ``dC O`` of the C-space obstacle; one boundary point is placed on that grid
   edge, either at its midpoint (``refine=False``) or located by vectorised bisection
   along the edge with the exact point checker (``refine=True``);
2. the unsigned distance of a query is the Euclidean distance to the nearest boundary
   point (a :class:`scipy.spatial.cKDTree`), which replaces the paper's per-slice meshes;
3. the sign comes from the exact verdict at the query itself: negative in collision
   (paper eq. 2).

Degenerate grids without any boundary point are handled explicitly (never NaN):

* grid all free: free queries get ``+diag`` (the C-space box diagonal, i.e. "farther than
  anything in the box"); a query that is nevertheless in collision (an obstacle smaller
  than a grid cell, between grid points) gets ``-min(h)/2``, with ``h`` the grid spacing:
  along every axis line through such a query both neighbouring grid points are free, so
  the boundary lies within ``h_j / 2`` along each axis.
* grid all colliding: colliding queries get ``-diag``; a free query (a pocket smaller than
  a cell) gets ``+min(h)/2`` by the same argument.

Example:
    >>> from nscdf.scdf.analytic import BallCObstacle
    >>> obst = BallCObstacle(lower=np.zeros(2), upper=np.ones(2), n=32)
    >>> g = np.array([0.5, 0.5, 0.2])
    >>> labels = obst.label_grid(g)
    >>> q = np.array([[0.5, 0.9]])
    >>> d = signed_distances(labels, obst.label_points, g, obst.lower, obst.upper, q)
    >>> bool(abs(d[0] - 0.2) < 1e-3)
    True
"""

from __future__ import annotations

import logging
from collections.abc import Callable

import numpy as np
from scipy.spatial import cKDTree

__all__ = [
    "LabelPoints",
    "approximation_error",
    "boundary_points",
    "brute_force_reference",
    "grid_axes",
    "grid_points",
    "label_grid_with_points",
    "signed_distances",
    "validate_box",
    "validate_queries",
]

logger = logging.getLogger(__name__)

LabelPoints = Callable[[np.ndarray, np.ndarray], np.ndarray]
"""``label_points(q: (B, D), g: (G,)) -> (B,) bool``: exact verdict, True = in collision."""

DEFAULT_BISECTION_ITERS = 10


# ----------------------------------------------------------------------------- validation


def validate_box(lower: np.ndarray, upper: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Check and convert joint limits.

    Args:
        lower: (D,) lower joint limits in planned coordinates.
        upper: (D,) upper joint limits.

    Returns:
        ``(lower, upper)`` as float64 arrays of shape (D,).

    Raises:
        ValueError: on wrong shapes, non-finite values or ``lower >= upper``.
    """
    lower = np.asarray(lower, dtype=np.float64)
    upper = np.asarray(upper, dtype=np.float64)
    if lower.ndim != 1 or upper.shape != lower.shape or lower.size == 0:
        raise ValueError(
            f"lower and upper must both have shape (D,), got {lower.shape} and {upper.shape}"
        )
    if not (np.all(np.isfinite(lower)) and np.all(np.isfinite(upper))):
        raise ValueError("lower and upper must be finite (found NaN or inf)")
    if np.any(lower >= upper):
        raise ValueError(f"need lower < upper on every axis, got lower={lower}, upper={upper}")
    return lower, upper


def validate_queries(queries: np.ndarray, dim: int, name: str = "queries") -> np.ndarray:
    """Check a batch of configurations.

    Args:
        queries: (S, D) configurations.
        dim: expected D.
        name: argument name used in error messages.

    Returns:
        float64 array of shape (S, D).

    Raises:
        ValueError: if the shape is not (S, D) or a value is NaN/inf.
    """
    q = np.asarray(queries, dtype=np.float64)
    if q.ndim != 2 or q.shape[1] != dim:
        raise ValueError(f"{name} must have shape (S, {dim}), got {q.shape}")
    if not np.all(np.isfinite(q)):
        raise ValueError(f"{name} contains NaN or inf")
    return q


def _validate_labels(labels: np.ndarray, dim: int) -> np.ndarray:
    labels = np.asarray(labels)
    if labels.dtype != np.bool_:
        raise ValueError(f"grid labels must be a bool array, got dtype {labels.dtype}")
    if labels.ndim != dim:
        raise ValueError(
            f"grid labels must have {dim} axes (one per joint), got shape {labels.shape}"
        )
    n = labels.shape[0]
    if n < 2 or any(s != n for s in labels.shape):
        raise ValueError(f"grid labels must have shape (N,)*{dim} with N >= 2, got {labels.shape}")
    return labels


def _verdicts(label_points: LabelPoints, q: np.ndarray, g: np.ndarray) -> np.ndarray:
    out = np.asarray(label_points(q, g))
    if out.shape != (q.shape[0],):
        raise ValueError(f"label_points returned shape {out.shape}, expected ({q.shape[0]},)")
    return out.astype(bool, copy=False)


# ----------------------------------------------------------------------------- grids


def grid_axes(lower: np.ndarray, upper: np.ndarray, n: int) -> list[np.ndarray]:
    """Grid coordinates per axis: axis j is ``np.linspace(lower[j], upper[j], n)``.

    Args:
        lower: (D,) lower limits.
        upper: (D,) upper limits.
        n: points per axis (>= 2).

    Returns:
        D arrays of shape (n,).
    """
    lower, upper = validate_box(lower, upper)
    if n < 2:
        raise ValueError(f"grid size must be >= 2, got {n}")
    return [np.linspace(lo, hi, n) for lo, hi in zip(lower, upper, strict=True)]


def grid_points(lower: np.ndarray, upper: np.ndarray, n: int) -> np.ndarray:
    """All grid configurations in C order (the last axis varies fastest).

    Args:
        lower: (D,) lower limits.
        upper: (D,) upper limits.
        n: points per axis.

    Returns:
        (n**D, D) configurations; row ``i`` corresponds to ``np.unravel_index(i, (n,)*D)``.
    """
    axes = grid_axes(lower, upper, n)
    mesh = np.meshgrid(*axes, indexing="ij")
    return np.stack([m.ravel() for m in mesh], axis=1)


def label_grid_with_points(
    label_points: LabelPoints,
    g: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
    n: int,
    chunk: int = 1 << 18,
) -> np.ndarray:
    """Label a grid with the point checker (used for references and tests).

    Args:
        label_points: exact verdict ``(B, D), (G,) -> (B,)``.
        g: (G,) obstacle vector.
        lower: (D,) lower limits.
        upper: (D,) upper limits.
        n: points per axis.
        chunk: configurations per ``label_points`` call.

    Returns:
        bool array of shape (n,)*D.
    """
    lower, upper = validate_box(lower, upper)
    pts = grid_points(lower, upper, n)
    out = np.empty(pts.shape[0], dtype=bool)
    for s in range(0, pts.shape[0], chunk):
        out[s : s + chunk] = _verdicts(label_points, pts[s : s + chunk], g)
    return out.reshape((n,) * lower.size)


# ----------------------------------------------------------------------------- boundary


def boundary_points(
    labels: np.ndarray,
    label_points: LabelPoints,
    g: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
    refine: bool = True,
    n_iter: int = DEFAULT_BISECTION_ITERS,
) -> np.ndarray:
    """Boundary points of the C-space obstacle on the grid edges.

    One point per pair of axis neighbours with different verdicts. With ``refine`` the
    crossing is located by bisection along the edge (all edges at once, one
    ``label_points`` call per iteration), which shrinks the along-edge error from
    ``h/2`` to ``h / 2**(n_iter+1)``; otherwise the edge midpoint is used.

    Args:
        labels: (N,)*D bool grid verdicts (True = in collision).
        label_points: exact verdict ``(B, D), (G,) -> (B,)``.
        g: (G,) obstacle vector passed through to ``label_points``.
        lower: (D,) lower limits.
        upper: (D,) upper limits.
        refine: bisect (True) or take midpoints (False).
        n_iter: bisection iterations.

    Returns:
        (P, D) float64 boundary points (P = 0 if the grid has a single label).
    """
    lower, upper = validate_box(lower, upper)
    dim = lower.size
    labels = _validate_labels(labels, dim)
    n = labels.shape[0]
    axes = grid_axes(lower, upper, n)
    g = np.asarray(g, dtype=np.float64)

    starts: list[np.ndarray] = []  # (E, D) edge start points (index i along axis j)
    axis_of: list[np.ndarray] = []  # (E,) axis index j
    lab_start: list[np.ndarray] = []  # (E,) verdict at the start point
    for j in range(dim):
        a = np.take(labels, np.arange(n - 1), axis=j)
        b = np.take(labels, np.arange(1, n), axis=j)
        idx = np.nonzero(a != b)
        if idx[0].size == 0:
            continue
        pts = np.stack([axes[k][idx[k]] for k in range(dim)], axis=1)
        starts.append(pts)
        axis_of.append(np.full(idx[0].size, j, dtype=np.intp))
        lab_start.append(a[idx])
    if not starts:
        return np.empty((0, dim), dtype=np.float64)

    pts = np.concatenate(starts)
    ax = np.concatenate(axis_of)
    la = np.concatenate(lab_start)
    rows = np.arange(pts.shape[0])
    h = (upper - lower) / (n - 1)
    lo = pts[rows, ax].copy()  # coordinate with verdict la
    hi = lo + h[ax]  # coordinate with verdict not la
    if refine:
        work = pts.copy()
        for _ in range(n_iter):
            mid = 0.5 * (lo + hi)
            work[rows, ax] = mid
            same = _verdicts(label_points, work, g) == la
            lo = np.where(same, mid, lo)
            hi = np.where(same, hi, mid)
    pts[rows, ax] = 0.5 * (lo + hi)
    return pts


# ----------------------------------------------------------------------------- distances


def _no_boundary_values(
    all_colliding: bool, inside: np.ndarray, lower: np.ndarray, upper: np.ndarray, n: int
) -> np.ndarray:
    diag = float(np.linalg.norm(upper - lower))
    half_cell = 0.5 * float(np.min((upper - lower) / (n - 1)))
    if all_colliding:
        return np.where(inside, -diag, half_cell)
    return np.where(inside, -half_cell, diag)


def signed_distances(
    labels: np.ndarray,
    label_points: LabelPoints,
    g: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
    queries: np.ndarray,
    refine: bool = True,
    n_iter: int = DEFAULT_BISECTION_ITERS,
    inside: np.ndarray | None = None,
    workers: int = 1,
) -> np.ndarray:
    """Numerical signed configuration distance of one obstacle (paper eq. 2, App. A).

    Args:
        labels: (N,)*D bool grid verdicts, ``label_grid(g)``; True = in collision.
        label_points: exact verdict ``(B, D), (G,) -> (B,)`` (True = in collision).
        g: (G,) obstacle vector (empty for self-collision).
        lower: (D,) lower joint limits (planned coordinates).
        upper: (D,) upper joint limits.
        queries: (S, D) configurations.
        refine: locate boundary points by bisection (True) or use edge midpoints.
        n_iter: bisection iterations when refining.
        inside: optional (S,) bool verdicts at the queries if already computed;
            otherwise ``label_points(queries, g)`` is called.
        workers: threads for the k-d tree query.

    Returns:
        (S,) float64 signed distances, negative in collision. Degenerate grids without a
        boundary are handled as described in the module docstring; never NaN.

    Raises:
        ValueError: on inconsistent shapes or NaN/inf inputs.
    """
    lower, upper = validate_box(lower, upper)
    dim = lower.size
    labels = _validate_labels(labels, dim)
    q = validate_queries(queries, dim)
    g = np.asarray(g, dtype=np.float64)
    if g.ndim != 1 or not np.all(np.isfinite(g)):
        raise ValueError(f"g must be a finite (G,) vector, got shape {g.shape}")
    if inside is None:
        inside = _verdicts(label_points, q, g) if q.shape[0] else np.zeros(0, bool)
    else:
        inside = np.asarray(inside, dtype=bool)
        if inside.shape != (q.shape[0],):
            raise ValueError(f"inside must have shape ({q.shape[0]},), got {inside.shape}")

    pts = boundary_points(labels, label_points, g, lower, upper, refine=refine, n_iter=n_iter)
    if pts.shape[0] == 0:
        all_colliding = bool(labels.flat[0])
        logger.debug("grid has no boundary (all %s)", "colliding" if all_colliding else "free")
        return _no_boundary_values(all_colliding, inside, lower, upper, labels.shape[0])
    tree = cKDTree(pts, balanced_tree=False, compact_nodes=False)
    dist, _ = tree.query(q, k=1, workers=workers)
    return np.where(inside, -dist, dist)


# ----------------------------------------------------------------------------- references


def brute_force_reference(
    label_points: LabelPoints,
    g: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
    queries: np.ndarray,
    n_fine: int = 128,
    refine: bool = True,
    n_iter: int = 14,
) -> np.ndarray:
    """Reference signed distances from a much finer, refined grid.

    Labels an ``n_fine``-per-axis grid with ``label_points`` and evaluates
    :func:`signed_distances` on it (refined with more bisection steps by default). Used
    to measure the error of the production grid (e.g. 32 vs 128 points per axis).

    Args:
        label_points: exact verdict ``(B, D), (G,) -> (B,)``.
        g: (G,) obstacle vector.
        lower: (D,) lower limits.
        upper: (D,) upper limits.
        queries: (S, D) configurations.
        n_fine: points per axis of the reference grid.
        refine: refine the reference boundary points.
        n_iter: bisection iterations of the reference.

    Returns:
        (S,) reference signed distances.
    """
    labels = label_grid_with_points(label_points, g, lower, upper, n_fine)
    return signed_distances(
        labels, label_points, g, lower, upper, queries, refine=refine, n_iter=n_iter
    )


def approximation_error(approx: np.ndarray, reference: np.ndarray) -> dict[str, float]:
    """Absolute error statistics of signed distances against a reference.

    Args:
        approx: (S,) approximate signed distances.
        reference: (S,) reference signed distances.

    Returns:
        dict with ``mean``, ``max``, ``rmse`` and ``p99`` of ``|approx - reference|``.
    """
    a = np.asarray(approx, dtype=np.float64)
    r = np.asarray(reference, dtype=np.float64)
    if a.shape != r.shape or a.ndim != 1:
        raise ValueError(f"approx and reference must both be (S,), got {a.shape} and {r.shape}")
    err = np.abs(a - r)
    return {
        "mean": float(err.mean()),
        "max": float(err.max()),
        "rmse": float(np.sqrt(np.mean(err**2))),
        "p99": float(np.quantile(err, 0.99)),
    }
