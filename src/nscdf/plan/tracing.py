"""Effective free-ball radii and segment verification by sphere tracing.

The collision-free ball around a configuration ``c`` (paper eq. ``eq:ball``) has radius
``field(c) - margin``. Planners must also stay inside the joint-limit box, so the box
faces are treated as extra obstacles and the *effective* radius is

    r(c) = min(field(c) - margin, min_j(c_j - lower_j, upper_j - c_j)).

A straight segment ``a -> b`` is proven free by sphere tracing: from the current point,
step along the segment by the local radius ``r = field - margin`` (the ball of radius ``r``
is free, so the stepped-over piece is free), succeed once ``b`` lies inside the current
ball, and fail as soon as ``r < eps``. No fixed resolution is involved: the proof is as
strong as the field. The joint-limit box is convex, so a segment whose end points lie in
the box lies in it entirely: the box is checked exactly at the end points and does not
shrink the tracing steps (tracing parallel to a nearby face would otherwise crawl).

Example:
    >>> import numpy as np
    >>> from nscdf.plan.analytic import SphereWorldField
    >>> f = SphereWorldField(np.array([[0.0, 0.0]]), np.array([0.3]))
    >>> lo, hi = -np.ones(2), np.ones(2)
    >>> segment_free(f, np.array([-0.8, 0.5]), np.array([0.8, 0.5]), lo, hi)[0]
    True
"""

from __future__ import annotations

import logging

import numpy as np

from nscdf.plan.field import DistanceField

__all__ = [
    "effective_radius",
    "effective_radius_and_grad",
    "segment_free",
    "segments_free",
]

logger = logging.getLogger(__name__)


def _stop_distance(length: np.ndarray, end_radius: np.ndarray | None, depth: float) -> np.ndarray:
    """How far along each segment tracing must get: ``length``, or with free balls of
    radius ``end_radius`` at the segment ends, ``length - depth * end_radius``."""
    if end_radius is None:
        return length
    end_radius = np.asarray(end_radius, dtype=float).reshape(-1)
    if end_radius.shape != length.shape:
        raise ValueError(f"end_radius must have shape {length.shape}, got {end_radius.shape}")
    return length - depth * np.maximum(end_radius, 0.0)


def _margin(field: DistanceField, margin: float | None) -> float:
    return float(field.margin if margin is None else margin)


def effective_radius(
    field: DistanceField,
    q: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
    margin: float | None = None,
) -> np.ndarray:
    """Radius of the free ball inside the joint-limit box (paper eq. ``eq:ball``).

    Args:
        field: the signed distance field.
        q: (B, D) configurations.
        lower: (D,) lower joint limits.
        upper: (D,) upper joint limits.
        margin: safety margin; ``field.margin`` if None.

    Returns:
        (B,) ``min(field(q) - margin, min_j(q_j - lower_j, upper_j - q_j))``; non-positive
        means in collision or outside the limits.
    """
    q = np.asarray(q, dtype=float)
    box = np.minimum(q - lower, upper - q).min(axis=1)
    return np.minimum(np.asarray(field(q), dtype=float) - _margin(field, margin), box)


def effective_radius_and_grad(
    field: DistanceField,
    q: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
    margin: float | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Effective radius and its (sub)gradient, used to grow balls (paper Sec. 4.2).

    Args:
        field: the signed distance field.
        q: (B, D) configurations.
        lower: (D,) lower joint limits.
        upper: (D,) upper joint limits.
        margin: safety margin; ``field.margin`` if None.

    Returns:
        ((B,), (B, D)): the radius and the gradient of the active term (the field gradient,
        or ``+e_j`` / ``-e_j`` when a lower / upper box face is closest).
    """
    q = np.asarray(q, dtype=float)
    value, grad = field.value_and_grad(q)
    value = np.asarray(value, dtype=float) - _margin(field, margin)
    grad = np.array(grad, dtype=float, copy=True)
    to_lower, to_upper = q - lower, upper - q
    face = np.minimum(to_lower, to_upper)  # (B, D)
    j = np.argmin(face, axis=1)
    rows = np.arange(q.shape[0])
    box = face[rows, j]
    use_box = box < value
    if np.any(use_box):
        sign = np.where(to_lower[rows, j] <= to_upper[rows, j], 1.0, -1.0)
        g_box = np.zeros_like(q)
        g_box[rows, j] = sign
        grad[use_box] = g_box[use_box]
    return np.minimum(value, box), grad


def segments_free(
    field: DistanceField,
    a: np.ndarray,
    b: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
    margin: float | None = None,
    eps: float = 1e-4,
    max_steps: int = 2000,
    end_radius: np.ndarray | None = None,
    start_value: np.ndarray | None = None,
) -> tuple[np.ndarray, int]:
    """Prove many straight segments free at once by sphere tracing (batched).

    Vectorised over segments, looping over tracing steps: each step is one field call on
    the still-active segments. Segments with an end point outside ``[lower, upper]`` fail
    without any field call; inside, the box needs no tracing (convexity). A field with a
    ``trace_segments`` method (the learned field) runs the same loop compiled in one call.

    Args:
        field: the signed distance field.
        a: (S, D) segment starts.
        b: (S, D) segment ends.
        lower: (D,) lower joint limits.
        upper: (D,) upper joint limits.
        margin: safety margin; ``field.margin`` if None.
        eps: a segment fails once ``field - margin`` at the traced point is below ``eps``.
        max_steps: segments not finished after this many steps fail (conservative).
        end_radius: optional (S,) radii of balls centred at ``b`` already proven free (a
            roadmap ball): tracing stops once it reaches that ball, since the rest of the
            segment lies inside it.
        start_value: optional (S,) field values at ``a`` (not minus the margin), already
            known to the caller (a query end's value): the first tracing step uses them
            instead of evaluating the field there again. They must be the field's values.

    Returns:
        ``(free, n_evals)``: (S,) bool, True where the segment is proven free, and the
        number of configurations evaluated by the field.
    """
    a = np.atleast_2d(np.asarray(a, dtype=float))
    b = np.atleast_2d(np.asarray(b, dtype=float))
    if a.shape != b.shape:
        raise ValueError(f"a and b must have the same (S, D) shape, got {a.shape} and {b.shape}")
    n = a.shape[0]
    free = np.zeros(n, dtype=bool)
    if n == 0:
        return free, 0
    delta = b - a
    length = np.linalg.norm(delta, axis=1)
    direction = delta / np.where(length > 0, length, 1.0)[:, None]
    goal_t = np.maximum(_stop_distance(length, end_radius, 1.0), 0.0)
    t = np.zeros(n)
    in_box = (
        np.all(a >= lower, axis=1)
        & np.all(a <= upper, axis=1)
        & np.all(b >= lower, axis=1)
        & np.all(b <= upper, axis=1)
    )
    active = np.flatnonzero(in_box)  # convex box: end points inside => segment inside
    m = _margin(field, margin)
    if start_value is not None:
        start_value = np.asarray(start_value, dtype=float).reshape(-1)
        if start_value.shape != (n,):
            raise ValueError(f"start_value must have shape ({n},), got {start_value.shape}")
    tracer = getattr(field, "trace_segments", None)  # a compiled form of the loop below
    if tracer is not None and active.size:
        if start_value is None:
            out = tracer(a, direction, goal_t, active, m, eps, max_steps)
        else:
            out = tracer(a, direction, goal_t, active, m, eps, max_steps, start_value=start_value)
        if out is not None:
            return out
    n_evals = 0
    for step in range(max_steps):
        if active.size == 0:
            break
        if step == 0 and start_value is not None:
            r = start_value[active] - m
        else:
            p = a[active] + t[active, None] * direction[active]
            r = np.asarray(field(p), dtype=float) - m
            n_evals += len(active)
        blocked = r < eps
        reached = ~blocked & (goal_t[active] - t[active] <= r)
        free[active[reached]] = True
        keep = ~(blocked | reached)
        active = active[keep]
        t[active] += r[keep]
    if active.size:
        logger.debug("sphere tracing: %d segments hit max_steps=%d", active.size, max_steps)
    return free, n_evals


def segment_free(
    field: DistanceField,
    a: np.ndarray,
    b: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
    margin: float | None = None,
    eps: float = 1e-4,
    max_steps: int = 2000,
) -> tuple[bool, int]:
    """Prove the straight segment ``a -> b`` free by sphere tracing.

    Args:
        field: the signed distance field.
        a: (D,) segment start.
        b: (D,) segment end.
        lower: (D,) lower joint limits.
        upper: (D,) upper joint limits.
        margin: safety margin; ``field.margin`` if None.
        eps: fail once ``field - margin`` drops below ``eps``.
        max_steps: fail after this many steps.

    Returns:
        ``(free, n_evals)``: whether the segment is proven free, and field evaluations used.
    """
    free, n_evals = segments_free(
        field,
        np.asarray(a, dtype=float).reshape(1, -1),
        np.asarray(b, dtype=float).reshape(1, -1),
        lower,
        upper,
        margin,
        eps,
        max_steps,
    )
    return bool(free[0]), n_evals


def trace_chains(
    field: DistanceField,
    a: np.ndarray,
    b: np.ndarray,
    margin: float | None = None,
    step_fraction: float = 0.9,
    eps: float = 1e-4,
    max_balls: int = 64,
    end_radius: np.ndarray | None = None,
    start_radius: np.ndarray | None = None,
) -> list[tuple[np.ndarray, np.ndarray] | None]:
    """Cover straight segments with chains of overlapping free balls (sphere tracing).

    From ``p_0 = a`` the chain steps ``p_{j+1} = p_j + step_fraction * r_j * u`` toward
    ``b`` with ``r_j = field(p_j) - margin``; since ``p_{j+1}`` lies strictly inside
    ``B(p_j, r_j)``, consecutive balls overlap with a lens of positive volume, so the chain
    is a corridor for the Appendix E program. The joint-limit box is not part of the radii:
    the corridor program constrains its points to the box (convex, and the segment lies in
    it). Vectorised over segments, one field call per step; a field with a
    ``trace_chains`` method (the learned field) runs the same loop compiled in one call.

    Args:
        field: the signed distance field.
        a, b: (S, D) segment ends.
        margin: safety margin; ``field.margin`` if None.
        step_fraction: step as a fraction of the local radius, in (0, 1).
        eps: a chain fails where the radius drops below ``eps``.
        max_balls: a chain fails if it needs more balls (including the one at ``a``).
        end_radius: optional (S,) radii of free balls centred at ``b`` (roadmap balls): a
            chain may end once its last ball overlaps that ball by at least half of the
            end radius (``|p - b| <= r + end_radius / 2``), instead of containing ``b``.
        start_radius: optional (S,) radii of the balls already at ``a`` (e.g. a roadmap ball
            limited by the joint box): the first ball's radius is capped by it, so the
            second ball overlaps that ball.

    Returns:
        Per segment ``(centres (k, D), radii (k,))`` with ``centres[0] = a`` and ``b`` inside
        the last ball (or, with ``end_radius``, the last ball overlapping the end ball), or
        None where the segment could not be covered.
    """
    if not 0.0 < step_fraction < 1.0:
        raise ValueError(f"step_fraction must be in (0, 1), got {step_fraction}")
    a = np.atleast_2d(np.asarray(a, dtype=float))
    b = np.atleast_2d(np.asarray(b, dtype=float))
    m = _margin(field, margin)
    n = len(a)
    delta = b - a
    length = np.linalg.norm(delta, axis=1)
    u = delta / np.where(length > 0, length, 1.0)[:, None]
    goal_t = _stop_distance(length, end_radius, 0.5)
    tracer = getattr(field, "trace_chains", None)  # a compiled form of the loop below
    if tracer is not None and n:
        out = tracer(a, u, goal_t, start_radius, m, step_fraction, eps, max_balls)
        if out is not None:
            return out
    t = np.zeros(n)
    pts: list[list[np.ndarray]] = [[] for _ in range(n)]
    rads: list[list[float]] = [[] for _ in range(n)]
    active = np.arange(n)
    ok = np.zeros(n, dtype=bool)
    first = True
    for _ in range(max_balls):
        if active.size == 0:
            break
        p = a[active] + t[active, None] * u[active]
        r = np.asarray(field(p), dtype=float) - m
        if first and start_radius is not None:
            r = np.minimum(r, np.asarray(start_radius, dtype=float).reshape(-1)[active])
        first = False
        good = r > eps
        for k, i in enumerate(active):
            if good[k]:
                pts[i].append(p[k])
                rads[i].append(float(r[k]))
        reached = good & (t[active] + r > goal_t[active])
        ok[active[reached]] = True
        t[active] += step_fraction * np.where(good, r, 0.0)
        active = active[good & ~reached]
    return [
        (np.asarray(pts[i]), np.asarray(rads[i])) if ok[i] else None for i in range(n)
    ]
