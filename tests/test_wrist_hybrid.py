"""arm6 through its proxy ws (the arm with wrist and tool bounded by one sphere): the bound
the hybrid planner rests on, and the planner itself (nscdf.plan.wrist)."""

from __future__ import annotations

import numpy as np
import pytest

from nscdf import World, systems
from nscdf.collision import CompiledChecker, ExactChecker
from nscdf.plan.api import Planner, PlannerSettings, verify_path
from nscdf.plan.clearance_field import ClearanceField
from nscdf.plan.wrist import WristHybridPlanner, lift_path, proxy_world

A6, WS = systems.get("arm6"), systems.get("ws")


def test_ws_is_arm6s_arm_with_its_wrist_centre():
    assert A6.proxy == "ws" and WS.proxy is None
    np.testing.assert_array_equal(WS.lower, A6.lower[:3])
    np.testing.assert_array_equal(WS.upper, A6.upper[:3])
    q = np.random.default_rng(0).uniform(A6.lower, A6.upper, size=(50, 6))
    Ta, Tw = A6.fk(q), WS.fk(q[:, :3])
    la, lw = A6.model.links, WS.model.links
    for name in ("base_link", "link1", "link2", "link3"):  # the same arm
        np.testing.assert_allclose(Tw[:, lw.index(name)], Ta[:, la.index(name)], atol=1e-12)
    # the sphere sits at the wrist centre (link5's origin) whatever the wrist does
    np.testing.assert_allclose(Tw[:, lw.index("wrist_bound"), :3, 3],
                               Ta[:, la.index("link5"), :3, 3], atol=1e-12)


def test_ws_free_means_arm6_free_for_every_wrist_value():
    """python-fcl on both robots: every arm6 collision (obstacle or self) at random
    configurations is a ws collision at their first three joints."""
    rng = np.random.default_rng(1)
    G = A6.sample_obstacles(60, rng)
    q = rng.uniform(A6.lower, A6.upper, size=(1500, 6))
    ea, ew = ExactChecker(A6), ExactChecker(WS)
    ca, cw = ea.collide_obstacles(q, G), ew.collide_obstacles(q[:, :3], G)
    assert ca.sum() > 1000  # enough arm6 collisions for the implication to be tested
    assert not (ca & ~cw).any()
    assert (cw & ~ca).any()  # the sphere is conservative, not the same robot
    sa, sw = ea.collide_self(q), ew.collide_self(q[:, :3])
    assert sa.sum() > 20
    assert not (sa & ~sw).any()


def test_proxy_world_keeps_the_obstacles_and_refuses_systems_without_a_proxy():
    w = World("arm6", [{"family": "box", "g": [0.4, 0.1, 0.3, 0.1, 0.1, 0.1]}])
    pw = proxy_world(A6, w)
    assert pw.system == "ws" and pw.geometry("box").tolist() == w.geometry("box").tolist()
    with pytest.raises(ValueError, match="sc3 has no proxy"):
        proxy_world(systems.get("sc3"), World("sc3", []))


def test_lift_path_moves_the_wrist_linearly_in_arc_length():
    p = np.array([[0.0, 0.0, 0.0], [3.0, 0.0, 0.0], [3.0, 1.0, 0.0]])
    out = lift_path(p, np.array([0.0, 1.0, 2.0]), np.array([4.0, 1.0, -2.0]))
    assert out.shape == (3, 6)
    np.testing.assert_array_equal(out[:, :3], p)
    np.testing.assert_allclose(out[:, 3], [0.0, 3.0, 4.0])  # 3/4 of the length at the corner
    np.testing.assert_allclose(out[:, 5], [2.0, -1.0, -2.0])
    still = lift_path(p[:1], np.zeros(3), np.ones(3))  # the arm still: the wrist moves alone
    np.testing.assert_array_equal(still, [[0, 0, 0, 0, 0, 0], [0, 0, 0, 1, 1, 1]])
    with pytest.raises(ValueError, match="proxy path"):
        lift_path(np.zeros((0, 3)), np.zeros(3), np.zeros(3))


@pytest.mark.parametrize("linked", [(False, False), (True, False), (False, True), (True, True)])
def test_the_compiled_lift_joins_the_linked_ends_to_the_lifted_path(linked):
    from nscdf.plan.wrist import _lift_join

    rng = np.random.default_rng(4)
    p = rng.normal(size=(7, 3))
    p[3] = p[2]  # a repeated point is dropped
    start, goal = rng.normal(size=6), rng.normal(size=6)
    if not linked[0]:
        start[:3] = p[0]
    if not linked[1]:
        goal[:3] = p[-1]
    path, length = _lift_join(p, start, goal, *linked)
    want = np.vstack([start[None]] * linked[0] + [lift_path(p, start[3:], goal[3:])]
                     + [goal[None]] * linked[1])
    want = want[np.r_[True, np.any(np.diff(want, axis=0) != 0, axis=1)]]
    np.testing.assert_allclose(path, want, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(path[0], start)
    np.testing.assert_array_equal(path[-1], goal)
    assert length == pytest.approx(np.linalg.norm(np.diff(want, axis=0), axis=1).sum())
    still, zero = _lift_join(np.zeros((1, 3)), np.zeros(6), np.zeros(6), False, False)
    assert still.shape == (2, 6) and zero == 0.0


@pytest.fixture(scope="module")
def hybrid():
    """arm6 in a world with one box, PBRM* through ws's certified clearance field."""
    world = World("arm6", [{"family": "box", "g": [0.45, 0.0, 0.25, 0.12, 0.25, 0.12]}])
    settings = PlannerSettings(n_balls=40, hybrid_vertices=60, bridge_time=0.0, rrt_time=0.0,
                               fold_field=False, seed=0)
    return world, Planner("pbrm_star", A6, world, settings=settings)


def test_arm6_plans_through_ws_by_default(hybrid):
    _world, planner = hybrid
    assert planner.proxy == "ws" and isinstance(planner.field, ClearanceField)
    assert planner.field.dim == 3 and planner.roadmap.dim == 3
    assert isinstance(planner._backend.impl, WristHybridPlanner)
    assert planner.build_info["proxy"] == "ws"


def _free_pairs(world, n, rng, ws_colliding: bool):
    """arm6-free configurations whose ws projection collides (or is free)."""
    chk_a, chk_w = CompiledChecker(A6), CompiledChecker(WS)
    pw = proxy_world(A6, world)
    out = []
    while len(out) < n:
        q = A6.sample_free(400, world, rng)
        hit = chk_w.in_collision(q[:, :3], pw)
        assert not chk_a.in_collision(q, world).any()
        out.extend(q[hit == ws_colliding])
    return np.array(out[:n])


def test_hybrid_queries_are_arm6_paths_checked_by_python_fcl(hybrid):
    world, planner = hybrid
    rng = np.random.default_rng(3)
    linked = _free_pairs(world, 3, rng, ws_colliding=True)  # need a checked arm6 link
    plain = _free_pairs(world, 3, rng, ws_colliding=False)
    n_linked = 0
    for start, goal in [(linked[0], plain[0]), (plain[1], linked[1]), (linked[2], plain[2])]:
        r = planner.plan(start, goal)
        if not r.success:  # a link may find no free segment; it must say so
            assert "no checked segment" in r.message or "planner" in r.message
            continue
        assert r.path.shape[1] == 6 and r.fcl_collision_free is True
        np.testing.assert_array_equal(r.path[0], start)
        np.testing.assert_array_equal(r.path[-1], goal)
        assert (r.path >= A6.lower - 1e-12).all() and (r.path <= A6.upper + 1e-12).all()
        assert verify_path(planner.exact, world, r.path, planner.settings.resolution)
        proxy = planner._backend.impl.last_proxy_result
        assert proxy.success and proxy.path.shape[1] == 3
        if CompiledChecker(WS).in_collision(start[None, :3], proxy_world(A6, world))[0]:
            # linked start: the wrist is held along the checked segment into the roadmap
            n_linked += 1
            np.testing.assert_array_equal(r.path[1, 3:], start[3:])
            np.testing.assert_array_equal(r.path[1, :3], proxy.path[0])
        assert r.length == pytest.approx(np.linalg.norm(np.diff(r.path, axis=0), axis=1).sum())
        assert r.length >= np.linalg.norm(goal - start) - 1e-9
    assert n_linked >= 1


def test_an_end_the_proxy_cannot_link_is_linked_by_the_full_robot(hybrid):
    """An end whose ws configuration is free but which ws's planner cannot link (every ws
    segment tried sweeps the sphere through the box): the arm6 segment with the wrist held
    links it, and the query succeeds with a path python-fcl accepts."""
    world, planner = hybrid
    hyb = planner._backend.impl
    inner = hyb._inner
    rng = np.random.default_rng(5)
    q = A6.sample_free(4000, world, rng)
    q = q[~CompiledChecker(WS).in_collision(q[:, :3], proxy_world(A6, world))]
    goal = q[0]
    assert inner.plan(goal[:3], q[1, :3]).success
    found = None
    cand = q[1:600]
    # the ends nearest the box first: those are the ones ws's planner may fail to link
    for e in cand[np.argsort(inner.field(cand[:, :3]))]:
        r = inner.plan(e[:3], goal[:3])
        if not r.success and r.message.startswith("start could not") and hyb._link(e)[0] is not None:
            found = e
            break
    assert found is not None, "no end the ws planner cannot link among 600"
    r = planner.plan(found, goal)
    assert r.success, r.message
    assert r.fcl_collision_free is True
    assert verify_path(planner.exact, world, r.path, planner.settings.resolution)
    np.testing.assert_array_equal(r.path[0], found)
    np.testing.assert_array_equal(r.path[1, 3:], found[3:])  # the wrist held along the link
    proxy = hyb.last_proxy_result
    np.testing.assert_array_equal(r.path[1, :3], proxy.path[0])
    assert not np.array_equal(proxy.path[0], found[:3])


def test_a_field_of_neither_dimension_is_refused():
    world = World("arm6", [])
    with pytest.raises(ValueError, match="field dimension 4 != system arm6 dof 6 or its proxy ws's 3"):
        Planner("pbrm", A6, world, field=ClearanceField(systems.get("sc4"), World("sc4", [])),
                build=False)


def test_arm6_fields_are_ws_fields():
    from pathlib import Path

    from nscdf.plan.cli import default_models_dir, load_field

    assert default_models_dir("arm6") == Path("results/ws/models")
    assert default_models_dir("wd") == Path("results/wd/models")
    world = World("arm6", [{"family": "box", "g": [0.4, 0.1, 0.3, 0.1, 0.1, 0.1]}])
    field, name = load_field("clearance", A6, world)
    assert name == "clearance (ws)" and isinstance(field, ClearanceField) and field.dim == 3
    with pytest.raises(ValueError, match="results/ws/models|no \\*.safetensors"):
        load_field("learned", A6, world, models_dir="/nonexistent/models")


def test_rejected_hybrid_paths_are_repaired_in_the_proxy_roadmap(repair_counts):
    """A ws field that misses a box of the world: python-fcl rejects arm6 paths through it,
    and the repair drops the ws balls holding the colliding states' first three joints."""
    from nscdf.bench.worlds import make_queries

    known = {"family": "box", "g": [0.45, 0.30, 0.25, 0.12, 0.12, 0.12]}
    hidden = {"family": "box", "g": [0.40, -0.25, 0.35, 0.25, 0.25, 0.25]}
    world = World("arm6", [known, hidden])
    wrong = ClearanceField(WS, World("ws", [known]))
    queries = make_queries(A6, world, 10, np.random.default_rng(11))
    opts = {"field": wrong, "n_balls": 60, "seed": 3, "hybrid": False, "fold_field": False}
    plain = Planner("pbrm", A6, world, max_repairs=0, **opts)
    fixed = Planner("pbrm", A6, world, roadmap=plain.roadmap, max_repairs=20, **opts)
    rejected_plain, rejected_fixed, repaired = repair_counts(plain, fixed, queries,
                                                            ExactChecker(A6), world)
    assert rejected_plain > 0 and repaired > 0
    assert rejected_fixed < rejected_plain
    inner = fixed._backend.impl._inner
    assert inner._alive.sum() < plain.roadmap.n_balls  # ws balls were invalidated


@pytest.mark.slow  # on empty numba caches its ws field, ws query and arm6 call compile for 4-7 min
def test_one_call_wrist_query_answers_as_the_python_steps(same_answer, drop_edges):
    """With a learned ws field (numba small batches) the proxy planner has a one-call query,
    and so the arm6 query is one compiled call too (``fused_wrist_query``: links, ws query,
    the retry of step 3, lift): path, length, messages, collision-check counts, phases and
    the ws result are those of the Python steps over the op-by-op ws query."""
    import torch

    from nscdf.bench.worlds import make_queries
    from nscdf.learn.field import NeuralSCDF
    from nscdf.learn.model import SCDFNet

    world = World("arm6", [{"family": "box", "g": [0.45, 0.0, 0.25, 0.12, 0.25, 0.12]}])
    torch.manual_seed(2)
    obs = SCDFNet(3, 6, 128, mean=np.r_[0.0, 0.3, 0.0, 0.4, 0.0, 0.3, 0.15, 0.15, 0.15],
                  std=np.r_[1.5, 1.0, 1.0, 0.3, 0.3, 0.3, 0.1, 0.1, 0.1])
    slf = SCDFNet(3, 0, 32, mean=np.zeros(3), std=np.ones(3))
    g = np.asarray(world.obstacles[0].g, dtype=float)[None]
    pts = WS.sample_uniform(4000, np.random.default_rng(5))
    with torch.no_grad():  # lift the random networks: positive on about 70 % of the box
        obs.net[-1].weight *= 10.0
        obs.net[-1].bias -= float(np.quantile(NeuralSCDF(obs, g, None)(pts), 0.3))
        slf.net[-1].bias += 10.0
    field = NeuralSCDF(obs, g, slf, margin=0.05)
    kw = {"n_balls": 40, "seed": 1, "hybrid_vertices": 30, "bridge_time": 0.0, "rrt_time": 0.0,
          "max_repairs": 2, "fold_field": False}
    rng = np.random.default_rng(7)
    queries = [tuple(q) for q in make_queries(A6, world, 12, rng)]
    ends = _free_pairs(world, 8, rng, ws_colliding=True)  # ends the arm6 links must reach
    queries += [(ends[i], queries[i][1]) for i in range(4)] + [
        (queries[i][0], ends[4 + i]) for i in range(4)]
    for name in ("pbrm_star", "pbrm"):
        fused = Planner(name, A6, world, field=field, **kw)
        plain = Planner(name, A6, world, field=field, roadmap=fused.roadmap,
                        compiled_query=False, **kw)
        hf, hp = fused._backend.impl, plain._backend.impl
        assert hf._fused_entry is not None and hp._fused is None
        answered = []
        one_call = hf._plan_fused
        hf._plan_fused = lambda *a, f=one_call, seen=answered: seen.append(f(*a)) or seen[-1]
        for a, b in queries:
            for checked in (False, True):
                if checked:
                    r1, r2 = hf.plan(a, b, checked_ends=True), hp.plan(a, b, checked_ends=True)
                else:
                    r1, r2 = fused.plan(a, b), plain.plan(a, b)
                same_answer(r1, r2)
                if r1.success:
                    p1, p2 = hf.last_proxy_result, hp.last_proxy_result
                    np.testing.assert_array_equal(p1.path, p2.path)
                    np.testing.assert_array_equal(p1.corridor_centres, p2.corridor_centres)
                    assert p1.n_collision_checks == p2.n_collision_checks
        n_one = sum(r is not None for r in answered)
        assert n_one >= len(queries), (name, n_one, len(answered))  # most answers in one call
        assert hf._inner._alive.sum() == hp._inner._alive.sum()
        assert hf._inner._alive.sum() < fused.roadmap.n_balls  # repairs rebuilt ws's tables
        # a ws roadmap without edges: ends the roadmap keeps apart fail in the one call as
        # in the Python steps, after step 3 linked the ends ws found free by arm6 segments
        drop_edges(fused.roadmap, hf._inner, hp._inner)
        answered.clear()
        failed = 0
        for a, b in queries:
            r1, r2 = hf.plan(a, b), hp.plan(a, b)
            same_answer(r1, r2)
            failed += r1.message == "ws planner: no path between start and goal in the roadmap"
        assert failed >= 3 and sum(r is not None for r in answered) >= failed
