"""The nSCDF network (paper Appendix C) and its safetensors persistence.

Architecture: four linear layers ``in -> H -> H -> H -> 1`` with ReLU after the first
three and no output activation; ``in = D + G`` (configuration and obstacle vector),
``H = 128`` for obstacle families and 32 for self-collision. The input is normalised by a
stored per-feature mean and standard deviation (buffers ``in_mean``/``in_std``, computed
on the training split), so the module maps raw ``concat(q, g)`` to the signed distance.

Input features (``features``): ``"raw"`` feeds ``concat(q, g)`` as is (the paper).
``"base_yaw"`` is for robots whose first planned joint turns the whole arm about the
vertical axis through the origin (the SCARAs and the IRB 1100) and obstacle vectors that
start with the centre ``(x, y, ...)``: the network sees ``q0 - s * phi`` (``phi =
atan2(y, x)``, ``s`` = ``yaw_sign``, the direction the joint turns the arm) instead of
``q0``, and ``(rho, phi)`` instead of ``(x, y)``. Turning a sphere about the axis and the
arm with it leaves the robot-obstacle geometry unchanged, so the collision boundary is a
function of ``q0 - s * phi`` (up to the joint limits); the raw network has to build that
angle from ``x`` and ``y`` itself and blurred thin C-obstacles of the first link (sc4,
quick scale: 76 % recall on one such sphere). The map is affine in ``q`` for a fixed
obstacle, so the field still folds each obstacle into first-layer offsets.

Coordinate groups (``groups``): a self-collision network of a system made of identical
robots (``System.self_groups``, mr) learns one robot over its own coordinates (``dof`` =
the group's length); ``groups`` records the system coordinates of each robot, and the
field (:class:`~nscdf.learn.field.NeuralSCDF`) takes the network's minimum over them.
``None``: the network reads the whole configuration.

Persistence: ``save_model(path.safetensors, model, card)`` writes the state dict as
safetensors (architecture in the safetensors header metadata) and a JSON card beside it
(``path.with_suffix('.json')``); ``load_model`` reads both without pickle.

Example:
    >>> net = SCDFNet(dof=3, n_geom=4, hidden=128)
    >>> net(torch.zeros(5, 7)).shape
    torch.Size([5])
"""

from __future__ import annotations

import json
import logging
import os
from pathlib import Path

import numpy as np
import torch
from safetensors.torch import load_file, save
from torch import nn

from nscdf.io import atomic_write_bytes

__all__ = [
    "FEATURES",
    "OBSTACLE_HIDDEN",
    "SELF_HIDDEN",
    "SCDFNet",
    "card_path",
    "load_model",
    "save_model",
    "update_card",
    "yaw_features",
]

logger = logging.getLogger(__name__)

OBSTACLE_HIDDEN = 128
SELF_HIDDEN = 32
_ARCH_KEY = "nscdf.architecture"
#: input feature maps (see the module notes)
FEATURES = ("raw", "base_yaw")


def yaw_features(q: np.ndarray, g: np.ndarray, yaw_sign: float) -> tuple[np.ndarray, np.ndarray]:
    """The ``"base_yaw"`` map on numpy arrays: ``(q, g) -> (q', g')`` with
    ``q'_0 = q_0 - s * phi`` and ``g' = (rho, phi, g_2, ...)``; broadcasts over leading axes."""
    phi = np.arctan2(g[..., 1], g[..., 0])
    rho = np.hypot(g[..., 0], g[..., 1])
    q2 = np.array(q, dtype=np.float64, copy=True)
    q2[..., 0] = q2[..., 0] - yaw_sign * phi
    g2 = np.array(g, dtype=np.float64, copy=True)
    g2[..., 0], g2[..., 1] = rho, phi
    return q2, g2


class SCDFNet(nn.Module):
    """MLP ``concat(q, g) -> sdf`` with input normalisation.

    Args:
        dof: configuration dimension D.
        n_geom: obstacle vector length G (0 for self-collision).
        hidden: hidden width H.
        mean: (D+G,) mean of the input features (default 0).
        std: (D+G,) standard deviation of the input features (default 1); entries below
            1e-12 are replaced by 1 (constant features).
        features: ``"raw"`` or ``"base_yaw"`` (module notes; needs G >= 2).
        yaw_sign: +1 or -1, the direction joint 0 turns the arm about the vertical axis.
        groups: coordinate groups of the system the network is applied to (module notes),
            each of length ``dof``; self-collision networks only; None: all coordinates.
    """

    def __init__(
        self,
        dof: int,
        n_geom: int,
        hidden: int,
        mean: np.ndarray | torch.Tensor | None = None,
        std: np.ndarray | torch.Tensor | None = None,
        features: str = "raw",
        yaw_sign: float = 1.0,
        groups: tuple[tuple[int, ...], ...] | list | None = None,
    ) -> None:
        super().__init__()
        if dof < 1 or n_geom < 0 or hidden < 1:
            raise ValueError(f"invalid architecture dof={dof}, n_geom={n_geom}, hidden={hidden}")
        if features not in FEATURES:
            raise ValueError(f"unknown input features {features!r}; valid: {', '.join(FEATURES)}")
        if features == "base_yaw" and n_geom < 2:
            raise ValueError("base_yaw features need an obstacle vector starting with (x, y)")
        if yaw_sign not in (1.0, -1.0):
            raise ValueError(f"yaw_sign must be +1 or -1, got {yaw_sign}")
        if groups is not None:
            groups = tuple(tuple(int(j) for j in g) for g in groups)
            flat = [j for g in groups for j in g]
            if (n_geom != 0 or not groups or any(len(g) != dof for g in groups)
                    or len(set(flat)) != len(flat) or min(flat) < 0):
                raise ValueError(f"groups must be disjoint groups of {dof} non-negative "
                                 f"coordinates of a self-collision network (n_geom = 0), got "
                                 f"{groups} with n_geom = {n_geom}")
        self.groups = groups
        self.dof = int(dof)
        self.n_geom = int(n_geom)
        self.hidden = int(hidden)
        self.features = features
        self.yaw_sign = float(yaw_sign)
        n_in = self.dof + self.n_geom
        self.net = nn.Sequential(
            nn.Linear(n_in, hidden), nn.ReLU(),
            nn.Linear(hidden, hidden), nn.ReLU(),
            nn.Linear(hidden, hidden), nn.ReLU(),
            nn.Linear(hidden, 1),
        )
        self.register_buffer("in_mean", torch.zeros(n_in))
        self.register_buffer("in_std", torch.ones(n_in))
        if mean is not None or std is not None:
            self.set_normalisation(
                np.zeros(n_in) if mean is None else mean, np.ones(n_in) if std is None else std
            )

    @property
    def n_inputs(self) -> int:
        """Input width D + G."""
        return self.dof + self.n_geom

    def set_normalisation(self, mean: np.ndarray | torch.Tensor, std: np.ndarray | torch.Tensor
                          ) -> None:
        """Set the input normalisation.

        Args:
            mean: (D+G,) per-feature mean.
            std: (D+G,) per-feature standard deviation (tiny values replaced by 1).
        """
        mean = torch.as_tensor(np.asarray(mean, dtype=np.float32))
        std = torch.as_tensor(np.asarray(std, dtype=np.float32))
        if mean.shape != (self.n_inputs,) or std.shape != (self.n_inputs,):
            raise ValueError(
                f"mean/std must have shape ({self.n_inputs},), got {tuple(mean.shape)}, "
                f"{tuple(std.shape)}"
            )
        if not (torch.isfinite(mean).all() and torch.isfinite(std).all()):
            raise ValueError("normalisation mean/std contain NaN or inf")
        std = torch.where(std < 1e-12, torch.ones_like(std), std)
        with torch.no_grad():
            self.in_mean.copy_(mean)
            self.in_std.copy_(std)

    def linear_layers(self) -> list[nn.Linear]:
        """The four linear layers in order."""
        return [m for m in self.net if isinstance(m, nn.Linear)]

    def architecture(self) -> dict[str, int | str | float]:
        """Architecture description stored with the weights."""
        arch = {"type": "mlp", "dof": self.dof, "n_geom": self.n_geom, "hidden": self.hidden,
                "n_linear": 4, "activation": "relu", "features": self.features,
                "yaw_sign": self.yaw_sign}
        if self.groups is not None:
            arch["groups"] = [list(g) for g in self.groups]
        return arch

    def feature_array(self, x: np.ndarray) -> np.ndarray:
        """(B, D+G) raw inputs -> (B, D+G) network features (numpy, float64)."""
        x = np.asarray(x, dtype=np.float64)
        if self.features == "raw":
            return x
        q, g = yaw_features(x[:, : self.dof], x[:, self.dof :], self.yaw_sign)
        return np.concatenate([q, g], axis=1)

    def featurize(self, x: torch.Tensor) -> torch.Tensor:
        """(B, D+G) raw inputs -> network features (the same map as :meth:`feature_array`)."""
        if self.features == "raw":
            return x
        d = self.dof
        gx, gy = x[:, d], x[:, d + 1]
        phi = torch.atan2(gy, gx)
        return torch.cat([
            (x[:, 0] - self.yaw_sign * phi)[:, None], x[:, 1:d],
            torch.hypot(gx, gy)[:, None], phi[:, None], x[:, d + 2 :]], dim=1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(B, D+G) raw inputs -> (B,) signed distances."""
        return self.net((self.featurize(x) - self.in_mean) / self.in_std).squeeze(-1)


def card_path(path: str | os.PathLike) -> Path:
    """The JSON card beside a ``.safetensors`` file."""
    return Path(path).with_suffix(".json")


def save_model(path: str | os.PathLike, model: SCDFNet, card: dict | None = None) -> Path:
    """Save weights as safetensors and a JSON card beside them (both atomically).

    The card holds the architecture, the input normalisation and whatever ``card``
    adds (train/test loss, epochs, margin, ...); ``margin`` defaults to 0.

    Args:
        path: destination ``*.safetensors``.
        model: the network.
        card: extra JSON-serialisable entries.

    Returns:
        Path of the JSON card.
    """
    path = Path(path)
    if path.suffix != ".safetensors":
        raise ValueError(f"model path must end with .safetensors, got {path}")
    arch = model.architecture()
    tensors = {k: v.detach().cpu().contiguous() for k, v in model.state_dict().items()}
    atomic_write_bytes(path, save(tensors, metadata={_ARCH_KEY: json.dumps(arch, sort_keys=True)}))
    full = {"margin": 0.0, **(card or {})}
    full["architecture"] = arch
    full["normalisation"] = {"mean": model.in_mean.cpu().tolist(),
                             "std": model.in_std.cpu().tolist()}
    full["weights"] = path.name
    cpath = card_path(path)
    atomic_write_bytes(cpath, (json.dumps(full, indent=2, sort_keys=True) + "\n").encode())
    logger.info("saved model %s (card %s)", path, cpath.name)
    return cpath


def load_model(path: str | os.PathLike, device: str = "cpu") -> tuple[SCDFNet, dict]:
    """Load a model saved by :func:`save_model` (safetensors and JSON only, no pickle).

    Args:
        path: the ``*.safetensors`` file.
        device: torch device for the weights.

    Returns:
        ``(model in eval mode, card dict)``; the card is ``{}`` if the JSON is missing.
    """
    from safetensors import safe_open

    path = Path(path)
    with safe_open(str(path), framework="pt") as fh:
        meta = fh.metadata() or {}
    if _ARCH_KEY not in meta:
        raise ValueError(f"{path} has no '{_ARCH_KEY}' metadata; not written by save_model")
    arch = json.loads(meta[_ARCH_KEY])
    model = SCDFNet(arch["dof"], arch["n_geom"], arch["hidden"],
                    features=arch.get("features", "raw"), yaw_sign=float(arch.get("yaw_sign", 1.0)),
                    groups=arch.get("groups"))
    model.load_state_dict(load_file(str(path), device="cpu"), strict=True)
    model.to(device).eval()
    cpath = card_path(path)
    card = json.loads(cpath.read_text()) if cpath.is_file() else {}
    return model, card


def update_card(path: str | os.PathLike, **entries: object) -> dict:
    """Update entries (e.g. ``margin=0.02``) of a model's JSON card atomically.

    Args:
        path: the ``*.safetensors`` file (or its card).
        **entries: JSON-serialisable values to set.

    Returns:
        The updated card.
    """
    cpath = card_path(path)
    card = json.loads(cpath.read_text())
    card.update(entries)
    atomic_write_bytes(cpath, (json.dumps(card, indent=2, sort_keys=True) + "\n").encode())
    return card
