"""Tests of the nSCDF network, training, persistence, the combined field and metrics."""

from __future__ import annotations

import itertools
import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import torch

from nscdf.learn.field import NeuralSCDF, calibrate_margin
from nscdf.learn.metrics import accuracy, classification_metrics, precision, recall
from nscdf.learn.model import SCDFNet, load_model, save_model, update_card
from nscdf.learn.train import split_by_obstacle, train_model
from nscdf.plan.field import DistanceField
from nscdf.scdf.analytic import BallCObstacle
from nscdf.scdf.dataset import ShardSpec, generate_shard


@pytest.fixture(scope="module")
def disc_data() -> pd.DataFrame:
    obst = BallCObstacle(np.zeros(2), np.ones(2), n=16)
    spec = ShardSpec(index=0, start=0, stop=20, n_samples=100, grid=16, seed=0, dof=2, n_geom=3)
    return generate_shard(spec, obst.sample_obstacles, obst.label_grid, obst.label_points,
                          obst.lower, obst.upper)


def _nets(seed: int = 0) -> tuple[SCDFNet, SCDFNet]:
    torch.manual_seed(seed)
    obs = SCDFNet(3, 4, 128, mean=np.r_[0.1, -0.2, 0.0, 0.3, 0.2, 0.1, 0.2],
                  std=np.r_[0.5, 0.6, 0.7, 0.3, 0.3, 0.3, 0.1])
    slf = SCDFNet(3, 0, 32, mean=np.zeros(3), std=np.full(3, 0.8))
    return obs, slf


OBSTACLES = np.array([[0.3, 0.1, 0.2, 0.05], [0.1, 0.4, 0.0, 0.1]])


# ----------------------------------------------------------------------------- training


def test_split_is_by_obstacle(disc_data) -> None:
    ids = disc_data.obstacle_id.to_numpy()
    tr, te = split_by_obstacle(ids, 0.1, seed=0)
    assert tr.size + te.size == ids.size
    assert set(ids[tr]).isdisjoint(ids[te])
    assert len(set(ids[te])) == 2


def test_training_lowers_loss(disc_data) -> None:
    _, hist = train_model(disc_data, dof=2, n_geom=3, hidden=32, lr=3e-3, batch_size=256,
                              max_epochs=40, patience=40, seed=0, device="cpu")
    var = float(disc_data.sdf.var())
    assert hist.epochs == 40 and not hist.stopped_early
    assert hist.train_loss[-1] < 0.2 * hist.train_loss[0]
    assert min(hist.test_loss) < 0.2 * var
    # the returned weights are those of the best test epoch
    assert hist.best_epoch == int(np.argmin(hist.test_loss))


def test_early_stopping_on_stalled_test_loss() -> None:
    rng = np.random.default_rng(0)
    n = 2000
    ids = np.repeat(np.arange(20), n // 20)
    x = rng.normal(size=(n, 3)).astype(np.float32)
    y = rng.normal(size=n).astype(np.float32)  # pure noise: nothing generalises
    calls = []
    model, hist = train_model((ids, x, y), dof=2, n_geom=1, hidden=64, lr=1e-2,
                              batch_size=128, max_epochs=300, patience=5, seed=0,
                              device="cpu", progress=lambda *a: calls.append(a))
    assert hist.stopped_early and hist.epochs < 300
    assert hist.epochs == hist.best_epoch + 1 + 5
    assert len(calls) == hist.epochs
    te = np.isin(ids, ids[split_by_obstacle(ids, 0.1, 0)[1]])
    with torch.no_grad():
        mse = float(torch.mean((model(torch.from_numpy(x[te])) - torch.from_numpy(y[te])) ** 2))
    assert mse == pytest.approx(hist.test_loss[hist.best_epoch], rel=1e-5)


def test_training_is_deterministic(disc_data) -> None:
    kw = {"dof": 2, "n_geom": 3, "hidden": 16, "batch_size": 512, "max_epochs": 3, "seed": 5,
          "device": "cpu"}
    m1, h1 = train_model(disc_data, **kw)
    m2, h2 = train_model(disc_data, **kw)
    assert h1.test_loss == h2.test_loss
    for (k, a), b in zip(m1.state_dict().items(), m2.state_dict().values(), strict=True):
        assert torch.equal(a, b), k


def test_training_rejects_bad_data() -> None:
    x = np.zeros((10, 3), np.float32)
    with pytest.raises(ValueError, match=r"shape \(N, 4\)"):
        train_model((np.zeros(10), x, np.zeros(10)), dof=2, n_geom=2)
    x[0, 0] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        train_model((np.zeros(10), x, np.zeros(10)), dof=2, n_geom=1)


# ----------------------------------------------------------------------------- persistence


def test_save_load_roundtrip_is_bit_identical(tmp_path: Path) -> None:
    obs, _ = _nets()
    path = tmp_path / "models" / "sphere.safetensors"
    save_model(path, obs, {"train_loss": 0.1, "test_loss": 0.2, "epochs": 7})
    loaded, card = load_model(path)
    sd0, sd1 = obs.state_dict(), loaded.state_dict()
    assert sd0.keys() == sd1.keys()
    for k in sd0:
        assert sd0[k].dtype == sd1[k].dtype and torch.equal(sd0[k], sd1[k]), k
    assert card["architecture"]["hidden"] == 128 and card["architecture"]["n_geom"] == 4
    assert card["margin"] == 0.0 and card["epochs"] == 7
    assert card["normalisation"]["std"] == obs.in_std.tolist()
    x = torch.randn(8, 7)
    assert torch.equal(obs.eval()(x), loaded(x))
    update_card(path, margin=0.03)
    assert json.loads(path.with_suffix(".json").read_text())["margin"] == 0.03
    with pytest.raises(ValueError, match="safetensors"):
        save_model(tmp_path / "m.pt", obs)


def test_base_yaw_features_fold_into_the_field_and_round_trip(tmp_path: Path) -> None:
    torch.manual_seed(3)
    net = SCDFNet(3, 4, 64, features="base_yaw", yaw_sign=-1.0)
    rng = np.random.default_rng(0)
    q, g = rng.uniform(-1, 1, (50, 3)), rng.uniform(-0.5, 0.5, (50, 4))
    x = np.concatenate([q, g], axis=1)
    f = net.feature_array(x)  # q0 + phi (yaw_sign -1), then (rho, phi, z, r)
    phi = np.arctan2(g[:, 1], g[:, 0])
    np.testing.assert_allclose(f[:, 0], q[:, 0] + phi)
    np.testing.assert_allclose(f[:, 3:5], np.stack([np.hypot(g[:, 0], g[:, 1]), phi], 1))
    np.testing.assert_allclose(f[:, [1, 2, 5, 6]], x[:, [1, 2, 5, 6]])
    net.set_normalisation(f.mean(0), f.std(0))
    with torch.no_grad():
        t = net.featurize(torch.as_tensor(x, dtype=torch.float64)).numpy()
    np.testing.assert_allclose(t, f, atol=1e-12)
    # turning obstacle and joint 0 together changes nothing the network sees
    turn = 0.4
    c, s_ = np.cos(turn), np.sin(turn)
    g2 = g.copy()
    g2[:, 0], g2[:, 1] = c * g[:, 0] - s_ * g[:, 1], s_ * g[:, 0] + c * g[:, 1]
    q2 = q.copy()
    q2[:, 0] -= turn  # yaw_sign -1: the joint turns the arm the other way
    keep = np.abs(phi + turn) < np.pi  # the bearing does not wrap around
    f2 = net.feature_array(np.concatenate([q2, g2], axis=1))
    np.testing.assert_allclose(f2[keep][:, [0, 1, 2, 3, 5, 6]], f[keep][:, [0, 1, 2, 3, 5, 6]],
                               atol=1e-12)
    # the field folds the map into first-layer offsets: same values as the module
    path = tmp_path / "sphere.safetensors"
    save_model(path, net)
    loaded, card = load_model(path)
    assert card["architecture"]["features"] == "base_yaw" and loaded.yaw_sign == -1.0
    field = NeuralSCDF(loaded, g[:5], None)
    vals, _ = field.components(q)
    xs = np.concatenate([np.repeat(q, 5, 0), np.tile(g[:5], (len(q), 1))], 1)
    with torch.no_grad():
        ref = loaded(torch.as_tensor(xs, dtype=torch.float32)).numpy().reshape(len(q), 5)
    np.testing.assert_allclose(vals, ref, atol=2e-5)
    with pytest.raises(ValueError, match="unknown input features"):
        SCDFNet(3, 4, 8, features="polar")
    with pytest.raises(ValueError, match=r"\(x, y\)"):
        SCDFNet(3, 0, 8, features="base_yaw")


def test_base_yaw_sign_of_the_systems() -> None:
    from nscdf import systems
    from nscdf.learn.training_stage import base_yaw_sign

    for sid in ("sc3", "sc4", "wd", "arm6"):
        assert base_yaw_sign(systems.get(sid)) == 1.0  # joint 0 about +z in every URDF


# ----------------------------------------------------------------------------- field


def test_field_protocol_min_and_paths_agree() -> None:
    obs, slf = _nets()
    field = NeuralSCDF(obs, OBSTACLES, slf, margin=0.01, dtype=np.float64)
    assert isinstance(field, DistanceField) and field.dim == 3 and field.margin == 0.01
    q = np.random.default_rng(0).uniform(-1, 1, size=(50, 3))
    vals, grads = field.components(q)
    assert vals.shape == (50, 3) and grads.shape == (50, 3, 3)
    # components equal the networks themselves
    with torch.no_grad():
        qt = torch.from_numpy(q).float()
        ref = [obs(torch.cat([qt, torch.from_numpy(g).float().expand(50, 4)], 1))
               for g in OBSTACLES] + [slf(qt)]
    np.testing.assert_allclose(vals, torch.stack(ref, 1).numpy(), atol=1e-5)
    # min combination (eq. 4) and gradient of the minimiser
    v, gr = field.value_and_grad(q)
    np.testing.assert_array_equal(field(q), vals.min(axis=1))
    np.testing.assert_array_equal(v, vals.min(axis=1))
    np.testing.assert_allclose(gr, grads[np.arange(50), vals.argmin(axis=1)], atol=1e-12)
    assert len(set(vals.argmin(axis=1))) > 1  # several components are minimal somewhere
    # batch-1 fast path and the torch path agree with the numpy batch path
    v1, g1 = field.value_and_grad(q[3:4])
    assert v1[0] == pytest.approx(v[3], abs=1e-12)
    np.testing.assert_allclose(g1[0], gr[3], atol=1e-12)
    assert field(q[3:4])[0] == pytest.approx(v[3], abs=1e-12)
    big = NeuralSCDF(obs, OBSTACLES, slf, dtype=np.float64, torch_threshold=1, chunk=16)
    vt, gt = big.value_and_grad(q)
    np.testing.assert_allclose(vt, v, atol=1e-5)
    np.testing.assert_allclose(gt, gr, atol=1e-4)
    np.testing.assert_allclose(big(q), v, atol=1e-5)
    np.testing.assert_allclose(big.components(q)[0], vals, atol=1e-5)


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_compiled_small_batch_path_equals_numpy_path(dtype) -> None:
    """The numba small-batch kernels evaluate the numpy path's algebra: same values, same
    minimising component's gradient, for batch 1, small batches (the kernel's own loops up to
    ``_SMALL_ROWS`` rows, BLAS beyond) and an obstacle-free field."""
    from nscdf.learn.field import _SMALL_ROWS

    obs, slf = _nets()
    q = np.random.default_rng(7).uniform(-1, 1, size=(300, 3))
    tol = 1e-5 if dtype == np.float32 else 1e-12
    for obstacles, o in ((OBSTACLES, obs), (None, None)):
        nb = NeuralSCDF(o, obstacles, slf, dtype=dtype)
        ref = NeuralSCDF(o, obstacles, slf, dtype=dtype, small_batch="numpy")
        k = nb.n_components
        assert 10 * k <= _SMALL_ROWS < 37 * k  # both branches of _nb_values
        for rows in (q[:1], q[:2], q[:10], q[:37], q):
            v, g = nb.value_and_grad(rows)
            vr, gr = ref.value_and_grad(rows)
            assert v.dtype == dtype and g.dtype == dtype and g.shape == rows.shape
            np.testing.assert_allclose(v, vr, atol=tol)
            np.testing.assert_allclose(g, gr, atol=tol)
            np.testing.assert_allclose(nb(rows), ref(rows), atol=tol)
    # a non-contiguous view is accepted
    np.testing.assert_allclose(nb(q[::3]), ref(q[::3]), atol=tol)
    with pytest.raises(ValueError, match="small_batch"):
        NeuralSCDF(obs, OBSTACLES, slf, small_batch="fortran")


class _Plain:
    """The same field without its compiled tracers (the tracing functions then loop)."""

    def __init__(self, f: NeuralSCDF) -> None:
        self._f, self.dim, self.margin = f, f.dim, f.margin

    def __call__(self, q):
        return self._f(q)


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_compiled_tracing_equals_the_step_loop(dtype) -> None:
    """``trace_segments`` / ``trace_chains`` give exactly what the op-by-op loops of
    nscdf.plan.tracing give with the same field: verdicts, evaluation counts, chain balls."""
    from nscdf.plan.tracing import segments_free, trace_chains

    obs, slf = _nets()
    rng = np.random.default_rng(3)
    lo, hi = -np.ones(3), np.ones(3)
    a = rng.uniform(-0.9, 0.9, (40, 3))
    b = np.clip(a + rng.normal(0, 0.5, (40, 3)), -0.95, 0.95)
    b[0] = 1.5  # outside the limits: fails without tracing
    b[1] = a[1]  # zero length
    end_r, start_r = rng.uniform(0, 0.2, 40), rng.uniform(0, 0.2, 40)
    n_free = n_chains = 0
    for obstacles, o, margin in ((OBSTACLES, obs, 0.02), (None, None, 0.0)):
        f = NeuralSCDF(o, obstacles, slf, margin=margin, dtype=dtype)
        plain = _Plain(f)
        for er in (None, end_r):
            got = segments_free(f, a, b, lo, hi, end_radius=er, eps=1e-3)
            ref = segments_free(plain, a, b, lo, hi, end_radius=er, eps=1e-3)
            np.testing.assert_array_equal(got[0], ref[0])
            assert got[1] == ref[1] > 0
            assert not got[0][0]
            n_free += int(got[0].sum())
            # known values at the starts replace the first step's evaluations: same verdicts
            fa = np.asarray(f(a), dtype=float)
            for fld in (f, plain):
                known = segments_free(fld, a, b, lo, hi, end_radius=er, eps=1e-3, start_value=fa)
                np.testing.assert_array_equal(known[0], ref[0])
                assert known[1] == ref[1] - 39  # segment 0 is never traced (outside the box)
        for er, sr in ((None, None), (end_r, start_r)):
            got = trace_chains(f, a[1:], b[1:], end_radius=None if er is None else er[1:],
                               start_radius=None if sr is None else sr[1:])
            ref = trace_chains(plain, a[1:], b[1:], end_radius=None if er is None else er[1:],
                               start_radius=None if sr is None else sr[1:])
            for x, y in zip(got, ref, strict=True):
                assert (x is None) == (y is None)
                if x is not None:
                    np.testing.assert_array_equal(x[0], y[0])
                    np.testing.assert_array_equal(x[1], y[1])
                    n_chains += 1
    assert 0 < n_free < 4 * 40 and n_chains > 0, (n_free, n_chains)
    with pytest.raises(ValueError, match="NaN"):
        f.trace_segments(np.full((1, 3), np.nan), np.ones((1, 3)), np.ones(1), np.zeros(1, int),
                         0.0, 1e-4, 10)
    with pytest.raises(ValueError, match="start_value"):
        segments_free(f, a, b, lo, hi, start_value=np.zeros(3))


def test_bf16_large_batch_path_is_close_to_fp32_and_small_batches_stay_exact() -> None:
    obs, slf = _nets()
    q = np.random.default_rng(5).uniform(-1, 1, size=(3000, 3)).astype(np.float32)
    ref = NeuralSCDF(obs, OBSTACLES, slf, torch_threshold=1)
    bf = NeuralSCDF(obs, OBSTACLES, slf, torch_threshold=1000, large_batch_precision="bf16")
    v_ref, g_ref = ref.value_and_grad(q)
    v_bf, g_bf = bf.value_and_grad(q)
    scale = np.abs(v_ref).max()
    dev = np.abs(v_bf - v_ref)
    assert dev.max() <= 0.02 * scale  # bf16: 8-bit mantissa, fp32 accumulation
    assert dev.max() > 0.0  # it really ran in reduced precision
    assert np.median(np.abs(g_bf - g_ref)) <= 0.02 * np.abs(g_ref).max()
    # below torch_threshold the numpy float32 path is used: identical to the reference
    np.testing.assert_allclose(bf(q[:10]), ref.value_and_grad(q[:10])[0], atol=1e-6)
    with pytest.raises(ValueError, match="large_batch_precision"):
        NeuralSCDF(obs, OBSTACLES, slf, large_batch_precision="fp8")


def test_gradient_matches_finite_differences_and_autograd() -> None:
    obs, slf = _nets(1)
    field = NeuralSCDF(obs, OBSTACLES, slf, dtype=np.float64)
    q = np.random.default_rng(3).uniform(-1, 1, size=(20, 3))
    _, g = field.value_and_grad(q)
    eps = 1e-6
    fd = np.stack([(field(q + eps * e) - field(q - eps * e)) / (2 * eps) for e in np.eye(3)], 1)
    # ReLU kinks or a change of minimiser inside +-eps are rare; require 18 of 20 rows
    close = np.all(np.abs(fd - g) < 1e-5 * (1 + np.abs(g)), axis=1)
    assert close.sum() >= 18
    # autograd of the double-precision torch model on the minimising component
    _, comp_g = field.components(q)
    win = field.components(q)[0].argmin(axis=1)
    obs64, slf64 = obs.double(), slf.double()
    for i in range(20):
        qt = torch.tensor(q[i : i + 1], requires_grad=True)
        if win[i] < 2:
            out = obs64(torch.cat([qt, torch.tensor(OBSTACLES[win[i]][None])], 1))
        else:
            out = slf64(qt)
        (auto,) = torch.autograd.grad(out.sum(), qt)
        np.testing.assert_allclose(g[i], auto.numpy()[0], atol=1e-10)
        np.testing.assert_allclose(comp_g[i, win[i]], auto.numpy()[0], atol=1e-10)


def test_self_network_over_coordinate_groups(tmp_path: Path) -> None:
    """A self network with ``groups`` (mr: one robot's two joints) is one component per
    group, ``psi_self(q) = min_k net(q[group_k])``: values, gradients (zero outside the
    minimising group) and every evaluation path equal the 2-D network itself; the groups
    round-trip through save/load and bad groups are refused."""
    torch.manual_seed(4)
    obs = SCDFNet(4, 1, 128, mean=np.r_[0.0, 0.1, -0.1, 0.2, 0.7], std=np.r_[0.9, 0.8, 0.9, 0.8, 0.2])
    slf = SCDFNet(2, 0, 32, mean=np.r_[0.1, -0.1], std=np.r_[0.8, 0.9], groups=[[0, 1], [2, 3]])
    save_model(tmp_path / "self.safetensors", slf)
    slf, card = load_model(tmp_path / "self.safetensors")
    assert slf.groups == ((0, 1), (2, 3)) and card["architecture"]["groups"] == [[0, 1], [2, 3]]
    q = np.random.default_rng(5).uniform(-2, 2, size=(64, 4))
    with torch.no_grad():
        qt = torch.from_numpy(q).float()
        ref = torch.stack([obs(torch.cat([qt, torch.full((64, 1), 0.6)], 1)),
                           slf(qt[:, :2]), slf(qt[:, 2:])], 1).numpy()
    for kw in ({}, {"small_batch": "numpy"}, {"torch_threshold": 1, "chunk": 8}):
        field = NeuralSCDF(obs, np.array([[0.6]]), slf, dtype=np.float64, **kw)
        assert field.dim == 4 and field.n_components == 3
        vals, grads = field.components(q)
        np.testing.assert_allclose(vals, ref, atol=1e-5)
        assert np.all(grads[:, 1, 2:] == 0) and np.all(grads[:, 2, :2] == 0)
        for rows in (q[:1], q[:5], q[:20], q):  # fused kernel, small loops, BLAS
            v, g = field.value_and_grad(rows)
            win = ref[: len(rows)].argmin(axis=1)
            np.testing.assert_allclose(v, ref[: len(rows)].min(axis=1), atol=1e-5)
            np.testing.assert_allclose(g, grads[np.arange(len(rows)), win], atol=1e-4)
            np.testing.assert_allclose(field(rows), v, atol=1e-5)
    assert {0, 1, 2} <= set(ref.argmin(axis=1).tolist())  # every component wins somewhere
    # the gradient of the self component is the 2-D network's autograd gradient
    field = NeuralSCDF(None, None, slf, dtype=np.float64)
    assert field.dim == 4 and field.n_components == 2
    _, g = field.value_and_grad(q)
    x = torch.tensor(q[:, 2:], requires_grad=True)
    (auto,) = torch.autograd.grad(slf.double()(x).sum(), x)
    rows = field.components(q)[0].argmin(axis=1) == 1
    np.testing.assert_allclose(g[rows, 2:], auto.numpy()[rows], atol=1e-10)
    with pytest.raises(ValueError, match="groups"):
        SCDFNet(2, 0, 32, groups=[[0, 1], [1, 2]])  # overlapping
    with pytest.raises(ValueError, match="groups"):
        SCDFNet(2, 1, 32, groups=[[0, 1], [2, 3]])  # an obstacle network
    with pytest.raises(ValueError, match="groups"):
        NeuralSCDF(SCDFNet(3, 1, 128), np.array([[0.6]]), slf)  # group index 3 of a 3-D field


def test_field_rejects_bad_inputs() -> None:
    obs, slf = _nets()
    field = NeuralSCDF(obs, OBSTACLES, slf)
    with pytest.raises(ValueError, match=r"shape \(B, 3\)"):
        field(np.zeros((2, 4)))
    with pytest.raises(ValueError, match=r"shape \(B, 3\)"):
        field.value_and_grad(np.zeros(3))
    with pytest.raises(ValueError, match="NaN"):
        field.value_and_grad(np.array([[0.0, np.nan, 0.0]]))
    with pytest.raises(ValueError, match=r"\(K, 4\)"):
        NeuralSCDF(obs, np.zeros((2, 3)), slf)
    with pytest.raises(ValueError, match="n_geom = 0"):
        NeuralSCDF(obs, OBSTACLES, obs)
    only_self = NeuralSCDF(None, None, slf)
    assert only_self.n_components == 1 and only_self(np.zeros((4, 3))).shape == (4,)


# ----------------------------------------------------------------------------- margin/metrics


def test_calibrated_margin_covers_999_permille() -> None:
    rng = np.random.default_rng(0)
    true = rng.uniform(0.0, 1.0, 20000)
    coll = rng.uniform(size=20000) < 0.2
    pred = true + rng.normal(scale=0.01, size=20000) + 0.005
    cal = calibrate_margin(pred, true, coll, confidence=0.999, centres="free")
    assert cal.exact_guarantee and cal.n_free == int((~coll).sum()) and cal.n_colliding == 0
    assert 0.005 + 0.01 * 2.9 < cal.margin < 0.005 + 0.01 * 3.5  # ~ 3.09 sigma quantile
    fresh = rng.uniform(0.0, 1.0, 200000)
    fresh_pred = fresh + rng.normal(scale=0.01, size=200000) + 0.005
    assert np.mean(fresh_pred - cal.margin > fresh) < 0.002
    small = calibrate_margin(pred[:100], true[:100], coll[:100], centres="free")
    assert not small.exact_guarantee
    assert small.margin == pytest.approx(np.max((pred - true)[:100][~coll[:100]]))
    conservative = calibrate_margin(true - 0.1, true, coll, centres="free")
    assert conservative.margin == 0.0
    with pytest.raises(ValueError, match="NaN"):
        calibrate_margin(np.array([np.nan]), np.zeros(1), np.zeros(1, bool))
    with pytest.raises(ValueError, match="centres must be one of"):
        calibrate_margin(pred, true, coll, centres="colliding")


def _mixture(rng, n, missed=0.03):
    """Held-out-like samples: 80 % free (field = SCDF + noise), 20 % colliding (SCDF < 0),
    of which ``missed`` read as free: field uniform in (0, 0.3) (a thin obstacle the net
    smooths away)."""
    coll = rng.uniform(size=n) < 0.2
    true = np.where(coll, rng.uniform(-0.5, 0.0, n), rng.uniform(0.0, 1.0, n))
    pred = true + rng.normal(scale=0.01, size=n) + 0.005
    miss = coll & (rng.uniform(size=n) < missed)
    pred[miss] = rng.uniform(0.0, 0.3, int(miss.sum()))
    return pred, true, coll


def test_margin_over_all_centres_bounds_balls_at_colliding_configurations() -> None:
    """centres='all' (default): the ball psi(c) - delta at a random configuration, free or
    not, is safe w.p. >= p on fresh samples; the free-only margin of the same data is not
    (its balls at missed colliding configurations are unsafe), and the colliding samples
    the field reads as free with the margin are at most (1 - p) / P(colliding)."""
    rng = np.random.default_rng(1)
    pred, true, coll = _mixture(rng, 40000)
    cal = calibrate_margin(pred, true, coll, confidence=0.999)
    free_only = calibrate_margin(pred, true, coll, confidence=0.999, centres="free")
    assert cal.centres == "all" and cal.exact_guarantee
    assert cal.n_colliding == int(coll.sum()) and cal.n_free == int((~coll).sum())
    assert free_only.margin < 0.06 < cal.margin < 0.3
    assert cal.colliding_above_margin <= 0.001 / coll.mean() + 0.002
    assert free_only.colliding_above_margin > 0.02

    f_pred, f_true, f_coll = _mixture(rng, 400000)

    def unsafe(margin):
        r = f_pred - margin
        return np.mean(np.where(f_coll, r > 0, r > f_true))

    assert unsafe(cal.margin) < 0.0015
    assert unsafe(free_only.margin) > 0.005
    assert cal.violation_rate <= 0.001


def test_metrics_on_a_hand_example() -> None:
    pred = np.array([-0.2, -0.1, 0.05, 0.3, -0.4, 0.02])
    coll = np.array([True, False, True, False, True, False])
    # predicted colliding (< 0): rows 0, 1, 4 -> TP = 2 (0, 4), FP = 1 (1), FN = 1 (2)
    assert accuracy(pred, coll) == pytest.approx(4 / 6)
    assert recall(pred, coll) == pytest.approx(2 / 3)
    assert precision(pred, coll) == pytest.approx(2 / 3)
    m = classification_metrics(pred, coll, margin=0.1)  # rows 2, 5 become predicted too
    assert (m["tp"], m["fp"], m["fn"], m["tn"]) == (3, 2, 0, 1)
    assert m["recall"] == 1.0 and m["precision"] == pytest.approx(0.6)
    assert np.isnan(precision(np.ones(3), np.zeros(3, bool)))
    with pytest.raises(ValueError, match="both be"):
        accuracy(pred, coll[:3])


def test_compiled_connect_equals_the_op_by_op_connect() -> None:
    """The learned field's ``connect_ends`` (one compiled call for the end values, ball
    scans and traced links of a PBRM query) answers every query exactly as the planner's
    op-by-op path: traced ends, hybrid ends (inside the margin, linked by checked segments)
    and ``checked_ends``; each hybrid end gets its own nearest surfaces (one checker call
    per end, never one first-free call over both ends' segments); with lazy and with
    eager link tracing."""
    from nscdf.plan import PBRMPlanner, build_roadmap
    from nscdf.plan.ompl_adapters import densify

    obs, slf = _nets(1)
    lo, hi = -np.ones(3), np.ones(3)
    rng = np.random.default_rng(2)
    pts = rng.uniform(-0.95, 0.95, (4000, 3))
    with torch.no_grad():  # scale and lift the random networks: the obstacles' field
        # positive on about 60 % of the box (values ~0.5), self-collision nowhere
        obs.net[-1].weight *= 10.0
        v = NeuralSCDF(obs, OBSTACLES, None)(pts)
        obs.net[-1].bias -= float(np.quantile(v, 0.4))
        slf.net[-1].bias += 10.0
    f = NeuralSCDF(obs, OBSTACLES, slf, margin=0.03)
    rm = build_roadmap(f, lo, hi, n_balls=80, rng=0)
    calls: list[int] = []

    def checker(a, b):  # free where every densified state has a positive field value
        calls.append(len(a))
        out = np.zeros(len(a), dtype=bool)
        for k in range(len(a)):
            out[k] = bool((f(densify(np.stack([a[k], b[k]]), 0.02)) > 0).all())
            if out[k]:
                break  # first free one, nearest first (as the project's checkers do)
        return out

    v = f(pts)
    traced, hybrid = pts[v > f.margin + 0.02], pts[(v > 0.005) & (v < f.margin)]
    assert len(traced) > 20 and len(hybrid) > 10
    queries = [(traced[i], traced[i + 1]) for i in range(0, 20, 2)]
    queries += [(hybrid[i], traced[i]) for i in range(5)]
    queries += [(hybrid[i], hybrid[i + 5]) for i in range(5)]
    n_hybrid_both = n_ok = 0
    for star, lazy in itertools.product((False, True), (True, False)):
        planners = [PBRMPlanner(f, lo, hi, rm, star=star, segment_checker=checker,
                                compiled_connect=c, rrt_time=0.0, lazy_links=lazy)
                    for c in (True, False)]
        assert planners[0]._connect_ends is not None and planners[1]._connect_ends is None
        for s, g in queries:
            for checked in (False, True):
                res, seen = [], []
                for p in planners:
                    calls.clear()
                    res.append(p.plan(s, g, checked_ends=checked))
                    seen.append(list(calls))
                a, b = res
                assert a.success == b.success and a.message == b.message
                assert a.n_collision_checks == b.n_collision_checks
                assert seen[0] == seen[1]
                if a.success:
                    n_ok += 1
                    np.testing.assert_array_equal(a.path, b.path)
                    np.testing.assert_array_equal(a.corridor_radii, b.corridor_radii)
                assert all(n <= planners[0].k_neighbors for n in seen[0][:2])
                n_hybrid_both += checked and len(seen[0]) >= 2
    assert n_hybrid_both > 0 and n_ok > len(queries) * 4, n_ok  # of 8 x 20 answers


# ------------------------------------------------------------------ folded large batches


def _box_points(rng, lo, hi, n):
    """Uniform points of the box plus its corners, points on the cells' faces (x = lo +
    i * (hi - lo) / k for the grids the fold can use) and a few outside the box."""
    q = rng.uniform(lo, hi, size=(n, len(lo)))
    corners = np.array(list(itertools.product(*zip(lo, hi))))
    faces = q[:500].copy()
    for k in (2, 3, 5, 10, 32):
        j = rng.integers(0, len(lo), size=500)
        i = rng.integers(0, k + 1, size=500)
        faces[np.arange(500), j] = lo[j] + i * (hi[j] - lo[j]) / k
    outside = rng.uniform(lo - 0.5, hi + 0.5, size=(300, len(lo)))
    return np.concatenate([q, corners, faces, outside]).astype(np.float32)


def test_folded_values_equal_the_dense_networks() -> None:
    """Values of large batches through networks folded over cells (neurons whose sign
    is fixed in a cell dropped or folded into the next layer) equal the dense products on
    random points, the box's corners, points on cell faces and points outside the box
    (evaluated densely): the interval bounds that fix the signs are sound."""
    obs, slf = _nets(2)
    lo, hi = np.array([-1.0, -0.8, -1.2]), np.array([1.0, 0.9, 0.7])
    q = _box_points(np.random.default_rng(7), lo, hi, 20000)
    dense = NeuralSCDF(obs, OBSTACLES, slf, fold="off")
    ref = dense(q)
    _, g_ref = dense.value_and_grad(q)
    for cells in (1, 64, 1024):
        folded = NeuralSCDF(obs, OBSTACLES, slf, box=(lo, hi), fold="now", fold_cells=cells,
                            fold_min_gain=1e-3)
        assert all(f is not None for f in folded.folded)  # both networks folded
        got = folded(q)
        np.testing.assert_allclose(got, ref, rtol=1e-5, atol=1e-5)
        assert np.array_equal(folded(q[:500]), dense(q[:500]))  # small batches: untouched
        # gradients of the minimising component, backpropagated through the cells; a row
        # may differ at a ReLU kink or a tie between components (a different subgradient)
        v, g = folded.value_and_grad(q)
        np.testing.assert_allclose(v, ref, rtol=1e-5, atol=1e-5)
        close = np.all(np.abs(g - g_ref) <= 1e-4 * (1 + np.abs(g_ref)), axis=1)
        assert close.mean() >= 0.999
    summary = folded.fold()
    assert [s["components"] for s in summary] == [2, 1] and summary[0]["cells"] == 1000
    assert summary[0]["gain"] > 1.0  # the fold removes work even for an untrained network
    # the grouped self network (mr): components over two coordinates of a 4-D field
    torch.manual_seed(4)
    obs4 = SCDFNet(4, 1, 128, mean=np.r_[0.0, 0.1, -0.1, 0.2, 0.7], std=np.r_[0.9, 0.8, 0.9, 0.8, 0.2])
    slf2 = SCDFNet(2, 0, 32, mean=np.r_[0.1, -0.1], std=np.r_[0.8, 0.9], groups=[[0, 1], [2, 3]])
    lo4, hi4 = np.full(4, -2.0), np.full(4, 2.0)
    q4 = _box_points(np.random.default_rng(8), lo4, hi4, 20000)
    ref4 = NeuralSCDF(obs4, np.array([[0.6]]), slf2, fold="off")(q4)
    f4 = NeuralSCDF(obs4, np.array([[0.6]]), slf2, box=(lo4, hi4), fold="now", fold_min_gain=1e-3)
    assert [list(fc.dims) for fc in f4.folded[1]] == [[0, 1], [2, 3]]
    np.testing.assert_allclose(f4(q4), ref4, rtol=1e-5, atol=1e-5)
    _, g4 = f4.value_and_grad(q4)
    _, g4_ref = NeuralSCDF(obs4, np.array([[0.6]]), slf2, fold="off").value_and_grad(q4)
    assert np.mean(np.all(np.abs(g4 - g4_ref) <= 1e-4 * (1 + np.abs(g4_ref)), axis=1)) >= 0.999


def test_small_batches_through_the_folded_cells() -> None:
    """After ``fold_small_batches`` the small-batch kernels (a planner's query: ends, traced
    rays, chains) read each row's cell of the folded networks: the dense values up to
    float32 rounding, rows outside the box exactly the dense ones, a network that did not
    fold still dense; the compiled tracing agrees with op-by-op tracing on the same
    values. Without a box, for float64 fields and with numpy small batches it does
    nothing."""
    obs, slf = _nets(2)
    lo, hi = np.array([-1.0, -0.8, -1.2]), np.array([1.0, 0.9, 0.7])
    rng = np.random.default_rng(11)
    q = _box_points(rng, lo, hi, 600)
    q = q[rng.permutation(len(q))[:900]]  # inside, corners, cell faces and outside
    dense = NeuralSCDF(obs, OBSTACLES, slf, fold="off")
    field = NeuralSCDF(obs, OBSTACLES, slf, box=(lo, hi), fold_min_gain=1e-3)
    assert not field.small_batch_folded and field.folded is None
    assert np.array_equal(field(q), dense(q))  # dense until asked
    spent = field.fold_small_batches()
    assert field.small_batch_folded and spent > 0 and 0.9 * spent <= field.fold_seconds <= spent
    cells = field.folded
    assert field.fold_small_batches() < spent and field.folded is cells  # not rebuilt
    got, ref = field(q), dense(q)
    np.testing.assert_allclose(got, ref, rtol=1e-5, atol=1e-5)
    assert not np.array_equal(got, ref)  # through the cells, not the dense products
    out = ((q < lo) | (q > hi)).any(axis=1)
    assert out.sum() >= 100
    assert np.array_equal(field(q[out][:20]), dense(q[out][:20]))  # outside: densely
    mixed = np.concatenate([q[~out][:5], q[out][:3]])
    np.testing.assert_allclose(field(mixed), dense(mixed), rtol=1e-5, atol=1e-5)
    assert np.array_equal(field(mixed)[5:], dense(q[out][:3]))
    # one network folded (the memory budget keeps the obstacle network dense)
    sizes = NeuralSCDF(obs, OBSTACLES, slf, box=(lo, hi), fold="now", fold_min_gain=1e-3).fold()
    tight = NeuralSCDF(obs, OBSTACLES, slf, box=(lo, hi), fold_min_gain=1e-3,
                       fold_max_mb=1.5 * sizes[1]["megabytes"])
    tight.fold_small_batches()
    assert tight.folded[0] is None and tight.folded[1] is not None and tight.small_batch_folded
    np.testing.assert_allclose(tight(q), ref, rtol=1e-5, atol=1e-5)
    # compiled sphere tracing and chains on the folded values: as the op-by-op loops, which
    # call the field (``_Plain`` hides the compiled paths)
    from nscdf.plan.tracing import segments_free, trace_chains

    a = rng.uniform(lo, hi, size=(24, 3))
    b = a + rng.normal(0.0, 0.3, size=(24, 3)).clip(lo - a, hi - a)
    plain = _Plain(field)
    m = float(np.quantile(field(a), 0.3))  # a margin that leaves some segments free
    free_k, n_k = segments_free(field, a, b, lo, hi, margin=m, eps=1e-3)
    free_p, n_p = segments_free(plain, a, b, lo, hi, margin=m, eps=1e-3)
    assert np.array_equal(free_k, free_p) and n_k == n_p > 0 and 0 < free_k.sum() < len(a)
    for x, y in zip(trace_chains(field, a, b, margin=m), trace_chains(plain, a, b, margin=m),
                    strict=True):
        assert (x is None) == (y is None)
        if x is not None:
            assert np.array_equal(x[0], y[0]) and np.array_equal(x[1], y[1])
    # no-ops: no box, float64, numpy small batches
    for f in (NeuralSCDF(obs, OBSTACLES, slf),
              NeuralSCDF(obs, OBSTACLES, slf, box=(lo, hi), dtype=np.float64),
              NeuralSCDF(obs, OBSTACLES, slf, box=(lo, hi), small_batch="numpy")):
        assert f.fold_small_batches() == 0.0 and not f.small_batch_folded and f.folded is None


def test_network_margins_give_each_network_its_own_radius() -> None:
    """With ``network_margins`` every network keeps its own margin: the raised field minus
    the one margin is the smallest over the components of the plain value minus that
    network's margin, on every evaluation path (compiled small batches, torch batches, the
    folded cells, gradients); out-of-range margins are an error naming them."""
    obs, slf = _nets(3)
    lo, hi = np.array([-1.0, -1.0, -1.0]), np.array([1.0, 1.0, 1.0])
    q = np.random.default_rng(5).uniform(-1, 1, size=(300, 3))
    d_obs, d_self = 0.3, 0.1
    with torch.no_grad():  # self-collision nearest at about half the configurations
        gap = NeuralSCDF(None, None, slf)(q) - NeuralSCDF(obs, OBSTACLES, None)(q)
        slf.net[-1].bias -= float(np.median(gap))
    plain = NeuralSCDF(obs, OBSTACLES, slf, margin=d_obs, dtype=np.float64)
    vals, grads = plain.components(q)
    radius = np.minimum(vals[:, :2].min(axis=1) - d_obs, vals[:, 2] - d_self)
    assert (radius > plain(q) - d_obs + 1e-9).sum() > 10  # the self network binds somewhere
    each = NeuralSCDF(obs, OBSTACLES, slf, margin=d_obs, network_margins=(d_obs, d_self),
                      dtype=np.float64)
    assert each.margin == d_obs and each.network_margins == (d_obs, d_self)
    np.testing.assert_allclose(each(q) - each.margin, radius, atol=1e-12)
    ev, eg = each.components(q)
    np.testing.assert_allclose(ev, vals + [0.0, 0.0, d_obs - d_self], atol=1e-12)
    np.testing.assert_allclose(eg, grads, atol=1e-12)  # a constant shift: same gradients
    v, g = each.value_and_grad(q)
    np.testing.assert_allclose(v, ev.min(axis=1), atol=1e-12)
    np.testing.assert_allclose(g, grads[np.arange(len(q)), ev.argmin(axis=1)], atol=1e-12)
    # the torch path of large batches and the folded small batches raise the same network
    big = NeuralSCDF(obs, OBSTACLES, slf, margin=d_obs, network_margins=(d_obs, d_self),
                     torch_threshold=1, box=(lo, hi), fold_min_gain=1e-3)
    np.testing.assert_allclose(big(q) - d_obs, radius, atol=2e-5)
    big.fold_small_batches()
    np.testing.assert_allclose(big(q[:40]) - d_obs, radius[:40], atol=2e-5)
    # the obstacle network raised instead, when its margin is the smaller one
    low = NeuralSCDF(obs, OBSTACLES, slf, margin=0.2, network_margins=(0.05, 0.2),
                     dtype=np.float64)
    np.testing.assert_allclose(low(q) - 0.2, np.minimum(vals[:, :2].min(axis=1) - 0.05,
                                                        vals[:, 2] - 0.2), atol=1e-12)
    for bad in ((0.4, 0.1), (0.1, -0.01), (np.nan, 0.1), (0.1,)):
        with pytest.raises(ValueError, match="network_margins"):
            NeuralSCDF(obs, OBSTACLES, slf, margin=0.3, network_margins=bad)


def test_cell_bounds_let_small_batches_skip_components() -> None:
    """Every folded cell holds lower bounds of its component's output over the cell (the
    fold's intervals and linear relaxations, carried through the output layer; a constant
    and a linear one): values at random points, cell faces and corners are never below
    either, and the linear one is the tighter at a row. The small-batch kernel,
    which evaluates the components by ascending bound and stops at the first bound that
    reaches the smallest value so far, returns the minimum of the kernel evaluating every
    component, bit for bit; a component whose bound lies above every value is never used."""
    import dataclasses

    from nscdf.learn.folded import (
        _cells,
        fold_rows_min,
        folded_values,
        group_components,
        pack_groups,
    )

    obs, slf = _nets(3)
    lo, hi = np.array([-1.0, -0.8, -1.2]), np.array([1.0, 0.9, 0.7])
    q = _box_points(np.random.default_rng(12), lo, hi, 4000)
    q = np.ascontiguousarray(q[~((q < lo) | (q > hi)).any(axis=1)])
    field = NeuralSCDF(obs, OBSTACLES, slf, box=(lo, hi), fold="now", fold_cells=64,
                       fold_min_gain=1e-3)
    fcs = [fc for f in field.folded for fc in f]
    assert len(fcs) == 3  # two obstacles and the self network
    gaps = []
    for fc in fcs:
        cell = np.empty(len(q), dtype=np.int64)
        _cells(q, fc.dims, fc.lo, fc.hi, fc.width, fc.k, fc.stride, cell)
        assert (cell >= 0).all()
        v = folded_values(fc, q)
        assert np.all(v >= fc.vlo[cell]), float((v - fc.vlo[cell]).min())
        r = len(fc.dims)
        lin = fc.vlin.reshape(-1, r + 1)[cell]
        lin = (lin[:, :r] * q[:, fc.dims]).sum(axis=1) + lin[:, r]  # the bound at the row
        assert np.all(v >= lin), float((v - lin).min())
        gaps.append((np.median(v - fc.vlo[cell]), np.median(v - np.maximum(lin, fc.vlo[cell]))))
    assert np.all(np.isfinite(gaps))
    assert all(at_row < const for const, at_row in gaps)  # the row's bound is the tighter

    def rows_min(groups):
        out = np.empty(len(q), dtype=np.float32)
        inside = np.zeros(len(q), dtype=np.bool_)
        assert fold_rows_min(q, pack_groups(groups, (False, False)), out, inside) == 0
        assert inside.all()
        return out

    def unbounded(groups):
        out = []
        for g in groups:
            lin = np.zeros_like(g.vlin).reshape(-1, len(g.grid.dims) + 1)
            lin[:, -1] = -np.inf
            out.append(dataclasses.replace(g, vlo=np.full_like(g.vlo, -np.inf), vlin=lin.ravel()))
        return out

    groups = group_components(fcs)
    got = rows_min(groups)
    assert np.array_equal(got, rows_min(unbounded(groups)))
    np.testing.assert_allclose(got, field(q), rtol=1e-5, atol=1e-5)
    # the first obstacle's bound raised above everything: the minimum of the other two
    high = [dataclasses.replace(g, vlo=g.vlo.copy()) for g in groups]
    C = fcs[0].n_cells
    assert high[0].grid is fcs[0]  # its cells first
    high[0].vlo[:C] = np.inf
    others = rows_min(unbounded(group_components(fcs[1:])))
    assert np.array_equal(rows_min(high), others) and not np.array_equal(others, got)


def test_fold_policy_and_bad_arguments() -> None:
    obs, slf = _nets(2)
    box = (np.full(3, -1.0), np.full(3, 1.0))
    q = np.random.default_rng(9).uniform(-1, 1, size=(3000, 3)).astype(np.float32)
    auto = NeuralSCDF(obs, OBSTACLES, slf, box=box, fold_min_gain=1e-3, fold_after_rows=8000)
    ref = auto(q)
    auto.value_and_grad(q)
    assert auto.folded is None  # 6000 rows in bulk: not worth a build yet
    np.testing.assert_allclose(auto(q), ref, rtol=1e-5, atol=1e-5)
    assert auto.folded is not None  # 9000 rows: the networks were folded for this call
    default = NeuralSCDF(obs, OBSTACLES, slf, box=box, fold_min_gain=1e-3)
    for _ in range(3):
        default(q)
    assert default.folded is None  # the default waits for 10^6 rows
    off = NeuralSCDF(obs, OBSTACLES, slf, box=box, fold="off")
    off(q), off(q)
    assert off.folded is None
    never = NeuralSCDF(obs, OBSTACLES, slf, box=box, fold="now", fold_min_gain=1e9)
    assert never.folded == [None, None]  # no network gains enough: the dense products
    np.testing.assert_allclose(never(q), ref, rtol=1e-6, atol=1e-6)
    # the memory budget: the size estimated on a few cells is close to the built one, and a
    # budget below it keeps the network dense
    built = NeuralSCDF(obs, OBSTACLES, slf, box=box, fold="now", fold_min_gain=1e-3).fold()
    probe = NeuralSCDF(obs, OBSTACLES, slf, box=box, fold="off", fold_min_gain=1e-3, fold_max_mb=0.0)
    est = probe.fold()
    assert probe.folded == [None, None] and all(e["estimated"] for e in est)
    for b, e in zip(built, est, strict=True):
        assert 0.5 * b["megabytes"] <= e["megabytes"] <= 2.0 * b["megabytes"]
    tight = NeuralSCDF(obs, OBSTACLES, slf, box=box, fold="now", fold_min_gain=1e-3,
                       fold_max_mb=1.5 * built[1]["megabytes"])
    assert tight.folded[0] is None and tight.folded[1] is not None  # only the small one fits
    np.testing.assert_allclose(tight(q), ref, rtol=1e-5, atol=1e-5)
    with pytest.raises(ValueError, match="fold"):
        NeuralSCDF(obs, OBSTACLES, slf, box=box, fold="sometimes")
    with pytest.raises(ValueError, match="box"):
        NeuralSCDF(obs, OBSTACLES, slf, box=(np.zeros(2), np.ones(2)))
    with pytest.raises(ValueError, match="box"):
        NeuralSCDF(obs, OBSTACLES, slf, box=(np.ones(3), np.zeros(3)))
    with pytest.raises(ValueError, match="box"):
        NeuralSCDF(obs, OBSTACLES, slf).fold()
