"""DVC stage `validate`: validate a system's learned nSCDF on unseen obstacles (paper App. C).

Usage:
    python stages/validate.py system=<id> [hydra-style overrides, e.g. validate.grid=16]
        -> results/<id>/validation.json
    python stages/validate.py table [overrides]
        -> results/tables/validation.{md,tex,csv} from every results/*/validation.json

Params: ``seed`` (top level), ``systems.obstacles.<id>`` (sampling ranges) and a
``validate`` section with ``n_obstacles``, ``grid`` (an int, e.g. through
``${scales.${scale}.validate.grid}``, or a mapping ``{default: 32, arm6: 8}`` keyed by
system id), ``truth`` (exact | batched, default exact) and ``n_workers`` (0 / null = all
cores). A key missing from ``validate`` is read from ``scales.<scale>.validate``.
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
    v = cfg.get("validate") or OmegaConf.create({})
    preset = OmegaConf.select(cfg, f"scales.{cfg.get('scale')}.validate") or OmegaConf.create({})

    def pick(key: str, default=None):
        if key in v and v[key] is not None:
            return v[key]
        if key in preset and preset[key] is not None:
            return preset[key]
        if default is None:
            raise ValueError(f"params: neither validate.{key} nor scales.<scale>.validate.{key} is set")
        return default

    ranges = None
    if "systems" in cfg and "obstacles" in cfg.systems and system in cfg.systems.obstacles:
        ranges = OmegaConf.to_container(cfg.systems.obstacles[system], resolve=True)
    n_workers = int(v.get("n_workers") or 0)  # 0 / null: all cores
    result = validate_system(
        system,
        Path("results") / system / "models",
        n_obstacles=int(pick("n_obstacles")),
        grid=_grid(pick("grid"), system),
        seed=int(cfg.seed),
        obstacle_ranges=ranges,
        truth=str(pick("truth", "exact")),
        n_workers=n_workers or None,
    )
    atomic_write_json(Path("results") / system / "validation.json", result)


if __name__ == "__main__":
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s: %(message)s")
    main(sys.argv[1:])
