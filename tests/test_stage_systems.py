"""The systems stage, the CLI and the params loader."""

from __future__ import annotations

import json

import pytest

from nscdf.cli import main
from nscdf.config import load_params, split_stage_args
from nscdf.report.systems import run_systems_stage


def test_systems_stage_writes_pictures_and_summary(tmp_path):
    run_systems_stage(["sc4", "mr"], tmp_path, n_configs=2, n_obstacles=2, seed=3)
    for sid in ("sc4", "mr"):
        png = tmp_path / f"{sid}.png"
        assert png.stat().st_size > 10_000 and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    data = json.loads((tmp_path / "systems.json").read_text())
    assert set(data) == {"sc4", "mr"}
    assert [j["name"] for j in data["sc4"]["joints"]] == ["q1", "q2", "q3", "q4"]
    assert data["mr"]["drawn"]["world"]["obstacles"][0]["family"] == "offset"
    assert len(data["sc4"]["drawn"]["configurations"]) == 2


def test_bench_collision_cli_json(capsys):
    assert main(["bench", "collision", "--system", "wd", "--samples", "2000", "--obstacles", "4",
                 "--exact-samples", "200", "--rounds", "3", "--json"]) == 0
    r = json.loads(capsys.readouterr().out)
    assert r["system"] == "wd" and r["mismatches_obstacles"] == 0 and r["mismatches_self"] == 0
    assert r["batched_checks_per_s"] > 0 and r["speedup"] > 1
    # speed-ups are the median of paired rounds; the best rounds' ratio is kept beside it
    rounds = r["compiled_speedup_rounds"]
    assert r["rounds"] == 3 and len(rounds) == 3
    assert min(rounds) <= r["compiled_speedup"] <= max(rounds)
    assert r["compiled_speedup_best"] > 0 and r["compiled_self_speedup_best"] > 0
    assert main(["bench", "collision", "--system", "wd", "--rounds", "0"]) == 2
    assert "--rounds" in capsys.readouterr().err


def test_cli_bad_system_is_a_clear_error(capsys):
    assert main(["bench", "collision", "--system", "nope"]) == 2
    assert "unknown system 'nope'" in capsys.readouterr().err


def test_params_overrides(tmp_path):
    p = tmp_path / "params.yaml"
    p.write_text("scale: quick\nscales:\n  quick: {n: 3}\n  paper: {n: 4096}\ngen:\n  n: ${scales.${scale}.n}\n  lr: 0.1\n")
    assert load_params([], p).gen.n == 3
    cfg = load_params(["scale=paper", "gen.lr=0.5"], p)
    assert cfg.gen.n == 4096 and cfg.gen.lr == 0.5
    with pytest.raises(ValueError, match="unknown params key"):
        load_params(["gen.nope=1"], p)
    assert load_params(["+gen.extra=2"], p).gen.extra == 2
    with pytest.raises(ValueError, match="malformed"):
        (tmp_path / "bad.yaml").write_text("a: [1, 2\n")
        load_params([], tmp_path / "bad.yaml")
    sel, over = split_stage_args(["system=sc4", "train.lr=3e-4"])
    assert sel == {"system": "sc4"} and over == ["train.lr=3e-4"]


def test_train_settings_of_obstacle_and_self_networks():
    """The project's params.yaml maps to train_family's arguments per family: self nets
    with their own width, loss weight and epoch budget, overrides and scales applied."""
    from pathlib import Path

    from nscdf.learn.training_stage import train_family, train_settings

    params = Path(__file__).resolve().parents[1] / "params.yaml"
    cfg = load_params([], params)
    obs, slf = train_settings(cfg, "sphere"), train_settings(cfg, "self")
    t, q = cfg.train, cfg.scales.quick.train
    assert (obs["hidden"], slf["hidden"]) == (t.hidden, t.hidden_self) == (128, 32)
    assert (obs["overestimate_weight"], slf["overestimate_weight"]) == (
        t.overestimate_weight, t.overestimate_weight_self)
    assert (obs["max_epochs"], slf["max_epochs"]) == (q.max_epochs, q.max_epochs_self)
    assert obs["patience"] == slf["patience"] == 30 and obs["seed"] == slf["seed"] == cfg.seed
    over = load_params(["scale=paper", "train.overestimate_weight_self=2.5", "train.lr=3e-4"], params)
    paper = train_settings(over, "self")
    assert paper["max_epochs"] == over.scales.paper.train.max_epochs_self
    assert paper["overestimate_weight"] == 2.5 and paper["lr"] == 3e-4
    # every key is an argument of train_family
    import inspect

    assert set(obs) <= set(inspect.signature(train_family).parameters)
    assert obs["margin_centres"] == slf["margin_centres"] == t.margin_centres == "all"


def test_train_family_refuses_an_unknown_margin_centres_before_training(tmp_path):
    from nscdf.learn.training_stage import train_family

    with pytest.raises(ValueError, match="train.margin_centres must be one of"):
        train_family("sc3", "sphere", tmp_path / "missing", tmp_path / "m.safetensors",
                     tmp_path / "h.json", hidden=8, lr=1e-3, batch_size=16, max_epochs=1,
                     patience=1, seed=0, margin_centres="colliding")


def test_margin_cli_recalibrates_a_trained_network(tmp_path, capsys):
    """`nscdf margin` on a small real sc3 dataset and network: the free-centres margin is
    the one training calibrated with margin_centres=free, the all-centres margin counts
    colliding held-out samples, --write stores it in the card; bad input exits with 2."""
    from nscdf.cli import main
    from nscdf.learn.model import load_model
    from nscdf.learn.training_stage import train_family
    from nscdf.scdf.generation import generate_family

    data, models = tmp_path / "data", tmp_path / "models"
    generate_family("sc3", "sphere", data, n_obstacles=40, n_samples=256, grid=8, shard_size=20,
                    seed=3, n_workers=1)
    card = train_family("sc3", "sphere", data, models / "sphere.safetensors", tmp_path / "h.json",
                        hidden=16, lr=3e-3, batch_size=256, max_epochs=3, patience=3, seed=0,
                        test_fraction=0.2, margin_centres="free")
    args = ["margin", "--system", "sc3", "--family", "sphere", "--models", str(models),
            "--data", str(data), "--json"]
    assert main(args + ["--centres", "free"]) == 0
    free = json.loads(capsys.readouterr().out)
    assert free["margin"] == card["margin"] and free["margin_calibration"]["n_colliding"] == 0
    assert main(args) == 0
    out = json.loads(capsys.readouterr().out)
    cal = out["margin_calibration"]
    assert cal["centres"] == "all" and cal["n_colliding"] > 0 and cal["n_free"] == free["margin_calibration"]["n_free"]
    assert out["previous_margin"] == card["margin"] and not out["written"]
    assert load_model(models / "sphere.safetensors")[1]["margin"] == card["margin"]  # unchanged
    assert main(args + ["--write", "--confidence", "0.99"]) == 0
    written = json.loads(capsys.readouterr().out)
    new_card = load_model(models / "sphere.safetensors")[1]
    assert new_card["margin"] == written["margin"] and new_card["margin_calibration"]["confidence"] == 0.99
    assert main(["margin", "--system", "sc3", "--family", "box", "--models", str(models)]) == 2
    assert "families" in capsys.readouterr().err
    assert main(args + ["--confidence", "1.5"]) == 2
