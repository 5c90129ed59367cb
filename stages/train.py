"""DVC stage `train`: the nSCDF of one system and family, with its calibrated margin.

Usage: python stages/train.py system=sc3 family=sphere [overrides, e.g. train.lr=3e-4]
"""

import logging
import sys
from pathlib import Path

from nscdf.config import load_params, split_stage_args
from nscdf.learn.training_stage import train_family, train_settings


def main(argv: list[str]) -> None:
    sel, overrides = split_stage_args(argv)
    cfg = load_params(overrides)
    system, family = sel["system"], sel["family"]
    train_family(
        system, family,
        data_dir=Path(f"data/{system}/{family}"),
        model_path=Path(f"results/{system}/models/{family}.safetensors"),
        history_path=Path(f"results/{system}/train_{family}.json"),
        **train_settings(cfg, family, system),
    )


if __name__ == "__main__":
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s: %(message)s")
    main(sys.argv[1:])
