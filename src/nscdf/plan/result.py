"""The one result type every planner returns (see docs/design.md, "Planner result")."""

from __future__ import annotations

import math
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


def check_corner_cut(passes, fraction, min_excess, full=False) -> tuple[int, float, float, bool]:
    """The settings of :func:`corner_cut`, validated: ``(passes, fraction, min_excess, full)``."""
    if isinstance(passes, bool) or not isinstance(passes, (int, np.integer)) or passes < 0:
        raise ValueError(f"corner_cuts must be an integer >= 0 (passes), got {passes!r}")
    try:
        fraction, min_excess = float(fraction), float(min_excess)
    except (TypeError, ValueError):
        raise ValueError(f"corner_fraction and corner_min_excess must be numbers, got "
                         f"{fraction!r} and {min_excess!r}") from None
    if not 0.0 < fraction < 1.0:
        raise ValueError(f"corner_fraction must lie in (0, 1), got {fraction!r}")
    if not 0.0 <= min_excess < float("inf"):
        raise ValueError(f"corner_min_excess must be a finite number >= 0, got {min_excess!r}")
    if not isinstance(full, (bool, np.bool_)):
        raise ValueError(f"corner_full must be a boolean, got {full!r}")
    return int(passes), fraction, min_excess, bool(full)


def corner_cut(path: np.ndarray, free_first, passes: int, fraction: float,
               min_excess: float, full: bool = False,
               resolution: float | None = None) -> tuple[np.ndarray, int]:
    """Corner cutting (deterministic partial shortcuts) of a polyline whose segments are
    free. Each pass walks the interior vertices in order; at vertex ``v`` between ``u`` (the
    last vertex kept or added) and ``w`` (the next one) it goes back from ``v`` towards
    ``u`` and on towards ``w`` by ``fraction * max(|u - v|, |w - v|)`` (the whole of a
    shorter segment: that end is ``u`` or ``w`` itself) to points ``a`` and ``b``, and if
    ``free_first(a[None], b[None])[0]`` reports the segment ``a -> b`` free it replaces
    ``v`` by ``a, b``; if not, the same with half that step, and ``v`` stays if that is
    blocked too. With ``full`` the segment ``u -> w`` is tried first (a step of the whole
    longer segment: ``v`` is dropped if it is free), then the two partial cuts. ``u -> a``
    and ``b -> w`` are pieces of free segments, so the result is free where its input was,
    and never longer (triangle inequality). For segments proven by their states at a
    ``resolution`` (``a + (i / m) (b - a)``, ``m = max(1, ceil(|b - a| / resolution))``, the
    states of ``densify``), give it: ``a`` and ``b`` are then moved to the nearest of those
    states of their segments (``a`` never onto ``v``, ``b`` may land on ``w``), so a piece
    has a whole number of the segment's steps and its own states at the resolution are
    proven ones (without it they lie between them). A corner is tried
    only if ``|u - v| + |v - w| - |u - w| > min_excess |u - w|`` (nearly straight corners
    cost a checked segment for little). Stops after ``passes`` passes or the first pass
    that cuts nothing. Where a shortcut between vertices (:func:`greedy_shortcut`) is
    blocked this still pulls the path towards the taut one around the obstacle: the same
    step on both sides (not the same fraction of each) keeps a short segment from stalling
    the cuts next to it.

    :func:`nscdf.plan.corner.corner_cut_validator` computes the same result in compiled
    code (the same arithmetic in the same order).

    Returns:
        ``(path (m, D), segments checked)``; the input (as an array) if nothing was cut.
    """
    cur = np.array(path, dtype=float)
    checked = 0
    for _ in range(passes):
        n = len(cur)
        if n < 3:
            break
        out, cut = [cur[0]], False
        for i in range(1, n - 1):
            u, v, w = out[-1], cur[i], cur[i + 1]
            luv, lvw, luw = _norm(u - v), _norm(w - v), _norm(w - u)
            if luv <= 0.0 or lvw <= 0.0 or luw <= 0.0 or luv + lvw - luw <= min_excess * luw:
                out.append(v)
                continue
            # the whole corner first (with full), then a cut, tried once more half as far
            for f in ((1.0,) if full else ()) + (fraction, 0.5 * fraction):
                step = f * max(luv, lvw)
                fa, fb = min(1.0, step / luv), min(1.0, step / lvw)
                if resolution is not None:
                    fa, a = _grid_point(u, v, luv, 1.0 - fa, resolution, True)
                    fb, b = _grid_point(v, w, lvw, fb, resolution, False)
                else:
                    a = u if fa >= 1.0 else v + fa * (u - v)
                    b = w if fb >= 1.0 else v + fb * (w - v)
                checked += 1
                if bool(free_first(a[None], b[None])[0]):
                    if fa < 1.0:
                        out.append(a)
                    if fb < 1.0:
                        out.append(b)
                    cut = True
                    break
            else:
                out.append(v)
        out.append(cur[-1])
        cur = np.array(out)
        if not cut:
            break
    return cur, checked


def _grid_point(p: np.ndarray, q: np.ndarray, length: float, t: float, resolution: float,
                from_end: bool) -> tuple[float, np.ndarray]:
    """The state of segment ``p -> q`` at resolution ``resolution`` nearest ``p + t (q - p)``
    (``i / m``, ``i`` rounded half up): a corner cut's point on the segment before the corner
    (``from_end``: ``q`` is the corner, ``i`` in ``[0, m - 1]``, and the fraction returned is
    measured from ``q``) or after it (``p`` is the corner, ``i`` in ``[1, m]``). Returns
    ``(fraction from the corner, point)``; fraction 1 means the far end itself."""
    m = max(1, math.ceil(length / resolution))
    i = math.floor(t * m + 0.5)
    if from_end:
        i = min(max(i, 0), m - 1)
        return (1.0, p) if i == 0 else (1.0 - i / m, p + (i / m) * (q - p))
    i = min(max(i, 1), m)
    return (1.0, q) if i == m else (i / m, p + (i / m) * (q - p))


def _norm(x: np.ndarray) -> float:
    """Euclidean norm summed in index order (as the compiled kernels do)."""
    s = 0.0
    for e in x.tolist():
        s += e * e
    return math.sqrt(s)
