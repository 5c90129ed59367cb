"""DVC stage `roadmap`: PBRM roadmaps of one system's benchmark worlds (learned field).

Usage: python stages/roadmap.py system=sc3 setting=paper [overrides]
"""

import logging
import sys
from pathlib import Path

from omegaconf import OmegaConf

from nscdf.bench.plan_bench import build_roadmaps
from nscdf.config import load_params, split_stage_args
from nscdf.plan.cli import default_models_dir


def main(argv: list[str]) -> None:
    sel, overrides = split_stage_args(argv, ("system", "setting"))
    cfg = load_params(overrides)
    system, setting = sel["system"], sel["setting"]
    b = cfg.benchmark
    sc = cfg.scales[cfg.scale].benchmark
    build_roadmaps(system, n_worlds=int(sc.n_worlds), setting=setting, seed=int(cfg.seed),
                   n_balls=int(b.n_balls), field=str(b.field), models_dir=default_models_dir(system),
                   out_dir=Path(f"results/{system}/roadmaps/{setting}"), n_obstacles=int(b.cluttered_obstacles),
                   planner_options=OmegaConf.to_container(b.pbrm, resolve=True),
                   field_margins=str(b.field_margins))


if __name__ == "__main__":
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s: %(message)s")
    main(sys.argv[1:])
