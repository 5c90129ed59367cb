"""Integration tests of the planning API, the certified clearance field, benchmark worlds
and queries, and the ``nscdf plan`` / ``nscdf bench plan`` commands (real libraries)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from nscdf import systems
from nscdf.bench.log import read_queries, read_worlds
from nscdf.bench.worlds import make_queries, make_worlds
from nscdf.cli import main
from nscdf.collision import ExactChecker
from nscdf.plan.api import PLANNERS, PlannerSettings, make_planner, verify_path
from nscdf.plan.clearance_field import ClearanceField, lipschitz_bounds
from nscdf.plan.field import DistanceField
from nscdf.plan.ompl_adapters import densify
from nscdf.plan.roadmap import Roadmap
from nscdf.world import World

SC3_WORLD = World("sc3", [{"family": "sphere", "g": [0.30, 0.20, 0.30, 0.08]}])


@pytest.fixture(scope="module")
def sc3():
    return systems.get("sc3")


@pytest.fixture(scope="module")
def sc3_queries(sc3):
    return make_queries(sc3, SC3_WORLD, 4, np.random.default_rng(7))


@pytest.fixture(scope="module")
def sc3_pbrm(sc3):
    return make_planner("pbrm", sc3, SC3_WORLD, n_balls=80, seed=3)


@pytest.fixture(scope="module")
def sc3_cluttered(sc3):
    """A cluttered sc3 world, 12 queries and a PBRM* roadmap of 120 balls (default settings)."""
    world = make_worlds(sc3, 1, "cluttered", np.random.default_rng(4))[0]
    queries = make_queries(sc3, world, 12, np.random.default_rng(5))
    return world, queries, make_planner("pbrm_star", sc3, world, n_balls=120, seed=2).roadmap


# ------------------------------------------------------------------ clearance field
@pytest.mark.parametrize("sid,n_obs", [("sc3", 3), ("wd", 3)])
def test_clearance_ball_is_free(sid, n_obs):
    s = systems.get(sid)
    rng = np.random.default_rng(11)
    world = World(sid, [{"family": s.family, "g": g} for g in s.sample_obstacles(n_obs, rng)])
    field = ClearanceField(s, world)
    assert isinstance(field, DistanceField) and field.margin == 0.0
    exact = ExactChecker(s)
    q = s.sample_free(25, world, rng)
    r = field(q)
    assert np.all(r > 0)
    pts = []
    for qi, ri in zip(q, r):
        d = rng.normal(size=(40, s.dof))
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        # half on the sphere of radius 0.999 r (the hardest points), half uniform inside
        rad = ri * np.r_[np.full(20, 0.999), rng.uniform(0, 1, 20) ** (1 / s.dof)]
        p = qi + d * rad[:, None]
        pts.append(p[np.all((p >= s.lower) & (p <= s.upper), axis=1)])
    pts = np.concatenate(pts)
    assert len(pts) > 500
    assert not exact.in_collision(pts, world).any()


def test_clearance_field_shapes_gradient_and_bounds(sc3):
    field = ClearanceField(sc3, SC3_WORLD)
    q = sc3.sample_free(6, SC3_WORLD, np.random.default_rng(0))
    vals, grads = field.components(q)
    assert vals.shape == (6, 2) and grads.shape == (6, 2, 3)
    v, g = field.value_and_grad(q)
    np.testing.assert_allclose(v, field(q))
    # gradient norm of a 1-Lipschitz field is at most 1 (up to finite-difference error)
    assert np.all(np.linalg.norm(g, axis=1) <= 1 + 1e-3)
    b = lipschitz_bounds(sc3)
    assert 0 < b["L_self"] <= 2 * b["L"] + 1e-12
    with pytest.raises(ValueError):
        field(np.full((1, 3), np.nan))


# ------------------------------------------------------------------ worlds and queries
def test_queries_free_and_not_straight_line_connectable(sc3, sc3_queries):
    exact = ExactChecker(sc3)
    assert sc3_queries.shape == (4, 2, 3)
    assert not exact.in_collision(sc3_queries.reshape(-1, 3), SC3_WORLD).any()
    for a, b in sc3_queries:
        assert exact.in_collision(densify(np.stack([a, b]), 0.02), SC3_WORLD).any()


def test_worlds_settings(sc3):
    w = make_worlds(sc3, 3, "paper", np.random.default_rng(0))
    assert [len(x.obstacles) for x in w] == [1, 1, 1]
    w2 = make_worlds(sc3, 2, "paper", np.random.default_rng(0))
    assert w2 == w[:2]  # seeded
    assert [len(x.obstacles) for x in make_worlds(sc3, 2, "cluttered", 0)] == [5, 5]
    with pytest.raises(ValueError, match="mr"):
        make_worlds(systems.get("mr"), 1, "cluttered", 0)
    with pytest.raises(ValueError, match="setting"):
        make_worlds(sc3, 1, "dense", 0)


def test_make_queries_guard(sc3):
    empty = World("sc3", [])
    with pytest.raises(RuntimeError, match="found only"):
        make_queries(sc3, empty, 2, 0, max_attempts=1)
    with pytest.raises(RuntimeError, match="found only 0"):
        make_queries(sc3, empty, 2, 0, max_attempts=5, min_queries=1)  # all segments free


def test_make_queries_accepts_fewer_when_allowed(sc3, caplog):
    q = make_queries(sc3, SC3_WORLD, 40, np.random.default_rng(3), max_attempts=60, min_queries=1)
    assert 1 <= len(q) < 40 and q.shape[1:] == (2, 3)
    assert "only" in caplog.text


# ------------------------------------------------------------------ planners
def test_pbrm_and_star_solve_and_paths_pass_exact_checker(sc3, sc3_pbrm, sc3_queries):
    star = make_planner("pbrm_star", sc3, SC3_WORLD, roadmap=sc3_pbrm.roadmap)
    exact = ExactChecker(sc3)
    for planner in (sc3_pbrm, star):
        results = [planner.plan(a, b) for a, b in sc3_queries]
        ok = [r for r in results if r.success]
        assert len(ok) >= 2, [r.message for r in results]
        for r, (a, b) in zip(results, sc3_queries):
            if not r.success:
                continue
            assert r.planner == planner.name
            np.testing.assert_allclose(r.path[0], a)
            np.testing.assert_allclose(r.path[-1], b)
            assert r.fcl_collision_free is True
            assert verify_path(exact, SC3_WORLD, r.path, 0.005)  # 4x denser than OMPL


def test_invalid_inputs(sc3, sc3_pbrm, sc3_queries):
    a, b = sc3_queries[0]
    exact = ExactChecker(sc3)
    q = sc3.sample_uniform(500, np.random.default_rng(1))
    bad = q[exact.in_collision(q, SC3_WORLD)][0]
    with pytest.raises(ValueError, match="start in collision"):
        sc3_pbrm.plan(bad, b)
    with pytest.raises(ValueError, match="goal in collision"):
        sc3_pbrm.plan(a, bad)
    with pytest.raises(ValueError, match="start"):
        sc3_pbrm.plan(a[:2], b)
    with pytest.raises(ValueError, match="goal"):
        sc3_pbrm.plan(a, np.array([np.nan, 0.0, 0.0]))
    with pytest.raises(ValueError, match="q1"):
        sc3_pbrm.plan(np.array([9.0, 0.0, 0.5]), b)
    with pytest.raises(ValueError, match="unknown planner"):
        make_planner("rrt", sc3, SC3_WORLD)
    with pytest.raises(ValueError, match="unknown hybrid_checker 'bullet'"):
        make_planner("pbrm", sc3, SC3_WORLD, hybrid_checker="bullet")
    assert set(PLANNERS) == {"pbrm", "pbrm_star", "pbrm_star_shortcut", "prm", "prm_star"}
    with pytest.raises(ValueError, match="needs hybrid=True"):
        make_planner("pbrm_star_shortcut", sc3, SC3_WORLD, hybrid=False, n_balls=20)


@pytest.mark.parametrize(("options", "match"), [
    ({"bridge_tme": 0.1}, r"unknown planner setting\(s\) \['bridge_tme'\]; valid: .*bridge_time"),
    ({"rrt_time": -1.0}, "rrt_time must be a number of seconds >= 0"),
    ({"bridge_time": float("nan")}, "bridge_time must be"),
    ({"max_repairs": 1.5}, "max_repairs must be an integer >= 0"),
    ({"n_balls": 0}, "n_balls must be an integer >= 1"),
    ({"hybrid_edge_refine": 0}, "hybrid_edge_refine must be an integer >= 1"),
    ({"hybrid": True, "hybrid_checker": "bullet"}, "unknown hybrid_checker 'bullet'"),
    ({"resolution": 0.5}, r"resolution must be in \(0, 0.02\]"),
    ({"lazy_links": "yes"}, "lazy_links must be true or false, got 'yes'"),
    ({"hybrid_shortcut": 1}, "hybrid_shortcut must be true or false, got 1"),
    ({"corner_cuts": -1}, r"corner_cuts must be an integer >= 0 \(passes\), got -1"),
    ({"corner_cuts": True}, "corner_cuts must be an integer"),
    ({"corner_fraction": 1.0}, r"corner_fraction must lie in \(0, 1\), got 1.0"),
    ({"corner_min_excess": float("nan")}, "corner_min_excess must be a finite number >= 0"),
    ({"corner_full": 1}, "corner_full must be a boolean, got 1"),
    ({"corridor_gap": 0.0}, r"corridor_gap must lie in \(0, 1\), got 0.0"),
    ({"corridor_gap": float("nan")}, r"corridor_gap must lie in \(0, 1\)"),
])
def test_planner_settings_reject_bad_options(options, match):
    """Every planner setting is validated where it is made (params.yaml's benchmark.pbrm
    section goes through ``with_options``), naming the setting."""
    with pytest.raises(ValueError, match=match):
        PlannerSettings.with_options(options, n_balls=20)


def test_planner_settings_options_and_overrides_do_not_touch_the_callers_object(sc3):
    base = PlannerSettings(n_balls=30, bridge_time=0.0)
    s = PlannerSettings.with_options({"rrt_time": 0.0, "hybrid_vertices": 5}, **vars(base))
    assert (s.n_balls, s.rrt_time, s.hybrid_vertices, s.bridge_time) == (30, 0.0, 5, 0.0)
    p = make_planner("pbrm", sc3, SC3_WORLD, settings=base, build=False, n_balls=20)
    assert p.settings.n_balls == 20 and base.n_balls == 30


def test_corner_excess_left_to_the_system_reaches_its_corner_cuts(sc3):
    """``corner_min_excess=None`` (the default) takes the system's value (mr 0.2, the
    others 0.1) into PBRM*'s corner cuts; a value given explicitly is kept for every
    system, and the caller's settings keep their ``None``."""
    mr = systems.get("mr")
    mr_world = World("mr", [{"family": "offset", "g": [0.7]}])
    base = PlannerSettings(n_balls=10)
    assert base.corner_min_excess is None
    for system, world, expected in ((mr, mr_world, 0.2), (sc3, SC3_WORLD, 0.1)):
        p = make_planner("pbrm_star", system, world, settings=base, build=False)
        assert p.settings.corner_min_excess == expected
        assert p.settings.for_system("mr").corner_min_excess == expected  # set: kept
        q = make_planner("pbrm_star", system, world, settings=base, build=False,
                         corner_min_excess=0.05)
        assert q.settings.corner_min_excess == 0.05
    assert base.corner_min_excess is None
    impl = make_planner("pbrm_star", mr, mr_world, n_balls=10, hybrid_vertices=0,
                        bridge_time=0.0)._backend.impl
    assert impl.corner_min_excess == 0.2


def test_corridor_gap_reaches_pbrm_stars_corridor_solver(sc3, sc3_pbrm, sc3_queries):
    """``corridor_gap`` is the pull tolerance of the planner's corridor solver (and so of
    its one-call query, which reads it there); the queries still succeed, re-checked."""
    p = make_planner("pbrm_star", sc3, SC3_WORLD, roadmap=sc3_pbrm.roadmap, corridor_gap=2e-3)
    assert p._backend.impl.corridor.pull_tol == 2e-3
    default = make_planner("pbrm_star", sc3, SC3_WORLD, roadmap=sc3_pbrm.roadmap)
    assert default._backend.impl.corridor.pull_tol == PlannerSettings().corridor_gap == 1e-3
    for a, b in sc3_queries:
        r = p.plan(a, b)
        assert r.success and r.fcl_collision_free, r.message


def test_bench_plan_rejects_an_unknown_planner_option_before_any_work():
    from nscdf.bench.plan_bench import run_plan_benchmark

    with pytest.raises(ValueError, match="rrt_tim"):
        run_plan_benchmark("sc3", 1, 1, planners=["pbrm"], checkers=["fastest"],
                           planner_options={"rrt_tim": 0.1})


def test_saved_roadmap_answers_identically(sc3, sc3_pbrm, sc3_queries, tmp_path):
    path = tmp_path / "rm.npz"
    sc3_pbrm.save_roadmap(path)
    again = make_planner("pbrm", sc3, SC3_WORLD, roadmap=Roadmap.load(path))
    for a, b in sc3_queries:
        r1, r2 = sc3_pbrm.plan(a, b), again.plan(a, b)
        assert r1.success == r2.success
        np.testing.assert_array_equal(r1.path, r2.path)
        assert r1.length == r2.length


@pytest.mark.parametrize("checker", ["batched", "fcl", "fastest"])
def test_ompl_baselines_report_checker(sc3, sc3_queries, checker):
    prm = make_planner("prm", sc3, SC3_WORLD, prm_vertices=40, checker=checker, seed=1)
    assert prm.label == f"prm_{checker}"
    star = make_planner("prm_star", sc3, SC3_WORLD, prm_star_time=0.05, checker=checker, seed=1)
    for planner in (prm, star):
        r = planner.plan(*sc3_queries[0])
        if r.success:
            assert r.fcl_collision_free is True


def test_prm_fastest_motions_use_the_compiled_segment_form(sc3, sc3_queries, monkeypatch):
    """PRM with the fastest checker validates motions by the compiled segment kernel: the
    same roadmap and paths as checking every state of each motion in one batch."""
    from nscdf.plan import api

    fused = make_planner("prm", sc3, SC3_WORLD, prm_vertices=60, checker="fastest", seed=4)
    assert fused._backend.impl._space.segment_valid is not None
    monkeypatch.setattr(api, "_segment_form", lambda p: None)
    plain = make_planner("prm", sc3, SC3_WORLD, prm_vertices=60, checker="fastest", seed=4)
    assert plain._backend.impl._space.segment_valid is None
    np.testing.assert_array_equal(fused._backend.impl.vertices, plain._backend.impl.vertices)
    for a, b in sc3_queries:
        r1, r0 = fused.plan(a, b), plain.plan(a, b)
        assert r1.success == r0.success
        if r1.success:
            np.testing.assert_array_equal(r1.path, r0.path)
            assert r1.fcl_collision_free is True


# ------------------------------------------------------------------ command line
def test_cli_plan_json(sc3, sc3_queries, tmp_path, capsys):
    wpath = tmp_path / "world.json"
    SC3_WORLD.save(wpath)
    a, b = sc3_queries[1]
    argv = ["plan", "--system", "sc3", "--world", str(wpath), "--start=" + ",".join(map(str, a)),
            "--goal=" + ",".join(map(str, b)), "--planner", "pbrm_star", "--balls", "60",
            "--field", "clearance", "--roadmap", str(tmp_path / "rm.npz"), "--json"]
    rc = main(argv)
    out = json.loads(capsys.readouterr().out)
    assert rc == 0 and out["success"] is True and out["fcl_collision_free"] is True
    assert out["field"] == "clearance" and out["planner"] == "pbrm_star"
    assert (tmp_path / "rm.npz").is_file()
    assert main(argv) == 0  # second run loads the saved roadmap
    again = json.loads(capsys.readouterr().out)
    assert again["path"] == out["path"]
    # PlannerSettings fields from the command line: eager link tracing, the same answer
    assert main([*argv, "--pbrm", "lazy_links=false", "--pbrm", "rrt_time=0"]) == 0
    assert json.loads(capsys.readouterr().out)["path"] == out["path"]
    assert main([*argv, "--pbrm", "lazy_link=false"]) == 2
    assert "unknown planner setting(s) ['lazy_link']" in capsys.readouterr().err
    assert main([*argv, "--pbrm", "lazy_links=maybe"]) == 2
    assert "lazy_links must be true or false" in capsys.readouterr().err
    # learned field without models: clear error, exit code 2
    assert main([*argv[:-1], "--field", "learned", "--models", str(tmp_path / "none")]) == 2
    assert "learned models not found" in capsys.readouterr().err
    # the same query with checked shortcuts: same saved roadmap, never longer, fcl-free
    short = [*argv]
    short[short.index("pbrm_star")] = "pbrm_star_shortcut"
    assert main(short) == 0
    sc = json.loads(capsys.readouterr().out)
    assert sc["planner"] == "pbrm_star_shortcut" and sc["fcl_collision_free"] is True
    assert sc["length"] <= out["length"] + 1e-9 and sc["path"][0] == out["path"][0]


def test_blocked_world_fails_fast_with_a_clear_error(sc3, tmp_path, capsys):
    """A world over the robot's base blocks every configuration: the query is rejected
    before any offline work, and a planner built on it raises FreeSpaceError (not PRM's
    60-second time-out, not a traceback)."""
    blocked = World("sc3", [{"family": "sphere", "g": [0.35, 0.10, 0.30, 0.50]}])
    for name in ("pbrm", "prm"):
        with pytest.raises(systems.FreeSpaceError, match="none of 10000 uniformly sampled"):
            make_planner(name, sc3, blocked)
    planner = make_planner("prm", sc3, blocked, build=False)
    with pytest.raises(ValueError, match="start in collision"):
        planner.check_query([0.5, -1.0, 0.2], [-1.5, 1.2, 1.0])
    wpath = tmp_path / "blocked.json"
    blocked.save(wpath)
    argv = ["plan", "--system", "sc3", "--world", str(wpath), "--start=0.5,-1.0,0.2",
            "--goal=-1.5,1.2,1.0", "--planner", "prm"]
    assert main(argv) == 2
    assert "start in collision" in capsys.readouterr().err
    with pytest.raises(systems.FreeSpaceError, match="found only 0 of 5 collision-free"):
        sc3.sample_free(5, blocked, np.random.default_rng(0), max_batches=3)


def test_cli_bench_plan_writes_mcap(tmp_path, capsys):
    runs = tmp_path / "runs"
    rc = main(["bench", "plan", "--system", "sc3", "--worlds", "1", "--queries", "3",
               "--prm-star-time", "0.1", "--balls", "60", "--prm-vertices", "60",
               "--mcap-dir", str(runs), "--json"])
    assert rc == 0
    res = json.loads(capsys.readouterr().out)
    labels = ["pbrm", "pbrm_star", "pbrm_star_shortcut", "prm_fcl", "prm_batched", "prm_star_fcl",
              "prm_star_batched"]
    assert list(res["summary"]) == labels
    for lab in labels:
        s = res["summary"][lab]
        assert s["n_queries"] == 3 and 0 <= s["success_rate"] <= 1
        assert s["exact_reject_rate"] == 0.0
        df = read_queries(runs / f"{lab}.mcap")
        assert len(df) == 3 and set(df["planner"]) == {lab}
        assert sorted(df["query_id"]) == [0, 1, 2]
        assert df.loc[df["success"], "fcl_collision_free"].all()
        assert len(read_worlds(runs / f"{lab}.mcap")) == 1
    assert res["summary"]["pbrm"]["success_rate"] > 0
    sm = res["summary"]
    assert set(sm["pbrm_star_shortcut"]["phase_median_ms"]) == {"connect", "search", "optimize",
                                                                "shortcut"}
    assert sm["pbrm_star_shortcut"]["mean_length_common"] <= sm["pbrm_star"]["mean_length_common"] + 1e-9


def test_cli_bench_plan_passes_pbrm_options(capsys):
    base = ["bench", "plan", "--system", "sc3", "--worlds", "1", "--queries", "2", "--planners",
            "pbrm", "--checker", "fastest", "--balls", "40", "--json"]
    assert main([*base, "--pbrm", "bridge_time=0", "--pbrm", "hybrid_checker=compiled"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["config"]["planner_options"] == {"bridge_time": 0, "hybrid_checker": "compiled"}
    assert res["summary"]["pbrm"]["n_queries"] == 2
    assert main([*base, "--pbrm", "bridge_tim=0"]) == 2
    assert "unknown planner setting(s) ['bridge_tim']" in capsys.readouterr().err
    assert main([*base, "--pbrm", "rrt_time=-1"]) == 2
    assert "rrt_time must be a number of seconds >= 0" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main([*base, "--pbrm", "bridge_time"])
    assert "expected KEY=VALUE" in capsys.readouterr().err


def test_cli_bench_cluttered_mr_rejected(capsys):
    assert main(["bench", "plan", "--system", "mr", "--setting", "cluttered", "--worlds", "1"]) == 2
    assert "mr" in capsys.readouterr().err


def test_rejected_pbrm_paths_are_repaired(sc3, repair_counts):
    # a wrong field: it knows the first sphere only, the world has a second, large one
    hidden = {"family": "sphere", "g": [0.35, -0.25, 0.25, 0.10]}
    world = World("sc3", [SC3_WORLD.obstacles[0].to_dict(), hidden])
    wrong = ClearanceField(sc3, SC3_WORLD)
    queries = make_queries(sc3, world, 12, np.random.default_rng(11))
    rm = make_planner("pbrm", sc3, world, field=wrong, n_balls=80, seed=3, hybrid=False).roadmap
    plain = make_planner("pbrm", sc3, world, field=wrong, roadmap=rm, max_repairs=0, hybrid=False)
    fixed = make_planner("pbrm", sc3, world, field=wrong, roadmap=rm, max_repairs=20, hybrid=False)
    rejected_plain, rejected_fixed, repaired = repair_counts(plain, fixed, queries,
                                                            ExactChecker(sc3), world)
    assert rejected_plain > 0 and repaired > 0
    assert rejected_fixed < rejected_plain
    assert fixed._backend.impl._alive.sum() < rm.n_balls  # balls were invalidated
    assert plain._backend.impl._alive.all()  # the shared roadmap object is untouched


class _Conservative:
    """A valid but very conservative field: the clearance field with a large extra margin
    (like a learned field whose calibrated margin hides the free space near obstacles)."""

    def __init__(self, base, extra: float) -> None:
        self.base, self.dim, self.margin = base, base.dim, base.margin + extra

    def __call__(self, q):
        return self.base(q)

    def value_and_grad(self, q):
        return self.base.value_and_grad(q)

    def components(self, q):
        return self.base.components(q)


def test_hybrid_vertices_are_free_checked_and_connected(sc3):
    world = World("sc3", [{"family": "sphere", "g": g} for g in
                          ([0.30, 0.20, 0.30, 0.08], [0.35, -0.25, 0.25, 0.08], [-0.3, 0.1, 0.3, 0.08])])
    field = _Conservative(ClearanceField(sc3, world), 0.02)  # the clearance field is <= 0.035
    queries = make_queries(sc3, world, 8, np.random.default_rng(5))
    exact = ExactChecker(sc3)
    runs = {}
    for nv in (0, 150):
        pl = make_planner("pbrm_star", sc3, world, field=field, n_balls=80, seed=2, hybrid_vertices=nv)
        rm = pl.roadmap
        hv = np.flatnonzero(rm.radii == 0)
        assert len(hv) == (rm.stats.get("n_hybrid_vertices", 0))
        if nv:
            assert 0 < len(hv) <= nv
            balls = np.flatnonzero(rm.radii > 0)
            # outside every ball, free, and every hybrid edge free along its centre segment
            d = np.linalg.norm(rm.centres[hv][:, None] - rm.centres[balls][None], axis=2)
            assert np.all(d >= rm.radii[balls][None])
            assert not exact.in_collision(rm.centres[hv], world).any()
            e = rm.edges.reshape(-1, 2)
            touch = np.isin(e, hv).any(axis=1)
            assert np.isin(hv, e[touch]).all()  # no isolated hybrid vertex
            for a, b in e[touch][:40]:
                assert verify_path(exact, world, rm.centres[[a, b]], 0.02)
        ok = 0
        for a, b in queries:
            r = pl.plan(a, b)
            if r.success:
                assert r.fcl_collision_free
                ok += 1
        runs[nv] = ok
    # hybrid vertices only add checked vertices and edges: nothing solvable is lost (the
    # gain is measured by the benchmark: sc3 cluttered, learned field, 30 -> 35 of 50)
    assert runs[150] >= runs[0] and runs[150] > 0
    with pytest.raises(ValueError, match="hybrid_vertices"):
        make_planner("pbrm", sc3, world, field=field, n_balls=10, hybrid_vertices=-1)


def test_rejected_end_ball_collisions_are_answered_with_checked_ends(sc3):
    """A path rejected for a collision in a query end's ball (no roadmap ball to remove) is
    answered again with both ends linked by checked segments (hybrid planners)."""
    hidden = {"family": "sphere", "g": [0.35, -0.25, 0.25, 0.10]}
    world = World("sc3", [SC3_WORLD.obstacles[0].to_dict(), hidden])
    wrong = ClearanceField(sc3, SC3_WORLD)
    exact, rng = ExactChecker(sc3), np.random.default_rng(5)
    # starts whose (wrong) field ball holds colliding configurations of the real world
    q = sc3.sample_free(400, world, rng)
    r = wrong(q) - wrong.margin
    u = rng.normal(size=(400, 64, 3))
    u *= (rng.uniform(size=(400, 64, 1)) ** (1 / 3)) / np.linalg.norm(u, axis=2, keepdims=True)
    probe_pts = np.clip(q[:, None] + r[:, None, None] * u, sc3.lower, sc3.upper)
    hit = exact.in_collision(probe_pts.reshape(-1, 3), world).reshape(400, 64).any(axis=1)
    starts = q[hit & (r > 0)][:12]
    goals = sc3.sample_free(len(starts), world, rng)
    queries = list(zip(starts, goals))
    assert len(queries) >= 6
    kw = {"n_balls": 80, "seed": 3, "hybrid_vertices": 0}
    # a correct roadmap: only the query ends' balls and links come from the wrong field
    rm = make_planner("pbrm_star", sc3, world, field=ClearanceField(sc3, world), **kw).roadmap
    plain = make_planner("pbrm_star", sc3, world, field=wrong, roadmap=rm, max_repairs=0, **kw)
    fixed = make_planner("pbrm_star", sc3, world, field=wrong, roadmap=rm, max_repairs=20, **kw)
    impl = fixed._backend.impl
    ends_hit = answered = 0
    for a, b in queries:
        r0 = plain.plan(a, b)
        if not (r0.success and r0.fcl_collision_free is False):
            continue
        pts = densify(r0.path, 0.01)
        bad = pts[exact.in_collision(pts, world)]
        # collisions that no stored roadmap ball or chain holds: end balls, traced links
        # (or query-time chains, which the wrong field also makes)
        probe = make_planner("pbrm_star", sc3, world, field=wrong, roadmap=rm, **kw)
        if probe._backend.impl.invalidate(bad) != 0:
            continue
        ends_hit += 1
        r1 = fixed.plan(a, b)
        assert "repair" in r1.phases_ms
        if r1.success and r1.fcl_collision_free:
            answered += 1
            assert verify_path(exact, world, r1.path, 0.01)
            assert np.allclose(r1.path[0], a) and np.allclose(r1.path[-1], b)
    assert ends_hit >= 3 and answered >= 2, (ends_hit, answered)
    with pytest.raises(ValueError, match="checked_ends"):
        make_planner("pbrm", sc3, world, field=wrong, roadmap=rm, hybrid=False,
                     **kw)._backend.impl.plan(queries[0][0], queries[0][1], checked_ends=True)
    assert impl.segment_checker is not None


def test_pbrm_star_hybrid_shortcut_in_one_checker_call_matches_the_loop(sc3, sc3_cluttered):
    """pbrm_star's hybrid-piece shortcuts (and pbrm_star_shortcut's full ones) run as one
    compiled checker call per run (``CompiledChecker.shortcut``); the paths equal those of
    the per-vertex loop over the hybrid checker, are fcl-free, and are never longer than
    with ``hybrid_shortcut=false``, strictly shorter somewhere in a cluttered sc3 world."""
    world, queries, rm = sc3_cluttered
    n_shorter = 0
    for name in ("pbrm_star", "pbrm_star_shortcut"):  # (corner cuts would follow either)
        p = make_planner(name, sc3, world, roadmap=rm, corner_cuts=0, hybrid_shortcut=True)
        loop = make_planner(name, sc3, world, roadmap=rm, corner_cuts=0, hybrid_shortcut=True)
        loop._backend.impl.path_shortcut = None  # the loop over segment checks
        assert p._backend.impl.path_shortcut is not None
        plain = make_planner("pbrm_star", sc3, world, roadmap=rm, hybrid_shortcut=False,
                             corner_cuts=0)
        for a, b in queries:
            r, r_loop, r0 = p.plan(a, b), loop.plan(a, b), plain.plan(a, b)
            assert r.success == r_loop.success == r0.success
            if not r.success:
                continue
            np.testing.assert_array_equal(r.path, r_loop.path)
            assert r.fcl_collision_free is True
            assert r.length <= r0.length + 1e-9
            n_shorter += name == "pbrm_star" and r.length < r0.length - 1e-6
    assert n_shorter > 0


def test_pbrm_star_corner_cuts_in_one_checker_call_match_the_loop(sc3, sc3_cluttered):
    """pbrm_star's corner cuts (PlannerSettings.corner_cuts, default 2) run as one compiled
    checker call (``CompiledChecker.corner_cut_validator``): the paths equal those of the
    loop over the hybrid checker's segments, are fcl-free, and are never longer than with
    ``corner_cuts=0``, strictly shorter on most queries of a cluttered sc3 world."""
    world, queries, rm = sc3_cluttered
    p = make_planner("pbrm_star", sc3, world, roadmap=rm)
    assert p._backend.impl.corner_cuts == PlannerSettings().corner_cuts > 0
    assert p._backend.impl.path_corner_cut is not None
    loop = make_planner("pbrm_star", sc3, world, roadmap=rm)
    loop._backend.impl.path_corner_cut = None  # the loop over segment checks
    plain = make_planner("pbrm_star", sc3, world, roadmap=rm, corner_cuts=0)
    n_ok = n_shorter = 0
    for a, b in queries:
        r, r_loop, r0 = p.plan(a, b), loop.plan(a, b), plain.plan(a, b)
        assert r.success == r_loop.success == r0.success
        if not r.success:
            continue
        n_ok += 1
        np.testing.assert_array_equal(r.path, r_loop.path)
        assert r.n_collision_checks == r_loop.n_collision_checks >= r0.n_collision_checks
        assert r.fcl_collision_free is True
        assert r.length <= r0.length + 1e-9
        n_shorter += r.length < r0.length - 1e-6
    assert n_ok >= 8 and n_shorter >= n_ok // 2, (n_ok, n_shorter)
    # corner_full without the hybrid shortcuts: the one-call cuts equal the loop's, free,
    # never longer than the corridor program's path, dropping corners on some queries
    kw = {"roadmap": rm, "hybrid_shortcut": False}
    full, loop = (make_planner("pbrm_star", sc3, world, corner_full=True, **kw) for _ in range(2))
    loop._backend.impl.path_corner_cut = None
    bare = make_planner("pbrm_star", sc3, world, corner_cuts=0, **kw)
    n_drop = 0
    for a, b in queries:
        r, r_loop, r0 = full.plan(a, b), loop.plan(a, b), bare.plan(a, b)
        assert r.success == r_loop.success == r0.success
        if r.success:
            np.testing.assert_array_equal(r.path, r_loop.path)
            assert r.fcl_collision_free is True and r.length <= r0.length + 1e-9
            n_drop += len(r.path) < len(r0.path)
    assert n_drop > 0
    with pytest.raises(ValueError, match="corner_fraction"):
        make_planner("pbrm_star", sc3, world, roadmap=rm, corner_fraction=0.0)


def test_bench_plan_warm_repeats_report_cached_latency_without_changing_answers():
    """``warm_repeats`` answers each query again back to back and reports the fastest as
    ``time_warm_ms`` / ``median_warm_ms``; the timed answers themselves are unchanged."""
    from nscdf.bench.plan_bench import format_table, run_plan_benchmark

    kw = {"n_worlds": 1, "n_queries": 3, "planners": ("pbrm", "pbrm_star", "prm"),
          "checkers": ("fastest",), "n_balls": 40, "prm_vertices": 40}
    cold = run_plan_benchmark("sc3", **kw)
    warm = run_plan_benchmark("sc3", **kw, warm_repeats=2)
    assert warm["config"]["warm_repeats"] == 2
    for a, b in zip(cold["queries"], warm["queries"], strict=True):
        assert (a["label"], a["success"], a["length"]) == (b["label"], b["success"], b["length"])
        assert "time_warm_ms" not in a and b["time_warm_ms"] > 0
    for lab, s in warm["summary"].items():
        assert 0 < s["median_warm_ms"] < float("inf"), lab
        assert "median_warm_ms" not in cold["summary"][lab]
    assert "warm ms" in format_table(warm) and "warm ms" not in format_table(cold)
    # the run's own ratios and targets: the same queries, so the summary's medians
    s = cold["summary"]
    ratio = s["prm_fastest"]["median_ms"] / s["pbrm_star"]["median_ms"]
    assert cold["ratios"]["pbrm_star_vs_prm_fastest"]["time_ratio"] == pytest.approx(ratio)
    t = cold["targets"]["pbrm_star_vs_prm_fastest"]
    assert t["value"] == pytest.approx(ratio) and t["met"] is (ratio >= 5.0)
    assert cold["targets"]["pbrm_star_vs_prm_fcl"]["met"] is None  # no python-fcl PRM in this run
    assert "target pbrm_star_vs_prm_fastest" in format_table(cold)
    with pytest.raises(ValueError, match="warm_repeats"):
        run_plan_benchmark("sc3", **kw, warm_repeats=-1)


def test_hybrid_checker_is_set_up_offline_not_in_the_first_query(sc3, sc3_pbrm, sc3_queries, monkeypatch):
    """A PBRM* planner on a given roadmap creates its hybrid checker when it is built: no
    checker is constructed while it answers queries (it once cost the first query of every
    world 30-50 ms)."""
    from nscdf.collision import CompiledChecker

    made = []
    orig = CompiledChecker.__init__

    def counting(self, *a, **k):
        made.append(1)
        orig(self, *a, **k)

    monkeypatch.setattr(CompiledChecker, "__init__", counting)
    star = make_planner("pbrm_star", sc3, SC3_WORLD, roadmap=sc3_pbrm.roadmap)
    assert made  # built with the planner
    made.clear()
    for a, b in sc3_queries:
        star.plan(a, b)
    assert not made


@pytest.mark.parametrize("folded", [False, True])
def test_one_call_query_answers_as_the_op_by_op_query(sc3, folded, same_answer, drop_edges):
    """PBRM and PBRM* with a learned field (numba small batches; dense, or through the
    folded cells as ``fold_field`` makes them for a field with a box) and the compiled
    hybrid checker answer a query in one compiled call (nscdf.plan._fused): path, length,
    corridor, collision-check count and repairs are those of the op-by-op query, including
    queries it leaves to that query (its fall-backs) and after repairs rebuilt the tables."""
    import torch

    from nscdf.learn.field import NeuralSCDF
    from nscdf.learn.model import SCDFNet

    torch.manual_seed(0)
    obs = SCDFNet(3, 4, 128, mean=np.r_[0.0, 0.0, 0.9, 0.3, 0.2, 0.3, 0.08],
                  std=np.r_[1.5, 1.5, 0.5, 0.3, 0.3, 0.3, 0.1])
    slf = SCDFNet(3, 0, 32, mean=np.zeros(3), std=np.ones(3))
    rng = np.random.default_rng(5)
    pts = sc3.sample_uniform(4000, rng)
    g = np.asarray(SC3_WORLD.obstacles[0].g, dtype=float)[None]
    with torch.no_grad():  # lift the random networks: positive on about 70 % of the box
        obs.net[-1].weight *= 10.0
        obs.net[-1].bias -= float(np.quantile(NeuralSCDF(obs, g, None)(pts), 0.3))
        slf.net[-1].bias += 10.0
    box = {"box": (sc3.lower, sc3.upper), "fold_min_gain": 1e-3} if folded else {}
    field = NeuralSCDF(obs, g, slf, margin=0.05, **box)
    kw = {"n_balls": 60, "seed": 1, "hybrid_vertices": 20, "bridge_time": 0.0, "rrt_time": 0.02,
          "max_repairs": 2}
    rm = make_planner("pbrm", sc3, SC3_WORLD, field=field, **kw).roadmap
    assert field.small_batch_folded == folded
    queries = make_queries(sc3, SC3_WORLD, 16, np.random.default_rng(9))
    v = field(np.vstack([q for pair in queries for q in pair]))
    assert (v < field.margin).any() and (v > field.margin).any()  # hybrid and traced ends
    left = {}
    for name in ("pbrm_star", "pbrm"):
        fused, plain = (make_planner(name, sc3, SC3_WORLD, field=field, roadmap=rm,
                                     compiled_query=c, **kw) for c in (True, False))
        assert fused._backend.impl._fused is not None and plain._backend.impl._fused is None
        impl = fused._backend.impl
        answered = []
        one_call = impl._plan_fused
        impl._plan_fused = lambda *a, f=one_call, seen=answered: seen.append(f(*a)) or seen[-1]
        for a, b in queries:
            for checked in (False, True):
                if checked:  # the planner's own query, both ends linked by checked segments
                    r1, r2 = impl.plan(a, b, checked_ends=True), plain._backend.impl.plan(
                        a, b, checked_ends=True)
                else:  # the user's query: exact re-check and repairs
                    r1, r2 = fused.plan(a, b), plain.plan(a, b)
                same_answer(r1, r2)
                if r1.success:
                    np.testing.assert_array_equal(r1.corridor_centres, r2.corridor_centres)
                    np.testing.assert_array_equal(r1.corridor_radii, r2.corridor_radii)
        n_one = sum(r is not None for r in answered)
        assert n_one >= 8, (name, n_one, len(answered))  # most queries in one call
        # the call checks start and goal itself: a bad one is named as op by op; inputs it
        # does not take as they are (a list, float32, strided, read-only) are answered as
        # the float64 array of their values
        a, b = queries[0]
        for q, msg in ((np.r_[a[:2], np.nan], "start is not finite"),
                       (np.r_[a[:2], sc3.upper[2] + 0.1], "start is outside the joint limits"),
                       (np.r_[a[:2], -np.inf], "start is not finite"),
                       (np.r_[a, 0.0], r"start must have shape \(3,\)"),
                       (a[None], r"start must have shape \(3,\)")):
            for p in (impl, plain._backend.impl):
                with pytest.raises(ValueError, match=msg):
                    p.plan(q, b)
                with pytest.raises(ValueError, match=msg.replace("start", "goal")):
                    p.plan(b, q)
        ro = a.copy()
        ro.flags.writeable = False
        a32 = a.astype(np.float32)
        for q, same in ((a.tolist(), a), (np.repeat(a, 2)[::2], a), (ro, a),
                        (a32, a32.astype(np.float64))):
            r1, r2 = impl.plan(q, b), impl.plan(same, b)
            assert (r1.success, r1.n_collision_checks) == (r2.success, r2.n_collision_checks)
            if r1.success:
                np.testing.assert_array_equal(r1.path, r2.path)
        # the answer is copied out of the planner's buffer (a later query leaves it as it
        # was); a buffer too short for it grows and the query is answered again
        solved = []  # queries the one call answers with a path
        for a, b in queries:
            n_before = len(answered)
            if impl.plan(a, b).success and answered[n_before] is not None:
                solved.append((a, b))
        assert len(solved) >= 2
        first, buf = impl.plan(*solved[0]), impl._fused_out
        kept = first.path.copy(), first.corridor_centres.copy(), first.corridor_radii.copy()
        impl._fused_out = np.empty(2)
        n_before = len(answered)
        again = impl.plan(*solved[1])
        assert answered[n_before] is not None and impl._fused_out.size > 2  # grown
        same_answer(again, plain._backend.impl.plan(*solved[1]))
        for x, y in zip((first.path, first.corridor_centres, first.corridor_radii), kept):
            np.testing.assert_array_equal(x, y)
            assert not np.shares_memory(x, buf) and not np.shares_memory(x, impl._fused_out)
        left[name] = len(answered) - n_one
        assert impl._alive.sum() == plain._backend.impl._alive.sum()
        assert impl._alive.sum() < rm.n_balls  # repairs rebuilt the tables on the way
        # a roadmap without edges: linked ends it keeps apart fail in the one call as
        # they do op by op
        drop_edges(rm, impl, plain._backend.impl)
        answered.clear()
        failed = 0
        for a, b in queries:
            r1, r2 = impl.plan(a, b), plain._backend.impl.plan(a, b)
            same_answer(r1, r2)
            failed += r1.message == "no path between start and goal in the roadmap"
        assert failed >= 3 and sum(r is not None for r in answered) >= failed
    assert left["pbrm_star"] >= 1  # and some left to the op-by-op query (conic runs, ...)
