"""Tests of the numerical SCDF (paper App. A) and the dataset generator."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from nscdf.scdf.analytic import BallCObstacle, BoxCObstacle, NoCObstacle
from nscdf.scdf.dataset import (
    TIMINGS_FILE,
    ShardSpec,
    generate_dataset,
    generate_shard,
    load_dataset,
    shard_path,
    write_parquet_atomic,
)
from nscdf.scdf.numerical import (
    approximation_error,
    boundary_points,
    brute_force_reference,
    signed_distances,
)

N = 32


def _sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


@pytest.fixture
def disc2d() -> tuple[BallCObstacle, np.ndarray]:
    return BallCObstacle(np.zeros(2), np.ones(2), n=N), np.array([0.43, 0.52, 0.21])


@pytest.mark.parametrize(
    "obst, g",
    [
        (BallCObstacle(np.zeros(2), np.ones(2), n=N), np.array([0.4, 0.6, 0.2])),
        (BoxCObstacle(-np.ones(3), np.ones(3), n=N), np.array([0.1, -0.2, 0.3, 0.8, 0.5, 1.0])),
    ],
)
def test_sign_equals_point_verdict(obst, g) -> None:
    q = np.random.default_rng(0).uniform(obst.lower, obst.upper, size=(3000, obst.dim))
    d = signed_distances(obst.label_grid(g), obst.label_points, g, obst.lower, obst.upper, q)
    inside = obst.label_points(q, g)
    assert inside.any() and (~inside).any()
    np.testing.assert_array_equal(d < 0, inside)
    assert np.all(np.isfinite(d))


def test_lipschitz_within_grid_tolerance() -> None:
    obst = BoxCObstacle(np.zeros(3), np.ones(3), n=N)
    g = np.array([0.5, 0.4, 0.6, 0.3, 0.5, 0.2])
    rng = np.random.default_rng(1)
    a = rng.uniform(0, 1, size=(4000, 3))
    b = a + rng.normal(scale=0.05, size=a.shape)
    labels = obst.label_grid(g)
    da = signed_distances(labels, obst.label_points, g, obst.lower, obst.upper, a)
    db = signed_distances(labels, obst.label_points, g, obst.lower, obst.upper, b)
    h = 1.0 / (N - 1)
    # The unsigned distance to a point set is exactly 1-Lipschitz; across the boundary the
    # two distances can each exceed the true one by the sampling error of the boundary
    # (measured: about 0.3 cells refined, 0.55 unrefined); stated tolerance: one cell.
    tol = h
    excess = np.abs(da - db) - np.linalg.norm(a - b, axis=1)
    assert excess.max() <= tol
    assert np.any((da < 0) != (db < 0))  # some pairs straddle the boundary


def test_matches_fine_reference_and_refinement_helps(disc2d) -> None:
    obst, g = disc2d
    q = np.random.default_rng(2).uniform(0, 1, size=(3000, 2))
    exact = obst.exact(q, g)
    ref = brute_force_reference(obst.label_points, g, obst.lower, obst.upper, q, n_fine=4 * N)
    labels = obst.label_grid(g)
    coarse = signed_distances(labels, obst.label_points, g, obst.lower, obst.upper, q,
                              refine=False)
    fine = signed_distances(labels, obst.label_points, g, obst.lower, obst.upper, q,
                            refine=True)
    h = 1.0 / (N - 1)
    e_ref = approximation_error(ref, exact)
    e_coarse = approximation_error(coarse, ref)
    e_fine = approximation_error(fine, ref)
    assert e_ref["mean"] < 0.01 * h  # the reference is close to the analytic truth
    assert e_fine["mean"] < 0.05 * h
    assert e_fine["mean"] < e_coarse["mean"] / 4  # refinement reduces the error
    assert e_fine["max"] <= 0.6 * h and e_coarse["max"] <= 0.6 * h


def test_refined_boundary_points_lie_on_the_boundary(disc2d) -> None:
    obst, g = disc2d
    pts = boundary_points(obst.label_grid(g), obst.label_points, g, obst.lower, obst.upper,
                          refine=True, n_iter=12)
    assert pts.shape[0] > 50
    assert np.abs(obst.exact(pts, g)).max() < 1.0 / (N - 1) / 2**12


def test_no_boundary_cases_are_explicit() -> None:
    lo, hi = np.zeros(2), np.ones(2)
    diag, half = np.sqrt(2.0), 0.5 / (N - 1)
    q = np.array([[0.2, 0.3], [0.9, 0.1]])
    free = NoCObstacle(lo, hi, n=N)
    d = signed_distances(free.label_grid(np.zeros(0)), free.label_points, np.zeros(0), lo, hi, q)
    np.testing.assert_allclose(d, diag)
    # a disc smaller than a cell, between grid points: the grid is all free
    tiny = BallCObstacle(lo, hi, n=N)
    g = np.array([0.5 * (3 + 4) / (N - 1), 0.5 * (3 + 4) / (N - 1), 0.2 / (N - 1)])
    labels = tiny.label_grid(g)
    assert not labels.any()
    d = signed_distances(labels, tiny.label_points, g, lo, hi, np.vstack([g[:2], q]))
    np.testing.assert_allclose(d, [-half, diag, diag])
    # everything colliding
    huge = np.array([0.5, 0.5, 5.0])
    d = signed_distances(tiny.label_grid(huge), tiny.label_points, huge, lo, hi, q)
    np.testing.assert_allclose(d, -diag)


def test_invalid_inputs_raise(disc2d) -> None:
    obst, g = disc2d
    labels = obst.label_grid(g)
    q = np.full((4, 2), 0.5)
    args = (obst.label_points, g, obst.lower, obst.upper)
    with pytest.raises(ValueError, match="NaN"):
        signed_distances(labels, *args, np.array([[0.1, np.nan]]))
    with pytest.raises(ValueError, match=r"shape \(S, 2\)"):
        signed_distances(labels, *args, np.zeros((4, 3)))
    with pytest.raises(ValueError, match="2 axes"):
        signed_distances(labels[..., None], *args, q)
    with pytest.raises(ValueError, match="bool"):
        signed_distances(labels.astype(float), *args, q)
    with pytest.raises(ValueError, match="lower < upper"):
        signed_distances(labels, obst.label_points, g, obst.upper, obst.lower, q)
    with pytest.raises(ValueError, match="NaN"):
        signed_distances(labels, obst.label_points, g, np.array([0.0, np.nan]), obst.upper, q)


# ----------------------------------------------------------------------------- dataset


def _gen(out: Path, n_workers: int, obst: BallCObstacle) -> dict:
    return generate_dataset(
        out, n_obstacles=10, n_samples=64, grid=16, shard_size=3, seed=11,
        sample_obstacles=obst.sample_obstacles, label_grid=obst.label_grid,
        label_points=obst.label_points, lower=obst.lower, upper=obst.upper,
        n_workers=n_workers, progress=False,
    )


def test_resumed_generation_is_byte_identical(tmp_path: Path) -> None:
    obst = BallCObstacle(np.zeros(3), np.ones(3), n=16)
    card = _gen(tmp_path / "full", 1, obst)
    assert card["n_shards"] == 4 and card["n_rows"] == 640
    full = {k: _sha(shard_path(tmp_path / "full", k)) for k in range(4)}

    part = tmp_path / "part"
    card1 = _gen(part, 1, obst)
    shard_path(part, 1).unlink()  # killed before shard 1 was written
    shard_path(part, 2).write_bytes(shard_path(part, 2).read_bytes()[:100])  # garbage
    untouched = shard_path(part, 0).stat().st_mtime_ns
    card2 = _gen(part, 2, obst)  # resume in a process pool
    assert card2["n_shards_generated"] == 2
    assert shard_path(part, 0).stat().st_mtime_ns == untouched  # complete shard skipped
    assert {k: _sha(shard_path(part, k)) for k in range(4)} == full
    assert (part / "card.json").is_file()
    assert not list(part.glob(".*tmp"))  # no temporary files left behind
    # times cover the whole dataset: shards 0 and 3 of the first run count, a no-op rerun
    # (every shard complete) keeps the totals, shards without a recorded time give None
    assert card2["n_generation_runs"] == 2
    assert card2["shard_compute_time_s"] > card2["run_shard_compute_time_s"] > 0
    assert card2["generation_time_s"] > card1["generation_time_s"] > 0
    stored = (part / "card.json").read_bytes()
    card3 = _gen(part, 1, obst)  # a no-op rerun leaves the card byte-identical (DVC: the
    assert (part / "card.json").read_bytes() == stored  # training stage stays up to date)
    assert card3 == card2 and card3["n_generation_runs"] == 2
    assert card3["shard_compute_time_s"] == card2["shard_compute_time_s"]
    assert card3["generation_time_s"] == card2["generation_time_s"]
    (part / TIMINGS_FILE).unlink()
    assert _gen(part, 1, obst)["shard_compute_time_s"] is None
    # other parameters: every shard is regenerated and the earlier runs no longer count
    full_card = generate_dataset(
        tmp_path / "full", n_obstacles=10, n_samples=32, grid=16, shard_size=3, seed=11,
        sample_obstacles=obst.sample_obstacles, label_grid=obst.label_grid,
        label_points=obst.label_points, lower=obst.lower, upper=obst.upper, n_workers=1,
        progress=False)
    assert full_card["n_shards_generated"] == 4 and full_card["n_generation_runs"] == 1
    assert full_card["generation_time_s"] == pytest.approx(
        json.loads((tmp_path / "full" / TIMINGS_FILE).read_text())["runs"][0]["wall_s"])

    df = load_dataset(part)
    assert list(df.columns) == ["obstacle_id", "q0", "q1", "q2", "g0", "g1", "g2", "g3",
                                "sdf", "in_collision", "near_boundary"]
    assert sorted(df.obstacle_id.unique()) == list(range(10))
    q = df[["q0", "q1", "q2"]].to_numpy(np.float64)
    g = df[["g0", "g1", "g2", "g3"]].to_numpy(np.float64)
    exact = np.array([obst.exact(q[i : i + 1], g[i])[0] for i in range(len(df))])
    np.testing.assert_array_equal(df.in_collision.to_numpy(), exact <= 0)
    assert np.abs(df.sdf.to_numpy() - exact).max() < 0.5 / 15
    assert card2["fraction_in_collision"] == pytest.approx(df.in_collision.mean())


def test_parquet_write_is_deterministic(tmp_path: Path) -> None:
    obst = BallCObstacle(np.zeros(2), np.ones(2), n=16)
    spec = ShardSpec(index=0, start=0, stop=4, n_samples=32, grid=16, seed=3, dof=2, n_geom=3)
    df = generate_shard(spec, obst.sample_obstacles, obst.label_grid, obst.label_points,
                        obst.lower, obst.upper)
    write_parquet_atomic(df, tmp_path / "a.parquet")
    df2 = generate_shard(spec, obst.sample_obstacles, obst.label_grid, obst.label_points,
                         obst.lower, obst.upper)
    write_parquet_atomic(df2, tmp_path / "b.parquet")
    assert _sha(tmp_path / "a.parquet") == _sha(tmp_path / "b.parquet")
    pd.testing.assert_frame_equal(pd.read_parquet(tmp_path / "a.parquet"), df)


def test_self_collision_shard_has_no_g_columns() -> None:
    obst = BallCObstacle(np.zeros(2), np.ones(2), n=16)
    fixed = np.array([0.5, 0.5, 0.25])
    spec = ShardSpec(index=0, start=0, stop=2, n_samples=50, grid=16, seed=0, dof=2, n_geom=0)
    df = generate_shard(spec, None, lambda g: obst.label_grid(fixed),
                        lambda q, g: obst.label_points(q, fixed), obst.lower, obst.upper)
    assert list(df.columns) == ["obstacle_id", "q0", "q1", "sdf", "in_collision", "near_boundary"]
    assert len(df) == 100


def test_generator_rejects_bad_callables() -> None:
    obst = BallCObstacle(np.zeros(2), np.ones(2), n=16)
    spec = ShardSpec(index=0, start=0, stop=2, n_samples=8, grid=8, seed=0, dof=2, n_geom=3)
    with pytest.raises(ValueError, match="label_grid returned shape"):
        generate_shard(spec, obst.sample_obstacles, obst.label_grid, obst.label_points,
                       obst.lower, obst.upper)
    spec = ShardSpec(index=0, start=0, stop=2, n_samples=8, grid=16, seed=0, dof=2, n_geom=3)
    with pytest.raises(ValueError, match="NaN"):
        generate_shard(spec, lambda n, rng: np.full((n, 3), np.nan), obst.label_grid,
                       obst.label_points, obst.lower, obst.upper)


def test_near_boundary_sampling_is_seeded_and_flagged(tmp_path):
    """Half of each obstacle's configurations near its C-obstacle boundary: reproducible,
    flagged, inside the limits, and closer to the boundary than uniform ones."""
    from nscdf.scdf.dataset import ShardSpec, generate_shard
    from nscdf.scdf.labelling import SystemLabeller

    lab = SystemLabeller("sc3", "sphere", grid=12)
    spec = ShardSpec(index=0, start=0, stop=4, n_samples=64, grid=12, seed=5, dof=3, n_geom=4,
                     refine=True, n_iter=6, boundary_fraction=0.5, boundary_noise=1.0)
    args = (lab.sample_obstacles, lab.label_grid, lab.label_points, lab.lower, lab.upper)
    a, b = generate_shard(spec, *args), generate_shard(spec, *args)
    pd.testing.assert_frame_equal(a, b)
    assert a["near_boundary"].sum() > 0 and (~a["near_boundary"]).sum() > 0
    q = a[["q0", "q1", "q2"]].to_numpy()
    assert np.all((q >= lab.lower - 1e-6) & (q <= lab.upper + 1e-6))
    near = a[a["near_boundary"]]["sdf"].abs().median()
    far = a[~a["near_boundary"]]["sdf"].abs().median()
    assert near < far
    # the sign still comes from the checker at the stored configuration
    for _, grp in a.groupby("obstacle_id"):
        g = grp[["g0", "g1", "g2", "g3"]].to_numpy()[0].astype(float)
        v = lab.label_points(grp[["q0", "q1", "q2"]].to_numpy().astype(float), g)
        np.testing.assert_array_equal(v, grp["in_collision"].to_numpy())


def test_mr_self_family_is_one_robot_over_its_two_joints():
    """mr's ``self`` family (``System.self_groups``): a 2-D dataset over robot a's joints,
    labelled inside cell configurations with robot b at rest; its grid and sample verdicts
    are python-fcl's self-collision of such configurations, and the signed distances'
    signs agree with them."""
    from nscdf.collision import ExactChecker
    from nscdf.scdf.dataset import ShardSpec, generate_shard
    from nscdf.scdf.labelling import SystemLabeller
    from nscdf.systems import get

    lab = SystemLabeller("mr", "self", grid=24)
    assert lab.dof == 2 and lab.n_geom == 0 and lab.space.groups == ((0, 1), (2, 3))
    grid = lab.label_grid(np.zeros(0))
    assert grid.shape == (24, 24) and 0 < grid.mean() < 0.3
    ex = ExactChecker(get("mr"))
    np.testing.assert_array_equal(grid.ravel(), ex.collide_self(lab.space.embed(lab.grid_q)))
    spec = ShardSpec(index=0, start=0, stop=2, n_samples=200, grid=24, seed=3, dof=2, n_geom=0,
                     refine=True, n_iter=8)
    df = generate_shard(spec, None, lab.label_grid, lab.label_points, lab.lower, lab.upper)
    assert list(df.columns[df.columns.str.startswith("q")]) == ["q0", "q1"]
    q = df[["q0", "q1"]].to_numpy().astype(float)
    np.testing.assert_array_equal(df["in_collision"].to_numpy(), ex.collide_self(lab.space.embed(q)))
    assert np.all((df["sdf"].to_numpy() < 0) == df["in_collision"].to_numpy())


@pytest.mark.parametrize("system_id", ["sc3", "sc4", "mr", "wd", "ws"])
def test_the_labeller_cross_checks_its_compiled_checker_with_python_fcl(system_id):
    """Before labelling, each process's compiled checker is compared with python-fcl on
    seeded configurations (with collisions among them): the real one passes for both
    families; one whose obstacle verdicts are all "free" (what a corrupt numba cache did to
    mr's dataset) or whose self verdicts are flipped is refused with a message naming it."""
    from nscdf.collision import CompiledChecker
    from nscdf.scdf.labelling import SystemLabeller, families

    obstacle, _ = families(system_id)
    for fam in (obstacle, "self"):
        SystemLabeller(system_id, fam, 8).checker  # noqa: B018 (cross-checked on creation)

    class AllFree(CompiledChecker):
        def collide_obstacles(self, q, G):
            return np.zeros((len(q), len(G)), dtype=bool)

    class Flipped(CompiledChecker):
        def collide_self(self, q):
            return ~super().collide_self(q)

    from nscdf.systems import get

    lab = SystemLabeller(system_id, obstacle, 8)
    with pytest.raises(RuntimeError, match=f"system {system_id}, family {obstacle}: the compiled "
                                           "checker disagrees with python-fcl on [1-9]"):
        lab.cross_check(AllFree(get(system_id), n_threads=1))
    with pytest.raises(RuntimeError, match="corrupt numba cache"):
        SystemLabeller(system_id, "self", 8).cross_check(Flipped(get(system_id), n_threads=1))
