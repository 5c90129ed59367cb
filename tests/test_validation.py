"""Validation of the learned field (App. C), the validation table, the validate stage and
`nscdf bench field`. Tiny random models only; real torch and python-fcl."""

from __future__ import annotations

import csv
import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest
import torch

from nscdf.cli import main
from nscdf.collision import ExactChecker
from nscdf.learn.model import SCDFNet, save_model
from nscdf.learn.validation import (
    VALIDATION_SPAWN_KEY,
    exact_truth,
    validate_system,
    validation_obstacles,
)
from nscdf.report.tables import PAPER_VALIDATION, load_validation_results, validation_table
from nscdf.scdf.numerical import grid_points
from nscdf.systems import get
from nscdf.world import Obstacle, World

ROOT = Path(__file__).resolve().parents[1]
MARGIN = 0.05


def _fit(net: SCDFNet, x: np.ndarray, y: np.ndarray, steps: int) -> SCDFNet:
    """A few full-batch Adam steps on +-0.2 targets (free / colliding)."""
    net.set_normalisation(x.mean(0), x.std(0))
    xt, yt = torch.as_tensor(x, dtype=torch.float32), torch.as_tensor(y, dtype=torch.float32)
    opt = torch.optim.Adam(net.parameters(), lr=1e-2)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # tiny problem: one thread is fastest, and robust to a busy machine
    try:
        for _ in range(steps):
            opt.zero_grad()
            loss = torch.mean((net(xt) - yt) ** 2)
            loss.backward()
            opt.step()
    finally:
        torch.set_num_threads(threads)
    return net.eval()


def make_models(models_dir: Path, system_id: str = "sc3", seed: int = 0, steps: int = 60) -> Path:
    """Tiny nets of the paper's architecture, fitted for a few steps on a synthetic
    labelled set (batched checker; targets +-0.2), so both verdicts occur on the grid."""
    from nscdf.collision import BatchedChecker

    s = get(system_id)
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed + 100)
    chk = BatchedChecker(s)
    G = s.sample_obstacles(16, rng)
    q = s.sample_uniform(2000, rng)
    gi = rng.integers(0, len(G), len(q))
    hit = chk.collide_obstacles(q, G)[np.arange(len(q)), gi]
    obs = _fit(SCDFNet(s.dof, s.geom_dim, 128), np.c_[q, G[gi]], np.where(hit, -0.2, 0.2), steps)
    slf = _fit(SCDFNet(s.dof, 0, 32), q, np.where(chk.collide_self(q), -0.2, 0.2), steps)
    save_model(models_dir / f"{s.family}.safetensors", obs, {"margin": MARGIN})
    save_model(models_dir / "self.safetensors", slf, {"margin": 0.01})
    return models_dir


def test_world_field_with_each_networks_margin(tmp_path: Path) -> None:
    """``load_world_field(margins="each")``: the field's margin is the larger card's and
    ``field - margin`` the smallest over the components of the network's value minus its
    own card's margin; without obstacles only the self network's margin; the default
    ``"max"`` keeps the networks' values; bad options are named."""
    from nscdf.learn.world_field import load_world_field

    models = make_models(tmp_path / "models")
    s = get("sc3")
    rng = np.random.default_rng(3)
    world = World("sc3", [Obstacle(s.family, g) for g in s.sample_obstacles(2, rng)])
    q = s.sample_uniform(400, rng)
    plain = load_world_field("sc3", world, models, dtype=np.float64)
    each = load_world_field("sc3", world, models, margins="each", dtype=np.float64)
    assert plain.margin == each.margin == pytest.approx(MARGIN)
    assert plain.network_margins is None and each.network_margins == pytest.approx((MARGIN, 0.01))
    vals = plain.components(q)[0]
    radius = np.minimum(vals[:, :2].min(axis=1) - MARGIN, vals[:, 2] - 0.01)
    np.testing.assert_allclose(each(q) - each.margin, radius, atol=1e-12)
    assert np.all(each(q) >= plain(q)) and np.any(each(q) > plain(q) + 1e-9)
    empty = load_world_field("sc3", World("sc3", []), models, margins="each")
    assert empty.margin == pytest.approx(0.01) and empty.n_obstacles == 0
    with pytest.raises(ValueError, match="unknown margins 'min'"):
        load_world_field("sc3", world, models, margins="min")
    with pytest.raises(ValueError, match="cannot be combined"):
        load_world_field("sc3", world, models, margin=0.1, margins="each")
    # the planners' loader: one margin unless told otherwise
    from nscdf.plan.cli import load_field

    planned, name = load_field("learned", s, world, models, margins="each")
    assert name == "learned" and planned.network_margins == pytest.approx((MARGIN, 0.01))
    assert load_field("learned", s, world, models)[0].network_margins is None
    with pytest.raises(ValueError, match="unknown margins 'min'"):
        load_field("learned", s, world, models, margins="min")


@pytest.fixture(scope="module")
def sc3_run(tmp_path_factory):
    d = tmp_path_factory.mktemp("val")
    models = make_models(d / "models")
    r = validate_system("sc3", models, n_obstacles=2, grid=8, seed=7, truth="exact",
                        n_workers=1, arrays_path=d / "arrays.npz")
    return r, np.load(d / "arrays.npz"), models


def test_validate_system_metrics_and_counts(sc3_run):
    r, _, _ = sc3_run
    assert r["system"] == "sc3" and r["grid"] == 8 and r["n_grid_points"] == 8 ** 3
    assert r["n_obstacles"] == 2 and len(r["obstacles"]) == 2
    assert r["margin"] == pytest.approx(MARGIN)  # max of the two cards' margins
    for variant in ("no_margin", "with_margin"):
        pooled = r["pooled"][variant]
        assert pooled["n"] == 2 * 512
        assert pooled["tp"] + pooled["fp"] + pooled["tn"] + pooled["fn"] == pooled["n"]
        for o in r["obstacles"]:
            m = o[variant]
            assert m["tp"] + m["fp"] + m["tn"] + m["fn"] == m["n"] == 512
            assert m["tp"] + m["fn"] == o["n_colliding"]
            for key in ("accuracy", "recall", "precision"):
                assert m[key] is None or 0.0 <= m[key] <= 1.0
        assert sum(o[variant]["tp"] for o in r["obstacles"]) == pooled["tp"]
        for key in ("accuracy", "recall", "precision"):
            assert 0.0 <= pooled[key] <= 1.0
    json.dumps(r, allow_nan=False)  # strict JSON (undefined ratios are None, never NaN)


def test_metrics_match_saved_arrays(sc3_run):
    r, a, _ = sc3_run
    T, V = a["truth"], a["values"]
    assert T.shape == V.shape == (2, 512) and T.dtype == bool
    assert 0 < T.sum() < T.size  # both classes occur
    for thr, variant in ((0.0, "no_margin"), (float(a["margin"]), "with_margin")):
        P = V < thr
        tp, tn = int((P & T).sum()), int((~P & ~T).sum())
        pooled = r["pooled"][variant]
        assert pooled["accuracy"] == pytest.approx((tp + tn) / T.size)
        assert pooled["recall"] == pytest.approx(tp / T.sum())
        assert pooled["precision"] == pytest.approx(tp / P.sum())
        for k in range(2):
            acc = ((P[k] & T[k]).sum() + (~P[k] & ~T[k]).sum()) / T.shape[1]
            assert r["obstacles"][k][variant]["accuracy"] == pytest.approx(acc)


def test_truth_is_in_collision_of_the_one_obstacle_world(sc3_run):
    _, a, _ = sc3_run
    s = get("sc3")
    chk = ExactChecker(s)
    q = grid_points(s.lower, s.upper, 8)
    np.testing.assert_array_equal(a["q"], q)
    for k, g in enumerate(a["G"]):
        world = World("sc3", [Obstacle("sphere", g)])
        np.testing.assert_array_equal(a["truth"][k], chk.in_collision(q, world))


def test_margin_never_lowers_recall(sc3_run):
    r, _, _ = sc3_run
    nm, wm = r["pooled"]["no_margin"], r["pooled"]["with_margin"]
    assert wm["recall"] >= nm["recall"]
    assert wm["tp"] + wm["fp"] >= nm["tp"] + nm["fp"]  # more predicted collisions
    for o in r["obstacles"]:
        if o["no_margin"]["recall"] is not None:
            assert o["with_margin"]["recall"] >= o["no_margin"]["recall"]


def test_validation_stream_is_seeded_and_disjoint_from_the_dataset():
    s = get("sc3")
    G = validation_obstacles("sc3", 3, seed=0)
    np.testing.assert_array_equal(G, validation_obstacles("sc3", 3, seed=0))
    assert not np.allclose(G, validation_obstacles("sc3", 3, seed=1))
    assert len(VALIDATION_SPAWN_KEY) == 2  # generate/train use one-word keys
    for k in range(8):  # the streams of dataset shards k (and train's key (1,))
        shard = s.sample_obstacles(3, np.random.default_rng(np.random.SeedSequence(0, spawn_key=(k,))))
        assert not np.isclose(G[:, None, :], shard[None]).all(-1).any()


def test_exact_truth_process_pool_matches_single_process():
    s = get("sc3")
    q = grid_points(s.lower, s.upper, 6)
    G = validation_obstacles("sc3", 2, seed=3)
    one = exact_truth("sc3", q, G, n_workers=1)
    pool = exact_truth("sc3", q, G, n_workers=2, chunk=64)
    np.testing.assert_array_equal(one, pool)


def test_batched_truth_option(sc3_run, tmp_path):
    _, a, models = sc3_run
    r = validate_system("sc3", models, n_obstacles=2, grid=8, seed=7, truth="batched",
                        arrays_path=tmp_path / "b.npz")
    assert r["truth"] == "batched"
    b = np.load(tmp_path / "b.npz")
    assert (b["truth"] == a["truth"]).mean() > 0.999


def test_clear_errors(tmp_path):
    with pytest.raises(FileNotFoundError, match=r"sphere\.safetensors.*train"):
        validate_system("sc3", tmp_path / "nothing", n_obstacles=1, grid=4)
    make_models(tmp_path / "m", steps=0)
    (tmp_path / "m" / "self.safetensors").unlink()
    with pytest.raises(FileNotFoundError, match=r"self\.safetensors"):
        validate_system("sc3", tmp_path / "m", n_obstacles=1, grid=4)
    with pytest.raises(ValueError, match="unknown system 'nope'"):
        validate_system("nope", tmp_path / "m")
    with pytest.raises(ValueError, match="truth"):
        validate_system("sc3", tmp_path / "m", truth="guess")
    with pytest.raises(ValueError, match="smaller grid"):
        validate_system("arm6", tmp_path / "m", grid=32)


def test_validation_table_has_ours_and_the_papers(sc3_run, tmp_path):
    r, _, _ = sc3_run
    other = json.loads(json.dumps(r))
    other["system"] = "arm6"
    paths = validation_table({"sc3": r, "arm6": other}, tmp_path / "tables")
    md, tex = paths["md"].read_text(), paths["tex"].read_text()
    ours = f"{100 * r['pooled']['no_margin']['accuracy']:.1f}"
    ours_m = f"{100 * r['pooled']['with_margin']['recall']:.1f}"
    for text in (md, tex):
        assert f"{ours} (97)" in text  # SC3 accuracy: ours (paper)
        assert ours_m in text
        for sys_id, vals in PAPER_VALIDATION.items():
            assert sys_id.upper() in text
            for v in vals.values():
                assert f"({v})" in text
        assert "ARM6" in text
    assert md.index("SC3") < md.index("SC4") < md.index("MR") < md.index("WD") < md.index("ARM6")
    assert r"\begin{tabular}" in tex and "Precision [\\%]" in tex
    with paths["csv"].open() as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 6  # 2 variants x 3 metrics
    acc = next(x for x in rows if x["variant"] == "no_margin" and x["metric"] == "accuracy")
    assert float(acc["SC3"]) == pytest.approx(100 * r["pooled"]["no_margin"]["accuracy"], abs=1e-3)
    assert acc["SC3_paper"] == "97" and acc["WD_paper"] == "98" and acc["WD"] == ""
    prec = next(x for x in rows if x["variant"] == "no_margin" and x["metric"] == "precision")
    assert [prec[f"{s}_paper"] for s in ("SC3", "SC4", "MR", "WD")] == ["68", "80", "87", "76"]


def _stage():
    spec = importlib.util.spec_from_file_location("validate_stage", ROOT / "stages" / "validate.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_validate_stage_and_table(tmp_path, monkeypatch):
    make_models(tmp_path / "results" / "sc3" / "models", steps=0)
    (tmp_path / "params.yaml").write_text(
        "scale: quick\nseed: 5\n"
        "scales:\n  quick: {validate: {grid: 6}}\n  paper: {validate: {grid: 32}}\n"
        "systems:\n  obstacles:\n    sc3: {rho: [0.15, 0.55], z: [0.0, 0.6], r: [0.03, 0.10]}\n"
        "validate:\n  n_obstacles: 2\n  grid: ${scales.${scale}.validate.grid}\n"
        "  truth: batched\n  n_workers: 1\n")
    monkeypatch.chdir(tmp_path)
    stage = _stage()
    stage.main(["system=sc3"])
    r = json.loads((tmp_path / "results" / "sc3" / "validation.json").read_text())
    assert r["grid"] == 6 and r["n_obstacles"] == 2 and r["seed"] == 5 and r["truth"] == "batched"
    stage.main(["system=sc3", "validate.n_obstacles=1"])
    assert json.loads((tmp_path / "results" / "sc3" / "validation.json").read_text())["n_obstacles"] == 1
    stage.main(["table"])
    assert set(load_validation_results(tmp_path / "results")) == {"sc3"}
    for ext in ("md", "tex", "csv"):
        assert (tmp_path / "results" / "tables" / f"validation.{ext}").stat().st_size > 0
    with pytest.raises(ValueError, match="usage"):
        stage.main([])
    # no validate section: n_obstacles and grid from the scale preset, truth defaults to exact
    (tmp_path / "params.yaml").write_text(
        "scale: quick\nseed: 1\nscales:\n  quick: {validate: {n_obstacles: 1, grid: 4}}\n")
    stage.main(["system=sc3"])
    r = json.loads((tmp_path / "results" / "sc3" / "validation.json").read_text())
    assert (r["grid"], r["n_obstacles"], r["truth"], r["seed"]) == (4, 1, "exact", 1)


def test_bench_field_cli_json(capsys, tmp_path):
    args = ["bench", "field", "--system", "sc3", "--models", str(tmp_path / "none"),
            "--calls", "200", "--calls-256", "20", "--repeats", "2", "--threads", "1", "--json"]
    assert main(args) == 0
    r = json.loads(capsys.readouterr().out)
    assert r["system"] == "sc3" and r["trained"] is False and "untrained" in r["source"]
    for key in ("batch1_value_grad", "batch1_value", "batch256_value_grad"):
        assert r[key]["median_us"] > 0 and r[key]["p95_us"] >= r[key]["median_us"]
    assert r["values_1e5"]["median_ms"] > 0
    assert r["targets"] == {"batch1_value_grad_us": 30.0, "values_1e5_ms": 50.0}
    make_models(tmp_path / "m", steps=0)
    assert main(["bench", "field", "--system", "sc3", "--models", str(tmp_path / "m"),
                 "--calls", "50", "--calls-256", "5", "--repeats", "1", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["trained"] is True
    assert main(["bench", "field", "--system", "mr", "--obstacles", "2"]) == 2
