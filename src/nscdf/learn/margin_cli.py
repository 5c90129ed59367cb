"""Recalibrate the safety margin of a trained nSCDF on its held-out obstacles.

Prints the margin for another confidence or another set of ball centres without
retraining (the network is read, not changed); ``--write`` stores it in the model card,
where planners and validation read it. The card is a DVC output of the ``train`` stage:
`dvc repro` does not overwrite it until the stage's dependencies change, and `dvc status`
lists it as modified.

    nscdf margin --system sc3 --family sphere --confidence 0.9999
    nscdf margin --system sc3 --family sphere --centres free --json
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from nscdf.learn.margin import CENTRES
from nscdf.systems import get


def recalibrate(system_id: str, family: str, models_dir: str | Path | None = None,
                data_dir: str | Path | None = None, confidence: float = 0.999,
                centres: str = "all", write: bool = False) -> dict:
    """Margin of ``<models_dir>/<family>.safetensors`` on the held-out obstacles of its
    dataset (the training split, read from the card: ``seed``, ``test_fraction``,
    ``truncate``).

    Returns:
        ``{"system", "family", "model", "previous_margin", "margin", "margin_calibration"}``.

    Raises:
        ValueError: unknown system, family or ``centres``, confidence outside (0, 1).
        FileNotFoundError: model or dataset missing.
    """
    from nscdf.learn.model import load_model, update_card
    from nscdf.learn.training_stage import calibration_entry, held_out_margin
    from nscdf.scdf.dataset import load_dataset
    from nscdf.scdf.labelling import families

    s = get(system_id)
    if family not in families(system_id):
        raise ValueError(f"{system_id} has families {families(system_id)}, not {family!r}")
    if centres not in CENTRES:
        raise ValueError(f"centres must be one of {CENTRES}, got {centres!r}")
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"confidence must be in (0, 1), got {confidence}")
    model_path = Path(models_dir or f"results/{system_id}/models") / f"{family}.safetensors"
    data_dir = Path(data_dir or f"data/{system_id}/{family}")
    if not model_path.is_file():
        raise FileNotFoundError(f"model {model_path} not found (run the train stage first)")
    if not data_dir.is_dir():
        raise FileNotFoundError(f"dataset {data_dir} not found (run the generate stage first)")
    model, card = load_model(model_path)
    df = load_dataset(data_dir)
    truncate = card.get("truncate")
    if truncate:
        df["sdf"] = np.minimum(df["sdf"].to_numpy(), np.float32(truncate))
    n_geom = 0 if family == "self" else s.geom_dim
    cal = held_out_margin(model, df, model.dof, n_geom, float(card.get("test_fraction", 0.1)),
                          int(card.get("seed", 0)), confidence, centres)
    entry = calibration_entry(cal)
    if write:
        update_card(model_path, margin=float(cal.margin), margin_calibration=entry)
    return {"system": system_id, "family": family, "model": str(model_path),
            "previous_margin": card.get("margin"), "margin": float(cal.margin),
            "margin_calibration": entry, "written": bool(write)}


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--system", required=True, help="system id")
    p.add_argument("--family", required=True, help="obstacle family or 'self'")
    p.add_argument("--models", default=None, help="models folder (default results/<system>/models)")
    p.add_argument("--data", default=None, help="dataset folder (default data/<system>/<family>)")
    p.add_argument("--confidence", type=float, default=0.999, help="probability of a safe ball")
    p.add_argument("--centres", default="all", choices=CENTRES,
                   help="configurations the guarantee covers: all (default) or free (the paper's)")
    p.add_argument("--write", action="store_true", help="store the margin in the model card")
    p.add_argument("--json", action="store_true", help="print JSON")


def run(args: argparse.Namespace) -> int:
    out = recalibrate(args.system, args.family, args.models, args.data, args.confidence,
                      args.centres, args.write)
    if args.json:
        print(json.dumps(out, indent=2))
        return 0
    c = out["margin_calibration"]
    above = c["colliding_above_margin"]
    print(f"{out['system']}/{out['family']}: margin {out['margin']:.4f} "
          f"(card: {out['previous_margin']}) at confidence {c['confidence']} over {c['centres']} "
          f"held-out configurations ({c['n_free']} free, {c['n_colliding']} colliding used); "
          f"unsafe balls {100 * c['violation_rate']:.3f} %, colliding read as free "
          f"{'n/a' if above is None else f'{100 * above:.2f} %'}"
          + ("; written to the card" if out["written"] else ""))
    return 0
