"""Library side of the `generate` stage: the dataset of one (system, family), labelled by
the batched checker. The stage script parses params and calls :func:`generate_family` with
plain arguments; nothing here reads a config file (and nothing imports torch).
"""

from __future__ import annotations

import os
from pathlib import Path

from nscdf.scdf.dataset import generate_dataset
from nscdf.scdf.labelling import SystemLabeller, families

__all__ = ["family_sizes", "generate_family"]


def family_sizes(per_system, family: str) -> dict[str, int]:
    """``n_obstacles``, ``n_samples`` and ``grid`` of one family from a system's entry of
    ``scales.<scale>.generate.per_system`` (a mapping); an optional ``self`` sub-entry
    overrides them for the self-collision family (mr: one robot's 2-D grid)."""
    sizes = {k: int(per_system[k]) for k in ("n_obstacles", "n_samples", "grid")}
    extra = per_system.get("self") if family == "self" else None
    if extra is not None:
        sizes.update({k: int(v) for k, v in extra.items()})
    return sizes


def generate_family(system_id: str, family: str, out_dir: Path, n_obstacles: int, n_samples: int,
                    grid: int, shard_size: int, seed: int, obstacle_ranges: dict | None = None,
                    n_workers: int | None = None, refine: bool = True, n_iter: int = 10,
                    boundary_fraction: float = 0.0, boundary_noise: float = 1.0) -> dict:
    """Generate (or resume) ``data/<system>/<family>`` with the batched checker as labeller.

    The seed stream of family f is ``seed + index of f in families(system)``, so the
    obstacle and self datasets of a system are independent; validation uses a disjoint
    stream (see :mod:`nscdf.learn.validation`).
    """
    if family not in families(system_id):
        raise ValueError(f"system {system_id} has families {families(system_id)}, not {family!r}")
    n_workers = n_workers or os.cpu_count() or 1
    lab = SystemLabeller(system_id, family, grid, obstacle_ranges, threads=1 if n_workers > 1 else None)
    fam_seed = int(seed) + families(system_id).index(family)
    return generate_dataset(
        out_dir, n_obstacles=n_obstacles, n_samples=n_samples, grid=grid, shard_size=shard_size,
        seed=fam_seed, sample_obstacles=lab.sample_obstacles if lab.n_geom else None,
        label_grid=lab.label_grid, label_points=lab.label_points, lower=lab.lower, upper=lab.upper,
        n_workers=n_workers, n_geom=lab.n_geom, refine=refine, n_iter=n_iter,
        boundary_fraction=boundary_fraction, boundary_noise=boundary_noise,
    )
