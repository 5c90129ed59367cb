"""DVC stage `benchmark`: PBRM, PBRM*, PRM and PRM* on one system's worlds and queries,
every path re-checked with python-fcl, every query logged to MCAP.

Usage: python stages/benchmark.py system=sc3 setting=paper [overrides]
"""

import logging
import sys
from pathlib import Path

from omegaconf import OmegaConf

from nscdf.bench.plan_bench import format_table, run_plan_benchmark
from nscdf.config import load_params, split_stage_args
from nscdf.io import atomic_write_json
from nscdf.plan.cli import default_models_dir


def main(argv: list[str]) -> None:
    sel, overrides = split_stage_args(argv, ("system", "setting"))
    cfg = load_params(overrides)
    system, setting = sel["system"], sel["setting"]
    b = cfg.benchmark
    sc = cfg.scales[cfg.scale].benchmark
    result = run_plan_benchmark(
        system, n_worlds=int(sc.n_worlds), n_queries=int(sc.n_queries), setting=setting,
        planners=list(b.planners), checkers=list(b.checkers), prm_star_time=float(b.prm_star_time),
        n_balls=int(b.n_balls), prm_vertices=int(b.prm_vertices), k_neighbors=int(b.k_neighbors),
        field=str(b.field), models_dir=default_models_dir(system), seed=int(cfg.seed),
        n_obstacles=int(b.cluttered_obstacles), mcap_dir=Path(f"results/{system}/runs/{setting}"),
        metadata_params=OmegaConf.to_container(cfg, resolve=True),
        roadmap_dir=Path(f"results/{system}/roadmaps/{setting}"),
        planner_options=OmegaConf.to_container(b.pbrm, resolve=True),
        field_margins=str(b.field_margins),
    )
    atomic_write_json(Path(f"results/{system}/bench_{setting}.json"),
                      {k: result[k] for k in ("config", "summary", "ratios", "targets")})
    print(format_table(result))


if __name__ == "__main__":
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s: %(message)s")
    logging.getLogger("nscdf.plan.ompl").setLevel(logging.WARNING)  # OMPL's per-query chatter
    main(sys.argv[1:])
