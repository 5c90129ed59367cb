"""Load the learned field of a system for a world from the trained models.

Models live at ``<models_dir>/<family>.safetensors`` (+ ``.json`` card) with one file for
the system's obstacle family and one for ``self`` (DESIGN.md, "Models"). The field's
safety margin is the largest calibrated margin of the two cards (``margin`` entry), so a
ball of radius ``field(c) - margin`` is free with the calibrated confidence for both. With
``margins="each"`` every network keeps its own card's margin instead: the radius is the
smallest over the components of the value minus that network's margin (an option of the
planners, :func:`nscdf.plan.cli.load_field`).

Example:
    >>> field = load_world_field("sc3", world, "results/sc3/models")  # doctest: +SKIP
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from nscdf.learn.field import NeuralSCDF
from nscdf.learn.model import load_model
from nscdf.systems import get
from nscdf.world import World

__all__ = ["MARGINS", "load_world_field", "model_paths"]

#: how a world's field applies its networks' margins (:func:`load_world_field`)
MARGINS = ("max", "each")


def model_paths(system_id: str, models_dir: str | Path) -> dict[str, Path]:
    """``{family: path}`` of the two model files of a system (obstacle family, self)."""
    s = get(system_id)
    d = Path(models_dir)
    return {s.family: d / f"{s.family}.safetensors", "self": d / "self.safetensors"}


def load_world_field(system_id: str, world: World, models_dir: str | Path, margin: float | None = None,
                     margins: str = "max", **kwargs) -> NeuralSCDF:
    """The learned signed distance field of ``world`` (min over its obstacles and self).

    Args:
        system_id: system id.
        world: a world of that system.
        models_dir: folder with ``<family>.safetensors`` and ``self.safetensors``.
        margin: override the calibrated margin (default: max of the cards' margins); one
            margin for all networks (not with ``margins="each"``).
        margins: ``"max"`` (default): one margin, the larger of the two cards', for every
            component, and the field's values are the networks' own (its sign is theirs:
            the validation stage). ``"each"``: each network keeps its card's margin; the
            field's margin is the larger of those of the networks the world has, and the
            other network's values are raised by the difference
            (:class:`~nscdf.learn.field.NeuralSCDF`'s ``network_margins``), so
            ``field(c) - margin`` is the radius each network's own guarantee allows.
        **kwargs: passed to :class:`NeuralSCDF` (dtype, thresholds, fold; ``box`` defaults
            to the system's joint limits).

    Raises:
        FileNotFoundError: a model file is missing (names it and the stage that writes it).
        ValueError: an unknown ``margins``, or ``margin`` given with ``margins="each"``.
    """
    if margins not in MARGINS:
        raise ValueError(f"unknown margins {margins!r}; choose one of {list(MARGINS)}")
    if margins == "each" and margin is not None:
        raise ValueError("margin overrides the cards' margins with one for all networks; it "
                         "cannot be combined with margins='each'")
    s = get(system_id)
    s.check_world(world)
    paths = model_paths(system_id, models_dir)
    for fam, p in paths.items():
        if not p.is_file():
            raise FileNotFoundError(
                f"learned model {p} for system {system_id} family {fam!r} not found; "
                f"run `dvc repro train` (or `dvc repro`) first"
            )
    obs_model, obs_card = load_model(paths[s.family])
    self_model, self_card = load_model(paths["self"])
    for fam, m in ((s.family, obs_model), ("self", self_model)):
        groups = s.self_groups if fam == "self" and m.groups is not None else None
        if (m.groups is not None and m.groups != groups) or (
                m.groups is None and m.dof != s.dof):
            raise ValueError(
                f"learned model {paths[fam]} (dof {m.dof}, groups {m.groups}) does not fit "
                f"system {system_id} (dof {s.dof}, self_groups {s.self_groups}); retrain it "
                f"(`dvc repro train`)")
    G = world.geometry(s.family)
    own = (float(obs_card.get("margin", 0.0)), float(self_card.get("margin", 0.0)))
    if margins == "each":
        margin = max(own) if len(G) else own[1]  # without obstacles only the self network
        kwargs["network_margins"] = (min(own[0], margin), own[1])
    elif margin is None:
        margin = max(own)
    kwargs.setdefault("box", (s.lower, s.upper))
    field = NeuralSCDF(obs_model, G if len(G) else np.zeros((0, s.geom_dim)), self_model, margin=margin, **kwargs)
    field.name = "learned"
    return field
