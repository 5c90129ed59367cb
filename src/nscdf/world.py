"""Worlds: a system id and a list of obstacles ``{family, g}`` (SI units), with JSON round-trip.

Obstacle families and their geometry vectors g (DESIGN.md, "Obstacle vectors and worlds"):

- ``sphere``: (x, y, z, r), centre and radius, r > 0;
- ``box``: (cx, cy, cz, dx, dy, dz), centre and full edge lengths of an axis-aligned box, d > 0;
- ``offset``: (p,), the second SCARA's base displacement along x (system mr), p > 0.

Self-collision is part of every world implicitly; it is not listed as an obstacle.

Example:
    >>> w = World("sc3", [Obstacle("sphere", [0.3, 0.1, 0.2, 0.05])])
    >>> World.from_json(w.to_json()) == w
    True
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

__all__ = ["FAMILIES", "Obstacle", "World", "validate_geometry"]

#: family name -> (length of g, field names)
FAMILIES: dict[str, tuple[str, ...]] = {
    "sphere": ("x", "y", "z", "r"),
    "box": ("cx", "cy", "cz", "dx", "dy", "dz"),
    "offset": ("p",),
}
_POSITIVE = {"sphere": (3,), "box": (3, 4, 5), "offset": (0,)}


def validate_geometry(family: str, g, where: str = "obstacle") -> np.ndarray:
    """Check one geometry vector; returns it as a float array.

    Raises:
        ValueError: unknown family, wrong length, non-finite entries, or a non-positive
            radius / edge length / offset, naming ``where`` and the field.
    """
    if family not in FAMILIES:
        raise ValueError(f"{where}: unknown obstacle family {family!r}; valid: {sorted(FAMILIES)}")
    names = FAMILIES[family]
    try:
        arr = np.asarray(g, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{where}: g must be a list of numbers, got {g!r}") from exc
    if arr.ndim != 1 or arr.shape[0] != len(names):
        raise ValueError(
            f"{where}: family {family!r} needs g of length {len(names)} {names}, got shape {arr.shape}"
        )
    for i, name in enumerate(names):
        if not np.isfinite(arr[i]):
            raise ValueError(f"{where}: field {name!r} is not finite ({arr[i]})")
    for i in _POSITIVE[family]:
        if arr[i] <= 0:
            raise ValueError(f"{where}: field {names[i]!r} must be positive, got {arr[i]}")
    return arr


@dataclass(frozen=True)
class Obstacle:
    """One obstacle: a family name and its geometry vector g (validated on construction)."""

    family: str
    g: tuple[float, ...]

    def __init__(self, family: str, g, where: str = "obstacle") -> None:
        arr = validate_geometry(family, g, where)
        object.__setattr__(self, "family", family)
        object.__setattr__(self, "g", tuple(float(v) for v in arr))

    def to_dict(self) -> dict:
        return {"family": self.family, "g": list(self.g)}


@dataclass(frozen=True)
class World:
    """A system id and its obstacles. ``World.from_json(w.to_json()) == w``."""

    system: str
    obstacles: tuple[Obstacle, ...] = field(default_factory=tuple)

    def __init__(self, system: str, obstacles=()) -> None:
        if not isinstance(system, str) or not system:
            raise ValueError(f"world: system must be a non-empty string, got {system!r}")
        obs = []
        for i, o in enumerate(obstacles):
            if isinstance(o, Obstacle):
                obs.append(o)
            elif isinstance(o, dict):
                missing = {"family", "g"} - set(o)
                if missing:
                    raise ValueError(f"obstacle {i}: missing key(s) {sorted(missing)}")
                obs.append(Obstacle(o["family"], o["g"], where=f"obstacle {i}"))
            else:
                raise ValueError(f"obstacle {i}: expected Obstacle or dict, got {type(o).__name__}")
        object.__setattr__(self, "system", system)
        object.__setattr__(self, "obstacles", tuple(obs))

    def geometry(self, family: str) -> np.ndarray:
        """(N, G) geometry vectors of the obstacles of one family."""
        rows = [o.g for o in self.obstacles if o.family == family]
        return np.array(rows, dtype=float).reshape(len(rows), len(FAMILIES[family]))

    def to_dict(self) -> dict:
        return {"system": self.system, "obstacles": [o.to_dict() for o in self.obstacles]}

    def to_json(self, indent: int | None = 2) -> str:
        return json.dumps(self.to_dict(), indent=indent)

    @classmethod
    def from_dict(cls, d: dict) -> World:
        if not isinstance(d, dict):
            raise ValueError(f"world: expected a JSON object, got {type(d).__name__}")
        if "system" not in d:
            raise ValueError("world: missing key 'system'")
        obstacles = d.get("obstacles", [])
        if not isinstance(obstacles, list):
            raise ValueError("world: 'obstacles' must be a list")
        return cls(d["system"], obstacles)

    @classmethod
    def from_json(cls, text: str) -> World:
        try:
            d = json.loads(text)
        except json.JSONDecodeError as exc:
            raise ValueError(f"world: malformed JSON: {exc}") from exc
        return cls.from_dict(d)

    def save(self, path: str | Path) -> None:
        """Write the world as JSON (atomically)."""
        from nscdf.io import atomic_write_text

        atomic_write_text(Path(path), self.to_json() + "\n")

    @classmethod
    def load(cls, path: str | Path) -> World:
        return cls.from_json(Path(path).read_text())
