"""The one result type every planner returns (see docs/design.md, "Planner result")."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from nscdf.plan._kernels import polyline_length


@dataclass
class PlanResult:
    """Outcome of one planning query.

    Attributes:
        success: whether a path from start to goal was found.
        path: (K, D) waypoints in planned coordinates, start first, goal last
            (shape (0, D) on failure).
        length: sum of Euclidean segment lengths of ``path`` in planned coordinates
            (``inf`` on failure).
        time_ms: wall-clock time of the online query in milliseconds.
        phases_ms: per-phase timings in milliseconds (e.g. ``connect``, ``search``, ``optimize``).
        planner: planner name (``pbrm``, ``pbrm_star``, ``prm``, ``prm_star``).
        corridor_centres: (k, D) ball centres of the corridor (PBRM/PBRM* only, else None).
        corridor_radii: (k,) ball radii of the corridor (PBRM/PBRM* only, else None).
        n_collision_checks: number of validity/field evaluations spent online.
        fcl_collision_free: verdict of the exact python-fcl checker on the densified path;
            None until the path has been re-checked.
        message: human-readable reason on failure, empty on success.
    """

    success: bool
    path: np.ndarray
    length: float
    time_ms: float
    phases_ms: dict[str, float] = field(default_factory=dict)
    planner: str = ""
    corridor_centres: np.ndarray | None = None
    corridor_radii: np.ndarray | None = None
    n_collision_checks: int = 0
    fcl_collision_free: bool | None = None
    message: str = ""

    def to_dict(self) -> dict:
        """JSON-ready dictionary (lists instead of arrays)."""
        corridor = None
        if self.corridor_centres is not None and self.corridor_radii is not None:
            corridor = {
                "centres": np.asarray(self.corridor_centres).tolist(),
                "radii": np.asarray(self.corridor_radii).tolist(),
            }
        return {
            "success": bool(self.success),
            "planner": self.planner,
            "path": np.asarray(self.path).tolist(),
            "length": float(self.length) if np.isfinite(self.length) else None,
            "time_ms": float(self.time_ms),
            "phases_ms": {k: float(v) for k, v in self.phases_ms.items()},
            "corridor": corridor,
            "n_collision_checks": int(self.n_collision_checks),
            "fcl_collision_free": self.fcl_collision_free,
            "message": self.message,
        }


def path_length(path: np.ndarray) -> float:
    """Sum of Euclidean segment lengths of a (K, D) path; 0 for K < 2."""
    path = np.asarray(path, dtype=float)
    if len(path) < 2:
        return 0.0
    if path.ndim != 2:
        raise ValueError(f"path must have shape (K, D), got {path.shape}")
    return float(polyline_length(np.ascontiguousarray(path)))


def failure(planner: str, dim: int, time_ms: float, message: str, **kw) -> PlanResult:
    """A failed PlanResult with an empty path."""
    return PlanResult(
        success=False,
        path=np.zeros((0, dim)),
        length=float("inf"),
        time_ms=time_ms,
        planner=planner,
        message=message,
        **kw,
    )


def greedy_shortcut(path: np.ndarray, free_first) -> tuple[np.ndarray, int]:
    """Greedy shortcuts of a polyline (n, D): from each kept vertex ``i``, the furthest later
    vertex ``j >= i + 2`` whose straight segment ``free_first(a (S, D), b (S, D)) -> (S,)
    bool`` reports free (one call per kept vertex, candidates furthest first; the checker
    may stop at the first free one), else ``i + 1``.

    Returns:
        ``(kept indices, increasing, first 0 and last n - 1; segments checked)``.
    """
    n = len(path)
    keep, i, checked = [0], 0, 0
    while i < n - 2:
        js = np.arange(n - 1, i + 1, -1)
        ok = free_first(np.repeat(path[i : i + 1], len(js), axis=0), path[js])
        hit = np.flatnonzero(ok)
        checked += int(hit[0]) + 1 if hit.size else len(js)
        i = int(js[hit[0]]) if hit.size else i + 1
        keep.append(i)
    if n and keep[-1] != n - 1:
        keep.append(n - 1)
    return np.asarray(keep[:n], dtype=np.int64), checked
