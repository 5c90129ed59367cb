"""Exact configuration-space distance fields for tests and examples.

These fields satisfy the :class:`nscdf.plan.field.DistanceField` protocol with *exact*
signed distances, so planners can be checked against ground truth. Each obstacle is one
component; components are combined by min (paper eq. 4, ``eq:scdf:min``).

Example:
    >>> import numpy as np
    >>> f = SphereWorldField(np.array([[0.0, 0.0]]), np.array([0.5]))
    >>> float(f(np.array([[1.0, 0.0]]))[0])
    0.5
"""

from __future__ import annotations

import numpy as np

__all__ = ["BoxWorldField", "SphereWorldField"]


def _as_batch(q: np.ndarray, dim: int) -> np.ndarray:
    q = np.asarray(q, dtype=float)
    if q.ndim != 2 or q.shape[1] != dim:
        raise ValueError(f"expected q of shape (B, {dim}), got {q.shape}")
    return q


def _pick_min(values: np.ndarray, grads: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Combine components by min (paper eq. 4); gradient of the minimising component.

    Args:
        values: (B, M) component values.
        grads: (B, M, D) component gradients.

    Returns:
        ((B,), (B, D)) combined value and gradient.
    """
    k = np.argmin(values, axis=1)
    rows = np.arange(values.shape[0])
    return values[rows, k], grads[rows, k]


class SphereWorldField:
    """Union of C-space balls as obstacles: component i is ``|q - c_i| - r_i`` (exact).

    Args:
        centres: (M, D) obstacle centres in planned coordinates.
        radii: (M,) obstacle radii (> 0).
        margin: safety margin delta (0 for an exact field).
    """

    def __init__(self, centres: np.ndarray, radii: np.ndarray, margin: float = 0.0) -> None:
        self.centres = np.atleast_2d(np.asarray(centres, dtype=float))
        self.radii = np.asarray(radii, dtype=float).reshape(-1)
        if self.centres.shape[0] != self.radii.shape[0]:
            raise ValueError("centres (M, D) and radii (M,) disagree on M")
        if np.any(self.radii <= 0):
            raise ValueError("obstacle radii must be positive")
        self.dim = int(self.centres.shape[1])
        self.margin = float(margin)

    def components(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(B, D) -> ((B, M), (B, M, D)): signed distance and unit gradient per sphere."""
        q = _as_batch(q, self.dim)
        diff = q[:, None, :] - self.centres[None, :, :]  # (B, M, D)
        dist = np.sqrt(np.einsum("bmd,bmd->bm", diff, diff))
        safe = np.where(dist > 1e-12, dist, 1.0)
        grads = diff / safe[..., None]
        if np.any(dist <= 1e-12):  # gradient undefined at the centre: pick any unit vector
            grads[dist <= 1e-12] = np.eye(self.dim)[0]
        return dist - self.radii[None, :], grads

    def value_and_grad(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(B, D) -> ((B,), (B, D)): min over spheres and its gradient."""
        return _pick_min(*self.components(q))

    def __call__(self, q: np.ndarray) -> np.ndarray:
        """(B, D) -> (B,): min over spheres of ``|q - c_i| - r_i``."""
        q = _as_batch(q, self.dim)
        diff = q[:, None, :] - self.centres[None, :, :]
        return (np.sqrt(np.einsum("bmd,bmd->bm", diff, diff)) - self.radii[None, :]).min(axis=1)


class BoxWorldField:
    """Union of axis-aligned C-space boxes as obstacles, exact signed distance per box.

    For a box with centre ``c`` and half extents ``h`` and ``d = |q - c| - h`` (elementwise),
    the signed distance is ``|max(d, 0)| + min(max_j d_j, 0)``.

    Args:
        centres: (M, D) box centres.
        half_extents: (M, D) positive half edge lengths.
        margin: safety margin delta.
    """

    def __init__(self, centres: np.ndarray, half_extents: np.ndarray, margin: float = 0.0) -> None:
        self.centres = np.atleast_2d(np.asarray(centres, dtype=float))
        self.half_extents = np.atleast_2d(np.asarray(half_extents, dtype=float))
        if self.centres.shape != self.half_extents.shape:
            raise ValueError("centres and half_extents must both be (M, D)")
        if np.any(self.half_extents <= 0):
            raise ValueError("half extents must be positive")
        self.dim = int(self.centres.shape[1])
        self.margin = float(margin)

    def components(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(B, D) -> ((B, M), (B, M, D)): signed distance and gradient per box."""
        q = _as_batch(q, self.dim)
        rel = q[:, None, :] - self.centres[None]  # (B, M, D)
        sgn = np.where(rel >= 0, 1.0, -1.0)
        d = np.abs(rel) - self.half_extents[None]
        pos = np.maximum(d, 0.0)
        out_norm = np.sqrt(np.einsum("bmd,bmd->bm", pos, pos))
        inside = out_norm <= 0.0
        k = np.argmax(d, axis=2)  # (B, M)
        dmax = np.take_along_axis(d, k[..., None], axis=2)[..., 0]
        values = np.where(inside, np.minimum(dmax, 0.0), out_norm)
        g_out = sgn * pos / np.where(out_norm > 0, out_norm, 1.0)[..., None]
        g_in = np.zeros_like(rel)
        np.put_along_axis(g_in, k[..., None], np.take_along_axis(sgn, k[..., None], axis=2), axis=2)
        grads = np.where(inside[..., None], g_in, g_out)
        return values, grads

    def value_and_grad(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(B, D) -> ((B,), (B, D)): min over boxes and its gradient."""
        return _pick_min(*self.components(q))

    def __call__(self, q: np.ndarray) -> np.ndarray:
        """(B, D) -> (B,): min over boxes of the exact signed distance."""
        return self.components(q)[0].min(axis=1)
