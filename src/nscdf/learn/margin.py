"""Calibration of the safety margin of a learned field (split-conformal, see
:func:`calibrate_margin`). Kept apart from the field's evaluation code: training calibrates
the margin, planners only read it from the model card.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np

__all__ = ["MarginCalibration", "calibrate_margin"]

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class MarginCalibration:
    """Result of :func:`calibrate_margin`.

    Attributes:
        margin: the calibrated delta (>= 0).
        confidence: requested probability p.
        n_free: free held-out samples used.
        rank: 1-based order statistic used (``ceil(p (n + 1))``, capped at n).
        exact_guarantee: False if n was too small for the distribution-free bound
            (then the sample maximum is returned).
        violation_rate: fraction of free samples with ``pred - margin > true``.
    """

    margin: float
    confidence: float
    n_free: int
    rank: int
    exact_guarantee: bool
    violation_rate: float


def calibrate_margin(
    predicted: np.ndarray,
    true_sdf: np.ndarray,
    in_collision: np.ndarray,
    confidence: float = 0.999,
) -> MarginCalibration:
    """Smallest margin delta with ``psi(c) - delta <= SCDF(c)`` w.p. >= ``confidence``.

    The ball ``{q : |q - c| <= psi(c) - delta}`` around a free configuration ``c`` is
    collision-free if its radius does not exceed the true clearance ``SCDF(c)`` (the
    numerical SCDF is taken as the truth). On the free held-out samples the
    over-estimation errors ``e_i = psi(c_i) - SCDF(c_i)`` are computed and delta is the
    split-conformal quantile: the ``k = ceil(p (n + 1))``-th smallest error. For a new
    exchangeable free sample, ``P(e <= delta) >= p`` holds distribution-free. If
    ``n < p / (1 - p)`` (fewer than 999 samples for p = 0.999) that rank does not exist;
    the maximum error is returned and ``exact_guarantee`` is False (logged as a warning).
    Negative quantiles are clipped to 0 (the field is already conservative).

    Args:
        predicted: (S,) field values at held-out configurations.
        true_sdf: (S,) numerical SCDF at the same configurations.
        in_collision: (S,) exact verdicts; only free samples are used.
        confidence: p in (0, 1).

    Returns:
        A :class:`MarginCalibration`.

    Raises:
        ValueError: on shape mismatch, NaN, or no free sample.
    """
    pred = np.asarray(predicted, dtype=np.float64)
    true = np.asarray(true_sdf, dtype=np.float64)
    coll = np.asarray(in_collision, dtype=bool)
    if pred.ndim != 1 or true.shape != pred.shape or coll.shape != pred.shape:
        raise ValueError(f"predicted, true_sdf and in_collision must all be (S,), got "
                         f"{pred.shape}, {true.shape}, {coll.shape}")
    if not (np.all(np.isfinite(pred)) and np.all(np.isfinite(true))):
        raise ValueError("predicted or true_sdf contains NaN or inf")
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"confidence must be in (0, 1), got {confidence}")
    err = np.sort(pred[~coll] - true[~coll])
    n = err.size
    if n == 0:
        raise ValueError("no free held-out samples to calibrate the margin on")
    rank = math.ceil(confidence * (n + 1))
    exact = rank <= n
    if not exact:
        logger.warning("only %d free samples: too few for a %.4f guarantee; using the max",
                       n, confidence)
        rank = n
    margin = max(0.0, float(err[rank - 1]))
    viol = float(np.mean(err > margin))
    return MarginCalibration(margin, confidence, n, rank, exact, viol)
