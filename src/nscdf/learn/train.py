"""Supervised training of an nSCDF network (paper Appendix C).

MSE loss, Adam, a 90/10 split *by obstacle id* (the test loss measures unseen obstacles),
early stopping after ``patience`` epochs without test-loss improvement, and the weights
of the best test epoch are kept. Input normalisation (mean/std) is computed on the
training split only. With a fixed seed the result is deterministic on the CPU.

Example:
    >>> model, hist = train_model(df, dof=3, n_geom=4, max_epochs=50)  # doctest: +SKIP
    >>> save_model("sc3/sphere.safetensors", model, hist.card())       # doctest: +SKIP
"""

from __future__ import annotations

import copy
import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import pandas as pd
import torch

from nscdf.learn.model import OBSTACLE_HIDDEN, SELF_HIDDEN, SCDFNet

__all__ = ["TrainHistory", "dataset_arrays", "split_by_obstacle", "train_model"]

logger = logging.getLogger(__name__)

ProgressCallback = Callable[[int, float, float], None]
"""``progress(epoch, train_loss, test_loss)`` called after every epoch."""


@dataclass
class TrainHistory:
    """Per-epoch losses and the outcome of training.

    Attributes:
        train_loss: mean training MSE of each epoch (over its mini-batches).
        test_loss: test MSE after each epoch.
        best_epoch: 0-based epoch whose weights were kept.
        stopped_early: True if early stopping ended training before ``max_epochs``.
        n_train: training samples.
        n_test: test samples.
        train_time_s: wall time.
    """

    train_loss: list[float] = field(default_factory=list)
    test_loss: list[float] = field(default_factory=list)
    best_epoch: int = -1
    stopped_early: bool = False
    n_train: int = 0
    n_test: int = 0
    train_time_s: float = 0.0

    @property
    def epochs(self) -> int:
        """Epochs run."""
        return len(self.train_loss)

    def card(self) -> dict:
        """Entries for the model card (losses of the kept epoch, epochs, sizes)."""
        b = self.best_epoch
        return {
            "train_loss": self.train_loss[b] if b >= 0 else None,
            "test_loss": self.test_loss[b] if b >= 0 else None,
            "best_epoch": b,
            "epochs": self.epochs,
            "stopped_early": self.stopped_early,
            "n_train": self.n_train,
            "n_test": self.n_test,
            "train_time_s": self.train_time_s,
        }


def dataset_arrays(
    df: pd.DataFrame, dof: int, n_geom: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Extract training arrays from a dataset DataFrame.

    Args:
        df: rows with ``obstacle_id``, ``q0..q{D-1}``, ``g0..g{G-1}``, ``sdf``.
        dof: D.
        n_geom: G.

    Returns:
        ``(obstacle_id (N,) int64, x (N, D+G) float32, y (N,) float32)``.
    """
    cols = [f"q{j}" for j in range(dof)] + [f"g{j}" for j in range(n_geom)]
    missing = [c for c in ["obstacle_id", *cols, "sdf"] if c not in df.columns]
    if missing:
        raise ValueError(f"dataset is missing columns {missing}")
    x = df[cols].to_numpy(dtype=np.float32)
    return df["obstacle_id"].to_numpy(np.int64), x, df["sdf"].to_numpy(np.float32)


def split_by_obstacle(
    obstacle_id: np.ndarray, test_fraction: float, seed: int
) -> tuple[np.ndarray, np.ndarray]:
    """Row indices of a train/test split by obstacle id.

    A random ``test_fraction`` of the distinct ids (at least one) goes to the test set.
    With a single id (e.g. a self-collision set generated as one group) rows are split
    at random instead, which is logged.

    Args:
        obstacle_id: (N,) ids.
        test_fraction: fraction of ids (or rows) for testing, in (0, 1).
        seed: split seed.

    Returns:
        ``(train_rows, test_rows)`` sorted int64 index arrays.
    """
    if not 0.0 < test_fraction < 1.0:
        raise ValueError(f"test_fraction must be in (0, 1), got {test_fraction}")
    rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(1,)))
    ids = np.unique(obstacle_id)
    if ids.size < 2:
        logger.warning("only one obstacle id: splitting rows at random instead of by obstacle")
        perm = rng.permutation(obstacle_id.size)
        n_test = max(1, round(test_fraction * obstacle_id.size))
        return np.sort(perm[n_test:]), np.sort(perm[:n_test])
    n_test = max(1, round(test_fraction * ids.size))
    test_ids = rng.permutation(ids)[:n_test]
    is_test = np.isin(obstacle_id, test_ids)
    return np.nonzero(~is_test)[0], np.nonzero(is_test)[0]


def _loss(pred: torch.Tensor, y: torch.Tensor, overestimate_weight: float) -> torch.Tensor:
    """MSE (paper App. C); with ``overestimate_weight`` w > 1, squared errors where the
    network over-estimates the distance (pred > y: balls that would be too large) count w
    times, which makes the field conservative and shrinks the calibrated margin."""
    r = pred - y
    if overestimate_weight == 1.0:
        return (r * r).mean()
    w = torch.where(r > 0, overestimate_weight, 1.0)
    return (w * r * r).mean()


def _mse(model: SCDFNet, x: torch.Tensor, y: torch.Tensor, chunk: int = 1 << 16) -> float:
    model.eval()
    total = 0.0
    with torch.no_grad():
        for s in range(0, x.shape[0], chunk):
            d = model(x[s : s + chunk]) - y[s : s + chunk]
            total += float(torch.sum(d * d))
    return total / max(1, x.shape[0])


def train_model(
    data: pd.DataFrame | tuple[np.ndarray, np.ndarray, np.ndarray],
    dof: int,
    n_geom: int,
    hidden: int | None = None,
    lr: float = 1e-3,
    batch_size: int = 4096,
    max_epochs: int = 1000,
    patience: int = 30,
    seed: int = 0,
    device: str | None = None,
    test_fraction: float = 0.1,
    progress: ProgressCallback | None = None,
    num_threads: int | None = None,
    overestimate_weight: float = 1.0,
    features: str = "raw",
    yaw_sign: float = 1.0,
    groups: tuple[tuple[int, ...], ...] | None = None,
) -> tuple[SCDFNet, TrainHistory]:
    """Train an nSCDF network with early stopping.

    Args:
        data: a dataset DataFrame, or ``(obstacle_id (N,), x (N, D+G), y (N,))``.
        dof: configuration dimension D.
        n_geom: obstacle vector length G (0 for self-collision).
        hidden: hidden width; default 128 for obstacles and 32 for self-collision.
        lr: Adam learning rate.
        batch_size: mini-batch size.
        max_epochs: epoch limit.
        patience: stop after this many epochs without test-loss improvement.
        seed: seeds the weight init (``torch.manual_seed``), shuffling and the split.
        device: torch device; default ``cuda`` if available, else ``cpu``.
        test_fraction: fraction of obstacles held out.
        progress: called as ``progress(epoch, train_loss, test_loss)`` after each epoch.
        num_threads: torch intra-op threads for training (restored afterwards).
        overestimate_weight: squared errors where the net over-estimates count this often.
        features, yaw_sign: the network's input features (:class:`SCDFNet`).
        groups: the system coordinate groups a self-collision network is applied to
            (:class:`SCDFNet`; ``System.self_groups``), or None.

    Returns:
        ``(model, history)``: the model with the best test-epoch weights, on the CPU and
        in eval mode, and the per-epoch history.

    Raises:
        ValueError: on wrong shapes, NaN in the data, or invalid hyper-parameters.
    """
    if isinstance(data, pd.DataFrame):
        ids, x, y = dataset_arrays(data, dof, n_geom)
    else:
        ids, x, y = (np.asarray(a) for a in data)
        x = x.astype(np.float32, copy=False)
        y = y.astype(np.float32, copy=False)
    n_in = dof + n_geom
    if x.ndim != 2 or x.shape[1] != n_in:
        raise ValueError(f"x must have shape (N, {n_in}) for dof={dof}, n_geom={n_geom}, "
                         f"got {x.shape}")
    if y.shape != (x.shape[0],) or ids.shape != (x.shape[0],):
        raise ValueError(f"obstacle_id and y must have shape ({x.shape[0]},), "
                         f"got {ids.shape} and {y.shape}")
    if not (np.all(np.isfinite(x)) and np.all(np.isfinite(y))):
        raise ValueError("training data contains NaN or inf")
    if not overestimate_weight >= 1.0:
        raise ValueError(f"overestimate_weight must be >= 1, got {overestimate_weight}")
    if batch_size < 1 or max_epochs < 1 or patience < 1 or lr <= 0:
        raise ValueError("batch_size, max_epochs and patience must be >= 1 and lr > 0")
    hidden = hidden or (OBSTACLE_HIDDEN if n_geom > 0 else SELF_HIDDEN)
    device = device or ("cuda" if torch.cuda.is_available() else "cpu")

    old_threads = torch.get_num_threads()
    if num_threads:
        torch.set_num_threads(num_threads)
    t0 = time.perf_counter()
    try:
        tr, te = split_by_obstacle(ids, test_fraction, seed)
        torch.manual_seed(seed)
        model = SCDFNet(dof, n_geom, hidden, features=features, yaw_sign=yaw_sign,
                        groups=groups)
        f_tr = model.feature_array(x[tr])  # normalisation of the network's features
        model.set_normalisation(f_tr.mean(axis=0), f_tr.std(axis=0))
        del f_tr
        model = model.to(device)
        opt = torch.optim.Adam(model.parameters(), lr=lr)
        x_tr = torch.as_tensor(x[tr], device=device)
        y_tr = torch.as_tensor(y[tr], device=device)
        x_te = torch.as_tensor(x[te], device=device)
        y_te = torch.as_tensor(y[te], device=device)
        gen = torch.Generator().manual_seed(seed)
        hist = TrainHistory(n_train=int(tr.size), n_test=int(te.size))
        best = float("inf")
        best_state = copy.deepcopy(model.state_dict())
        since_best = 0
        n = x_tr.shape[0]
        for epoch in range(max_epochs):
            model.train()
            perm = torch.randperm(n, generator=gen).to(device)
            total = 0.0
            for s in range(0, n, batch_size):
                idx = perm[s : s + batch_size]
                loss = _loss(model(x_tr[idx]), y_tr[idx], overestimate_weight)
                opt.zero_grad(set_to_none=True)
                loss.backward()
                opt.step()
                total += float(loss.detach()) * idx.numel()
            train_loss = total / n
            test_loss = _mse(model, x_te, y_te)
            hist.train_loss.append(train_loss)
            hist.test_loss.append(test_loss)
            if test_loss < best:
                best, since_best, hist.best_epoch = test_loss, 0, epoch
                best_state = copy.deepcopy(model.state_dict())
            else:
                since_best += 1
            if progress is not None:
                progress(epoch, train_loss, test_loss)
            logger.debug("epoch %d: train %.3e test %.3e", epoch, train_loss, test_loss)
            if since_best >= patience:
                hist.stopped_early = True
                logger.info("early stop at epoch %d (best %d, test %.3e)", epoch,
                            hist.best_epoch, best)
                break
        model.load_state_dict(best_state)
    finally:
        torch.set_num_threads(old_threads)
    hist.train_time_s = time.perf_counter() - t0
    return model.cpu().eval(), hist
