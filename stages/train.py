"""DVC stage `train`: the nSCDF of one system and family, with its calibrated margin.

Usage: python stages/train.py system=sc3 family=sphere [overrides, e.g. train.lr=3e-4]
"""

import logging
import sys
from pathlib import Path

from nscdf.config import load_params, split_stage_args
from nscdf.learn.training_stage import train_family


def main(argv: list[str]) -> None:
    sel, overrides = split_stage_args(argv)
    cfg = load_params(overrides)
    system, family = sel["system"], sel["family"]
    self_net = family == "self"
    t = cfg.train
    scale = cfg.scales[cfg.scale].train
    train_family(
        system, family,
        data_dir=Path(f"data/{system}/{family}"),
        model_path=Path(f"results/{system}/models/{family}.safetensors"),
        history_path=Path(f"results/{system}/train_{family}.json"),
        hidden=int(t.hidden_self if self_net else t.hidden),
        lr=float(t.lr), batch_size=int(t.batch_size),
        max_epochs=int(scale.get("max_epochs_self", scale.max_epochs) if self_net else scale.max_epochs),
        patience=int(t.patience), seed=int(cfg.seed), test_fraction=float(t.test_fraction),
        confidence=float(t.margin_confidence), device=t.device or None,
        num_threads=int(t.num_threads) if t.num_threads else None,
        truncate=float(t.truncate) if t.truncate else None,
        overestimate_weight=float(t.get("overestimate_weight_self", t.overestimate_weight)
                                  if self_net else t.overestimate_weight),
    )


if __name__ == "__main__":
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s: %(message)s")
    main(sys.argv[1:])
