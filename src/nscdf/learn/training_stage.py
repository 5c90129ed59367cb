"""Library side of the `train` stage: one (system, family) at a time (generation:
:mod:`nscdf.scdf.generation`).

The stage script parses params and calls :func:`train_family` with plain arguments
(:func:`train_settings` maps a loaded config to them); nothing here reads a config file.
"""

from __future__ import annotations

import logging
import time
from pathlib import Path

import numpy as np
import torch

from nscdf.io import atomic_write_json
from nscdf.learn.field import calibrate_margin
from nscdf.learn.margin import CENTRES, MarginCalibration
from nscdf.learn.model import save_model
from nscdf.learn.train import split_by_obstacle, train_model
from nscdf.scdf.dataset import load_dataset
from nscdf.scdf.labelling import family_space
from nscdf.systems import get

__all__ = ["calibration_entry", "held_out_margin", "train_family", "train_settings"]

log = logging.getLogger(__name__)


def train_settings(cfg, family: str, system_id: str | None = None) -> dict:
    """Keyword arguments of :func:`train_family` for ``family`` from a loaded params config
    (``train`` section and ``scales.<scale>.train``): self-collision networks take
    ``hidden_self``, ``overestimate_weight_self`` and ``max_epochs_self`` where given, the
    obstacle networks ``hidden``, ``overestimate_weight`` and ``max_epochs``; the obstacle
    network of ``system_id`` takes its input features from ``train.features.<system>``
    (default ``raw``; self-collision networks are always raw)."""
    t = cfg.train
    scale = cfg.scales[cfg.scale].train
    self_net = family == "self"
    feats = t.get("features") or {}
    return {
        "features": "raw" if self_net or system_id is None else str(feats.get(system_id, "raw")),
        "hidden": int(t.hidden_self if self_net else t.hidden),
        "lr": float(t.lr),
        "batch_size": int(t.batch_size),
        "max_epochs": int(scale.get("max_epochs_self", scale.max_epochs) if self_net
                          else scale.max_epochs),
        "patience": int(t.patience),
        "seed": int(cfg.seed),
        "test_fraction": float(t.test_fraction),
        "confidence": float(t.margin_confidence),
        "margin_centres": str(t.get("margin_centres", "all")),
        "device": t.device or None,
        "num_threads": int(t.num_threads) if t.num_threads else None,
        "truncate": float(t.truncate) if t.truncate else None,
        "overestimate_weight": float(t.get("overestimate_weight_self", t.overestimate_weight)
                                     if self_net else t.overestimate_weight),
    }


def base_yaw_sign(system) -> float:
    """+1 when increasing planned joint 0 turns the tool counter-clockwise about the vertical
    axis through the origin (seen from above), -1 when clockwise (the ``yaw_sign`` of the
    ``base_yaw`` features), measured by forward kinematics at the middle of the limits."""
    q = (system.lower + system.upper) / 2
    q2 = q.copy()
    q2[0] += 0.05
    p = system.tool_pose(np.stack([q, q2]))[:, :3, 3]
    turn = np.angle(np.exp(1j * (np.arctan2(p[1, 1], p[1, 0]) - np.arctan2(p[0, 1], p[0, 0]))))
    if abs(turn) < 1e-3:
        raise ValueError(f"joint 0 of {system.id} does not turn the tool about the vertical axis")
    return 1.0 if turn > 0 else -1.0


def held_out_margin(model, df, dof: int, n_geom: int, test_fraction: float, seed: int,
                    confidence: float, centres: str = "all") -> MarginCalibration:
    """The margin of a trained network (:func:`~nscdf.learn.margin.calibrate_margin`) on the
    held-out obstacles of its dataset ``df`` (the split of training: same ``test_fraction``
    and ``seed``), on the uniformly drawn rows only (the guarantee is for uniformly random
    configurations; near-boundary rows are left out). ``df["sdf"]`` is the training truth
    (truncated as in training)."""
    _, test_rows = split_by_obstacle(df["obstacle_id"].to_numpy(), test_fraction, seed)
    test = df.iloc[test_rows]
    if "near_boundary" in test.columns:
        test = test[~test["near_boundary"].to_numpy(dtype=bool)]
    cols = [f"q{j}" for j in range(dof)] + [f"g{j}" for j in range(n_geom)]
    x = torch.as_tensor(np.ascontiguousarray(test[cols].to_numpy(np.float32)).copy())
    with torch.no_grad():
        pred = np.concatenate([model(x[i : i + 65536]).numpy().ravel() for i in range(0, len(x), 65536)])
    return calibrate_margin(pred, test["sdf"].to_numpy(), test["in_collision"].to_numpy(), confidence,
                            centres=centres)


def calibration_entry(cal: MarginCalibration) -> dict:
    """The card's ``margin_calibration`` entry (JSON numbers and strings)."""
    return {k: float(v) if isinstance(v, (float, np.floating)) else v
            for k, v in vars(cal).items()}


def train_family(system_id: str, family: str, data_dir: Path, model_path: Path, history_path: Path,
                 hidden: int, lr: float, batch_size: int, max_epochs: int, patience: int, seed: int,
                 test_fraction: float = 0.1, confidence: float = 0.999, device: str | None = None,
                 num_threads: int | None = None, truncate: float | None = None,
                 overestimate_weight: float = 1.0, features: str = "raw",
                 margin_centres: str = "all") -> dict:
    """Train the nSCDF of one (system, family), calibrate its margin, save it.

    Writes ``model_path`` (safetensors + JSON card with the calibrated ``margin``) and
    ``history_path`` (per-epoch train/test losses, for ``dvc plots``).

    With ``truncate``, targets are ``min(sdf, truncate)``: the truncated SCDF is still
    1-Lipschitz and never above the true distance, so balls built from it stay safe, while
    the loss concentrates where accuracy matters (near obstacles); the margin is calibrated
    against the same truncated truth. ``features`` picks the network's input features
    (:class:`~nscdf.learn.model.SCDFNet`; ``base_yaw`` measures the joint's turning
    direction with :func:`base_yaw_sign`). ``margin_centres`` picks the configurations the
    margin's guarantee covers (:func:`~nscdf.learn.margin.calibrate_margin`).
    """
    s = get(system_id)
    if margin_centres not in CENTRES:  # before hours of training, not after
        raise ValueError(f"train.margin_centres must be one of {CENTRES}, got {margin_centres!r}")
    df = load_dataset(data_dir)
    if truncate is not None and truncate > 0:
        df["sdf"] = np.minimum(df["sdf"].to_numpy(), np.float32(truncate))
    n_geom = 0 if family == "self" else s.geom_dim
    space = family_space(system_id, family)  # mr self: one robot's two coordinates
    t0 = time.perf_counter()
    logged = {"last": 0.0}

    def progress(epoch: int, train_loss: float, test_loss: float, *rest) -> None:
        now = time.perf_counter()
        if now - logged["last"] > 10 or epoch == 0:
            logged["last"] = now
            log.info("%s/%s epoch %d train %.5f test %.5f", system_id, family, epoch, train_loss, test_loss)

    model, hist = train_model(
        df, dof=space.dof, n_geom=n_geom, hidden=hidden, lr=lr, batch_size=batch_size,
        max_epochs=max_epochs, patience=patience, seed=seed, device=device,
        test_fraction=test_fraction, progress=progress, num_threads=num_threads,
        overestimate_weight=overestimate_weight, features=features,
        yaw_sign=base_yaw_sign(s) if features == "base_yaw" else 1.0, groups=space.groups,
    )
    model = model.cpu().eval()
    cal = held_out_margin(model, df, space.dof, n_geom, test_fraction, seed, confidence, margin_centres)
    card = {
        "system": system_id,
        "family": family,
        **hist.card(),
        "margin": float(cal.margin),
        "margin_calibration": calibration_entry(cal),
        "lr": lr,
        "batch_size": batch_size,
        "patience": patience,
        "seed": seed,
        "test_fraction": test_fraction,
        "dataset_rows": len(df),
        "truncate": truncate,
        "overestimate_weight": overestimate_weight,
        "features": features,
        "wall_time_s": time.perf_counter() - t0,
    }
    save_model(model_path, model, card)
    atomic_write_json(history_path, {
        "system": system_id, "family": family,
        "epochs": [{"epoch": i, "train_loss": a, "test_loss": b}
                   for i, (a, b) in enumerate(zip(hist.train_loss, hist.test_loss))],
        "best_epoch": hist.best_epoch, "margin": float(cal.margin),
    })
    log.info("%s/%s: %d epochs, best test loss %.5f, margin %.4f", system_id, family, hist.epochs,
             card["test_loss"], cal.margin)
    return card
