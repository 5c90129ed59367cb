"""Calibration of the safety margin of a learned field (split-conformal, see
:func:`calibrate_margin`). Kept apart from the field's evaluation code: training calibrates
the margin, planners only read it from the model card.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np

__all__ = ["CENTRES", "MarginCalibration", "calibrate_margin"]

logger = logging.getLogger(__name__)

CENTRES = ("all", "free")  # which held-out configurations count as ball centres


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
        violation_rate: fraction of the samples used whose ball is unsafe at this margin.
        centres: ``"all"`` or ``"free"`` (see :func:`calibrate_margin`).
        n_colliding: colliding held-out samples used (0 for ``centres="free"``).
        colliding_above_margin: fraction of all colliding held-out samples with
            ``psi >= margin`` (read as free with the margin: one minus the sample recall).
    """

    margin: float
    confidence: float
    n_free: int
    rank: int
    exact_guarantee: bool
    violation_rate: float
    centres: str = "all"
    n_colliding: int = 0
    colliding_above_margin: float | None = None


def calibrate_margin(
    predicted: np.ndarray,
    true_sdf: np.ndarray,
    in_collision: np.ndarray,
    confidence: float = 0.999,
    centres: str = "all",
) -> MarginCalibration:
    """Smallest margin delta such that the ball ``B(c) = {q : |q - c| <= psi(c) - delta}``
    is collision-free w.p. >= ``confidence``.

    ``B(c)`` is collision-free if its radius does not exceed the true clearance (the
    numerical SCDF is taken as the truth). With ``centres="all"`` (default) ``c`` is any
    held-out configuration, as for a planner, which places a ball wherever
    ``psi(c) > delta`` without knowing whether ``c`` is free: the error is
    ``e = psi(c) - SCDF(c)`` for a free ``c`` and ``e = psi(c)`` for a colliding one (its
    ball is unsafe as soon as its radius is positive), so the guarantee also bounds the
    colliding configurations the field reads as free with the margin. ``centres="free"``
    is the paper's statement, over free configurations only. Delta is the split-conformal
    quantile of the errors: the ``k = ceil(p (n + 1))``-th smallest. For a new
    exchangeable sample, ``P(e <= delta) >= p`` holds distribution-free. If
    ``n < p / (1 - p)`` (fewer than 999 samples for p = 0.999) that rank does not exist;
    the maximum error is returned and ``exact_guarantee`` is False (logged as a warning).
    Negative quantiles are clipped to 0 (the field is already conservative).

    Args:
        predicted: (S,) field values at held-out configurations.
        true_sdf: (S,) numerical SCDF at the same configurations.
        in_collision: (S,) exact verdicts.
        confidence: p in (0, 1).
        centres: ``"all"`` or ``"free"``.

    Returns:
        A :class:`MarginCalibration`.

    Raises:
        ValueError: on shape mismatch, NaN, an unknown ``centres``, or no free sample.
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
    if centres not in CENTRES:
        raise ValueError(f"centres must be one of {CENTRES}, got {centres!r}")
    n_free = int((~coll).sum())
    if n_free == 0:
        raise ValueError("no free held-out samples to calibrate the margin on")
    if centres == "all":
        err = np.sort(np.where(coll, pred, pred - true))
    else:
        err = np.sort(pred[~coll] - true[~coll])
    n = err.size
    rank = math.ceil(confidence * (n + 1))
    exact = rank <= n
    if not exact:
        logger.warning("only %d held-out samples: too few for a %.4f guarantee; using the max",
                       n, confidence)
        rank = n
    margin = max(0.0, float(err[rank - 1]))
    viol = float(np.mean(err > margin))
    above = float(np.mean(pred[coll] >= margin)) if coll.any() else None
    return MarginCalibration(margin, confidence, n_free, rank, exact, viol, centres,
                             int(coll.sum()) if centres == "all" else 0, above)
