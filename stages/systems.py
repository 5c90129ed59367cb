"""DVC stage `systems`: draw every robot system and summarise its geometry.

Usage: python stages/systems.py [hydra-style overrides, e.g. systems_stage.n_configs=6]
"""

import logging
import sys
from pathlib import Path

from nscdf.config import load_params
from nscdf.report.systems import run_systems_stage


def main(argv: list[str]) -> None:
    cfg = load_params(argv)
    run_systems_stage(
        system_ids=list(cfg.systems.ids),
        out_dir=Path("results/systems"),
        n_configs=int(cfg.systems_stage.n_configs),
        n_obstacles=int(cfg.systems_stage.n_obstacles),
        seed=int(cfg.seed),
        obstacle_ranges={k: {kk: list(vv) for kk, vv in v.items()} for k, v in cfg.systems.obstacles.items()},
    )


if __name__ == "__main__":
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s: %(message)s")
    main(sys.argv[1:])
