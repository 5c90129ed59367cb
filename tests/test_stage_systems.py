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
                 "--exact-samples", "200", "--json"]) == 0
    r = json.loads(capsys.readouterr().out)
    assert r["system"] == "wd" and r["mismatches_obstacles"] == 0 and r["mismatches_self"] == 0
    assert r["batched_checks_per_s"] > 0 and r["speedup"] > 1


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
