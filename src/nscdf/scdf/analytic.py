"""Analytic C-space obstacles with known exact signed distances.

These stand in for a robot and its collision checker when testing the numerical SCDF and
the dataset pipeline: the obstacle is defined directly in C-space, so the exact signed
configuration distance is known in closed form. The classes are picklable (plain
attributes), so their bound methods can be handed to a process pool.

* :class:`BallCObstacle`: ``g = (c_1..c_D, r)``, the region ``|q - c| <= r``.
* :class:`BoxCObstacle`: ``g = (c_1..c_D, d_1..d_D)``, the axis-aligned box with centre
  ``c`` and full edge lengths ``d``.
* :class:`NoCObstacle`: never in collision (a degenerate case).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass

import numpy as np

from nscdf.scdf.numerical import grid_points, validate_box

__all__ = ["BallCObstacle", "BoxCObstacle", "NoCObstacle"]


@dataclass
class _Base(ABC):
    """Common part: the C-space box and the labelling grid size.

    Attributes:
        lower: (D,) lower limits.
        upper: (D,) upper limits.
        n: grid points per axis used by :meth:`label_grid`.
    """

    lower: np.ndarray
    upper: np.ndarray
    n: int = 32

    def __post_init__(self) -> None:
        self.lower, self.upper = validate_box(self.lower, self.upper)

    @property
    def dim(self) -> int:
        """Configuration dimension D."""
        return int(self.lower.size)

    def label_points(self, q: np.ndarray, g: np.ndarray) -> np.ndarray:
        """(B, D), (G,) -> (B,) bool, True = in collision."""
        return self.exact(q, g) <= 0.0

    def label_grid(self, g: np.ndarray) -> np.ndarray:
        """(G,) -> bool (n,)*D verdicts on the grid."""
        pts = grid_points(self.lower, self.upper, self.n)
        return self.label_points(pts, g).reshape((self.n,) * self.dim)

    @abstractmethod
    def exact(self, q: np.ndarray, g: np.ndarray) -> np.ndarray:
        """(B, D), (G,) -> (B,) exact signed distance, negative inside (each C-obstacle
        kind defines it; ``_Base`` itself cannot be instantiated)."""


@dataclass
class BallCObstacle(_Base):
    """Euclidean ball in C-space, ``g = (c, r)`` of length D + 1."""

    def exact(self, q: np.ndarray, g: np.ndarray) -> np.ndarray:
        """(B, D), (D+1,) -> (B,) ``|q - c| - r``."""
        q = np.asarray(q, dtype=np.float64)
        return np.linalg.norm(q - g[: self.dim], axis=1) - g[self.dim]

    def sample_obstacles(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """(n, D+1) random balls: centre uniform in the box, radius 5-30 % of the span."""
        span = float(np.min(self.upper - self.lower))
        c = rng.uniform(self.lower, self.upper, size=(n, self.dim))
        r = rng.uniform(0.05 * span, 0.3 * span, size=(n, 1))
        return np.concatenate([c, r], axis=1)


@dataclass
class BoxCObstacle(_Base):
    """Axis-aligned box in C-space, ``g = (c, d)`` of length 2 D (d = full edge lengths)."""

    def exact(self, q: np.ndarray, g: np.ndarray) -> np.ndarray:
        """(B, D), (2D,) -> (B,) exact box signed distance."""
        q = np.asarray(q, dtype=np.float64)
        c, half = g[: self.dim], 0.5 * g[self.dim :]
        e = np.abs(q - c) - half
        outside = np.linalg.norm(np.maximum(e, 0.0), axis=1)
        inside = np.minimum(e.max(axis=1), 0.0)
        return outside + inside


@dataclass
class NoCObstacle(_Base):
    """Never in collision; ``g`` is ignored (may be empty)."""

    def exact(self, q: np.ndarray, g: np.ndarray) -> np.ndarray:
        """(B, D), (G,) -> (B,) ``+inf``."""
        return np.full(np.asarray(q).shape[0], np.inf)
