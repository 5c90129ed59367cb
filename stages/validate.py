"""DVC stage `validate`: validate a system's learned nSCDF on unseen obstacles (paper App. C).

Usage:
    python stages/validate.py system=<id> [hydra-style overrides, e.g. validate.grid=16]
        -> results/<id>/validation.json
    python stages/validate.py table [overrides]
        -> results/tables/validation.{md,tex,csv} from every results/*/validation.json

Params: ``seed`` (top level), ``systems.obstacles.<id>`` (sampling ranges) and a
``validate`` section with ``n_obstacles``, ``grid`` (an int, e.g. through
``${scales.${scale}.validate.grid}``, or a mapping ``{default: 32, arm6: 8}`` keyed by
system id), ``truth`` (exact | batched) and optionally ``n_workers`` (null = all cores).
"""

import logging
import sys
from pathlib import Path

from omegaconf import DictConfig, OmegaConf

from nscdf.config import load_params, split_stage_args
from nscdf.io import atomic_write_json
from nscdf.learn.validation import validate_system
from nscdf.report.tables import load_validation_results, validation_table


def _grid(v, system: str) -> int:
    if isinstance(v, DictConfig):
        if system in v:
            return int(v[system])
        if "default" in v:
            return int(v["default"])
        raise ValueError(f"validate.grid has no entry for {system!r} and no 'default'")
    return int(v)


def main(argv: list[str]) -> None:
    table = bool(argv) and argv[0] == "table"
    if table:
        argv = argv[1:]
    sel, overrides = split_stage_args(argv, ("system",))
    cfg = load_params(overrides)
    if table:
        results = load_validation_results("results")
        if not results:
            raise ValueError("no results/*/validation.json found; run the validate stage first")
        validation_table(results, Path("results/tables"))
        return
    if "system" not in sel:
        raise ValueError("usage: python stages/validate.py system=<id> | table")
    system = sel["system"]
    if "validate" not in cfg:
        raise ValueError("params.yaml has no 'validate' section (n_obstacles, grid, truth)")
    v = cfg.validate
    ranges = None
    if "systems" in cfg and "obstacles" in cfg.systems and system in cfg.systems.obstacles:
        ranges = OmegaConf.to_container(cfg.systems.obstacles[system], resolve=True)
    result = validate_system(
        system,
        Path("results") / system / "models",
        n_obstacles=int(v.n_obstacles),
        grid=_grid(v.grid, system),
        seed=int(cfg.seed),
        obstacle_ranges=ranges,
        truth=str(v.get("truth", "exact")),
        n_workers=None if v.get("n_workers") is None else int(v.n_workers),
    )
    atomic_write_json(Path("results") / system / "validation.json", result)


if __name__ == "__main__":
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s: %(message)s")
    main(sys.argv[1:])
