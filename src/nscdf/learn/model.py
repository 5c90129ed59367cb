"""The nSCDF network (paper Appendix C) and its safetensors persistence.

Architecture: four linear layers ``in -> H -> H -> H -> 1`` with ReLU after the first
three and no output activation; ``in = D + G`` (configuration and obstacle vector),
``H = 128`` for obstacle families and 32 for self-collision. The input is normalised by a
stored per-feature mean and standard deviation (buffers ``in_mean``/``in_std``, computed
on the training split), so the module maps raw ``concat(q, g)`` to the signed distance.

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
    "OBSTACLE_HIDDEN",
    "SELF_HIDDEN",
    "SCDFNet",
    "card_path",
    "load_model",
    "save_model",
    "update_card",
]

logger = logging.getLogger(__name__)

OBSTACLE_HIDDEN = 128
SELF_HIDDEN = 32
_ARCH_KEY = "nscdf.architecture"


class SCDFNet(nn.Module):
    """MLP ``concat(q, g) -> sdf`` with input normalisation.

    Args:
        dof: configuration dimension D.
        n_geom: obstacle vector length G (0 for self-collision).
        hidden: hidden width H.
        mean: (D+G,) input mean (default 0).
        std: (D+G,) input standard deviation (default 1); entries below 1e-12 are
            replaced by 1 (constant features).
    """

    def __init__(
        self,
        dof: int,
        n_geom: int,
        hidden: int,
        mean: np.ndarray | torch.Tensor | None = None,
        std: np.ndarray | torch.Tensor | None = None,
    ) -> None:
        super().__init__()
        if dof < 1 or n_geom < 0 or hidden < 1:
            raise ValueError(f"invalid architecture dof={dof}, n_geom={n_geom}, hidden={hidden}")
        self.dof = int(dof)
        self.n_geom = int(n_geom)
        self.hidden = int(hidden)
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

    def architecture(self) -> dict[str, int | str]:
        """Architecture description stored with the weights."""
        return {"type": "mlp", "dof": self.dof, "n_geom": self.n_geom, "hidden": self.hidden,
                "n_linear": 4, "activation": "relu"}

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(B, D+G) raw inputs -> (B,) signed distances."""
        return self.net((x - self.in_mean) / self.in_std).squeeze(-1)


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
    model = SCDFNet(arch["dof"], arch["n_geom"], arch["hidden"])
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
