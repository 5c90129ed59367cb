"""Validation metrics of a learned field (paper Appendix C, Table "inference").

A configuration is predicted colliding if ``field(q) < threshold``, with threshold 0
(plain) or the calibrated safety margin (the "with margin" variant). With the positive
class = "in collision":

* accuracy: fraction of correct verdicts;
* recall: fraction of colliding configurations predicted colliding (TP / (TP + FN));
* precision: fraction of predicted collisions that collide (TP / (TP + FP)).

Undefined ratios (no colliding sample, or no predicted collision) are ``nan``.
"""

from __future__ import annotations

import numpy as np

__all__ = ["accuracy", "classification_metrics", "precision", "recall"]


def _inputs(predicted: np.ndarray, in_collision: np.ndarray, margin: float
            ) -> tuple[np.ndarray, np.ndarray]:
    pred = np.asarray(predicted, dtype=np.float64)
    true = np.asarray(in_collision, dtype=bool)
    if pred.ndim != 1 or true.shape != pred.shape:
        raise ValueError(f"predicted and in_collision must both be (S,), got {pred.shape} "
                         f"and {true.shape}")
    if np.isnan(pred).any():
        raise ValueError("predicted contains NaN")
    return pred < margin, true


def _ratio(num: int, den: int) -> float:
    return num / den if den else float("nan")


def accuracy(predicted: np.ndarray, in_collision: np.ndarray, margin: float = 0.0) -> float:
    """(S,) field values, (S,) exact verdicts -> fraction of correct verdicts."""
    p, t = _inputs(predicted, in_collision, margin)
    return _ratio(int(np.sum(p == t)), p.size)


def recall(predicted: np.ndarray, in_collision: np.ndarray, margin: float = 0.0) -> float:
    """(S,) field values, (S,) exact verdicts -> TP / (TP + FN)."""
    p, t = _inputs(predicted, in_collision, margin)
    return _ratio(int(np.sum(p & t)), int(np.sum(t)))


def precision(predicted: np.ndarray, in_collision: np.ndarray, margin: float = 0.0) -> float:
    """(S,) field values, (S,) exact verdicts -> TP / (TP + FP)."""
    p, t = _inputs(predicted, in_collision, margin)
    return _ratio(int(np.sum(p & t)), int(np.sum(p)))


def classification_metrics(
    predicted: np.ndarray, in_collision: np.ndarray, margin: float = 0.0
) -> dict[str, float]:
    """All three metrics and the confusion counts.

    Args:
        predicted: (S,) field values.
        in_collision: (S,) exact verdicts (True = colliding).
        margin: threshold; predicted colliding iff ``predicted < margin``.

    Returns:
        dict with ``accuracy``, ``recall``, ``precision``, ``tp``, ``fp``, ``tn``, ``fn``,
        ``n`` and ``margin``.
    """
    p, t = _inputs(predicted, in_collision, margin)
    tp, fp = int(np.sum(p & t)), int(np.sum(p & ~t))
    fn, tn = int(np.sum(~p & t)), int(np.sum(~p & ~t))
    return {
        "accuracy": _ratio(tp + tn, p.size),
        "recall": _ratio(tp, tp + fn),
        "precision": _ratio(tp, tp + fp),
        "tp": tp, "fp": fp, "tn": tn, "fn": fn, "n": int(p.size), "margin": float(margin),
    }
