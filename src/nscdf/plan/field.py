"""The signed distance field interface the planners are written against.

Any object with this shape works: the learned field of :mod:`nscdf.learn`, or an
analytic one (see :class:`nscdf.plan.analytic.SphereWorldField` for tests).
Configurations are in planned coordinates, batch first: ``q`` has shape ``(B, D)``.
Positive values mean free; the value is a lower-bound-like estimate of the
Euclidean C-space distance to the nearest obstacle boundary (paper eq. 3).
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np


@runtime_checkable
class DistanceField(Protocol):
    """Signed configuration distance field, combined by min over components (paper eq. 4).

    Attributes:
        dim: configuration dimension D.
        margin: safety margin delta; the collision-free ball around ``c`` has radius
            ``field(c) - margin`` (0 for exact fields).
    """

    dim: int
    margin: float

    def __call__(self, q: np.ndarray) -> np.ndarray:
        """(B, D) -> (B,) combined signed distance."""
        ...

    def value_and_grad(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(B, D) -> ((B,), (B, D)): combined value and its gradient (of the minimising component)."""
        ...

    def components(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(B, D) -> ((B, M), (B, M, D)): value and gradient of each of the M components
        (one per obstacle, plus self-collision)."""
        ...
