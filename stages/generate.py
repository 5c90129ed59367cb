"""DVC stage `generate`: numerical SCDF dataset of one system and family (App. A).

Usage: python stages/generate.py system=sc3 family=sphere [overrides, e.g. scale=paper]
"""

import logging
import sys
from pathlib import Path

from nscdf.config import load_params, split_stage_args
from nscdf.scdf.generation import family_sizes, generate_family


def main(argv: list[str]) -> None:
    sel, overrides = split_stage_args(argv)
    cfg = load_params(overrides)
    system, family = sel["system"], sel["family"]
    g = cfg.generate
    scale = cfg.scales[cfg.scale].generate
    per = family_sizes(scale.per_system[system], family)
    generate_family(
        system, family, Path(f"data/{system}/{family}"),
        n_obstacles=per["n_obstacles"], n_samples=per["n_samples"], grid=per["grid"],
        shard_size=int(g.shard_size), seed=int(cfg.seed),
        obstacle_ranges={k: list(v) for k, v in cfg.systems.obstacles[system].items()},
        n_workers=int(g.n_workers) if g.n_workers else None, refine=bool(g.refine), n_iter=int(g.n_iter),
        boundary_fraction=float(g.boundary_fraction), boundary_noise=float(g.boundary_noise),
    )


if __name__ == "__main__":
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s: %(message)s")
    main(sys.argv[1:])
