"""Core planner tests: analytic fields, sphere tracing, PBRM roadmap, PBRM/PBRM* queries and
the Appendix E corridor program. Everything is seeded and runs on exact analytic fields."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from nscdf.plan._kernels import stored_chain_edge
from nscdf.plan.analytic import BoxWorldField, SphereWorldField
from nscdf.plan.corridor import CorridorSolver, project_into_lens
from nscdf.plan.field import DistanceField
from nscdf.plan.pbrm import PBRMPlanner
from nscdf.plan.roadmap import (
    EDGE_BALL,
    EDGE_HYBRID,
    EDGE_POLYTOPE,
    Roadmap,
    _component_labels,
    add_hybrid_vertices,
    bridge_components,
    build_roadmap,
    connect_components,
)
from nscdf.plan.tracing import effective_radius, segment_free, segments_free


# ----------------------------------------------------------------------------- helpers
def sphere_world(dim: int, n_obs: int, seed: int) -> SphereWorldField:
    rng = np.random.default_rng(seed)
    return SphereWorldField(rng.uniform(-0.6, 0.6, (n_obs, dim)), rng.uniform(0.15, 0.3, n_obs))


def densify(path: np.ndarray, step: float = 1e-3) -> np.ndarray:
    """(K, D) polyline -> dense samples with spacing <= step (end points included)."""
    out = [path[:1]]
    for a, b in itertools.pairwise(path):
        n = max(int(np.ceil(np.linalg.norm(b - a) / step)), 1)
        t = np.linspace(0.0, 1.0, n + 1)[1:, None]
        out.append(a + t * (b - a))
    return np.vstack(out)


def free_queries(field, lower, upper, n, rng, min_clear=0.02):
    qs = []
    while len(qs) < n:
        q = rng.uniform(lower, upper, (2, len(lower)))
        if np.all(effective_radius(field, q, lower, upper) > min_clear):
            qs.append(q)
    return qs


BOX = (-np.ones(2), np.ones(2))
BOX3 = (-np.ones(3), np.ones(3))


@pytest.fixture(scope="module")
def world3():
    field = sphere_world(3, 5, seed=3)
    lower, upper = BOX3
    rm = build_roadmap(field, lower, upper, n_balls=250, rng=0)
    return field, lower, upper, rm


# ----------------------------------------------------------------------------- fields
@pytest.mark.parametrize(
    "field",
    [
        SphereWorldField(np.array([[0.2, -0.1, 0.3], [-0.4, 0.5, 0.0]]), np.array([0.3, 0.2])),
        BoxWorldField(
            np.array([[0.2, -0.1, 0.3], [-0.4, 0.5, 0.0]]),
            np.array([[0.3, 0.1, 0.2], [0.2, 0.2, 0.4]]),
        ),
    ],
)
def test_analytic_fields_protocol_and_gradients(field):
    assert isinstance(field, DistanceField)
    rng = np.random.default_rng(0)
    q = rng.uniform(-1, 1, (200, 3))
    v, g = field.value_and_grad(q)
    comp_v, comp_g = field.components(q)
    assert v.shape == (200,) and g.shape == (200, 3) and comp_v.shape == (200, 2)
    assert comp_g.shape == (200, 2, 3)
    np.testing.assert_allclose(v, field(q))
    np.testing.assert_allclose(v, comp_v.min(axis=1))
    h = 1e-6
    fd = np.stack([(field(q + h * e) - field(q - h * e)) / (2 * h) for e in np.eye(3)], axis=1)
    # away from kinks (ties between components / box faces) the gradient is exact
    ok = np.abs(fd - g).max(axis=1) < 1e-4
    assert ok.mean() > 0.95
    np.testing.assert_allclose(np.linalg.norm(g, axis=1), 1.0, atol=1e-9)


def test_box_field_exact_values():
    f = BoxWorldField(np.zeros((1, 2)), np.array([[1.0, 0.5]]))
    q = np.array([[2.0, 0.0], [2.0, 1.5], [0.0, 0.0], [0.9, 0.0]])
    np.testing.assert_allclose(f(q), [1.0, np.sqrt(2.0), -0.5, -0.1])


# ----------------------------------------------------------------------------- tracing
@pytest.mark.parametrize("dim", [2, 3])
def test_sphere_tracing_never_crosses_obstacle(dim):
    field = sphere_world(dim, 6, seed=dim)
    lower, upper = -np.ones(dim), np.ones(dim)
    rng = np.random.default_rng(10 + dim)
    a = rng.uniform(lower, upper, (400, dim))
    b = rng.uniform(lower, upper, (400, dim))
    free, n_evals = segments_free(field, a, b, lower, upper)
    assert n_evals > 0 and 20 < free.sum() < 400
    for ai, bi in zip(a[free], b[free]):
        pts = densify(np.stack([ai, bi]), 2e-3)
        assert field(pts).min() > 0.0
        assert np.all(pts >= lower) and np.all(pts <= upper)
    # segments through an obstacle centre are always rejected
    c = field.centres
    u = rng.normal(size=c.shape)
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    through_a, through_b = c - 0.35 * u, c + 0.35 * u
    bad, _ = segments_free(field, through_a, through_b, lower, upper)
    assert not bad.any()
    # single-segment API agrees with the batch
    for i in range(20):
        assert segment_free(field, a[i], b[i], lower, upper)[0] == free[i]
    # ending in a ball proven free (radius = field at b): stops at its surface, proves the
    # same segments (the rest lies inside the ball) with fewer evaluations, and still
    # never crosses an obstacle
    r_b = np.maximum(field(b), 0.0)
    free_b, n_b = segments_free(field, a, b, lower, upper, end_radius=r_b)
    assert n_b < n_evals and free_b.sum() >= free.sum()
    for ai, bi in zip(a[free_b], b[free_b]):
        assert field(densify(np.stack([ai, bi]), 2e-3)).min() > 0.0
    with pytest.raises(ValueError, match="end_radius"):
        segments_free(field, a, b, lower, upper, end_radius=r_b[:3])


def test_tracing_respects_joint_limits():
    field = SphereWorldField(np.array([[5.0, 5.0]]), np.array([0.1]))  # far away
    lower, upper = BOX
    ok, _ = segment_free(field, np.array([-0.5, 0.0]), np.array([0.5, 0.0]), lower, upper)
    assert ok
    # a segment leaving the joint-limit box is rejected although the field is positive
    ok, _ = segment_free(field, np.array([-0.5, 0.0]), np.array([1.2, 0.0]), lower, upper)
    assert not ok
    ok, _ = segment_free(field, np.array([0.0, 0.9]), np.array([0.5, 0.99]), lower, upper)
    assert ok


# ----------------------------------------------------------------------------- roadmap
def test_roadmap_balls_and_edges_are_free(world3, tmp_path):
    field, lower, upper, rm = world3
    assert rm.n_balls == 250 and not rm.stats["saturated"]
    np.testing.assert_array_less(0.0, rm.radii)
    assert np.all(rm.radii <= effective_radius(field, rm.centres, lower, upper) + 1e-12)
    # samples inside every ball are free and in the limits
    rng = np.random.default_rng(1)
    u = rng.normal(size=(250, 20, 3))
    u *= (rng.uniform(size=(250, 20, 1)) ** (1 / 3)) / np.linalg.norm(u, axis=2, keepdims=True)
    pts = (rm.centres[:, None] + rm.radii[:, None, None] * u).reshape(-1, 3)
    assert field(pts).min() >= -1e-12 and np.all(pts >= lower) and np.all(pts <= upper)
    e, k = rm.edges, rm.edge_kinds
    assert np.all(e[:, 0] < e[:, 1]) and len(np.unique(e, axis=0)) == len(e)
    d = np.linalg.norm(rm.centres[e[:, 0]] - rm.centres[e[:, 1]], axis=1)
    rsum = rm.radii[e[:, 0]] + rm.radii[e[:, 1]]
    assert np.all(d[k == EDGE_BALL] < rsum[k == EDGE_BALL])
    assert np.all(d[k == EDGE_POLYTOPE] >= rsum[k == EDGE_POLYTOPE] - 1e-6)
    assert (k == EDGE_BALL).sum() > 0 and (k == EDGE_POLYTOPE).sum() > 0
    for i, j in e[k == EDGE_POLYTOPE][:200]:
        assert field(densify(rm.centres[[i, j]], 5e-3)).min() > 0.0
    # stored ball chains: only polytope edges have one; each ball is free (field > 0
    # inside it), consecutive balls overlap, the chain starts inside edge[0]'s ball's
    # reach and ends overlapping edge[1]'s ball
    counts = np.diff(rm.chain_ptr)
    assert counts[k == EDGE_BALL].sum() == 0 and counts[k == EDGE_POLYTOPE].sum() > 0
    assert rm.stats["n_chain_balls"] == len(rm.chain_radii) == rm.chain_ptr[-1]
    for e_i in np.flatnonzero(counts)[:100]:
        c, r = rm.edge_chain(e_i)
        i, j = e[e_i]
        cc = np.vstack([rm.centres[i], c, rm.centres[j]])
        rr = np.concatenate([[rm.radii[i]], r, [rm.radii[j]]])
        assert np.all(np.linalg.norm(np.diff(cc, axis=0), axis=1) < rr[:-1] + rr[1:])
        np.testing.assert_array_less(0.0, r)
        assert np.all(r <= field(c) - field.margin + 1e-12)
    # save / load round trip answers identically
    path = tmp_path / "roadmap.npz"
    rm.save(path)
    rm2 = Roadmap.load(path)
    np.testing.assert_array_equal(rm2.edges, rm.edges)
    np.testing.assert_array_equal(rm2.chain_ptr, rm.chain_ptr)
    np.testing.assert_array_equal(rm2.chain_centres, rm.chain_centres)
    assert rm2.stats == rm.stats
    p1 = PBRMPlanner(field, lower, upper, rm, star=True)
    p2 = PBRMPlanner(field, lower, upper, rm2, star=True)
    for s, g in free_queries(field, lower, upper, 10, np.random.default_rng(5)):
        r1, r2 = p1.plan(s, g), p2.plan(s, g)
        assert r1.success == r2.success
        np.testing.assert_array_equal(r1.path, r2.path)


def test_pbrm_star_uses_stored_chains_and_old_roadmaps_still_work(world3):
    field, lower, upper, rm = world3
    bare = Roadmap(rm.centres, rm.radii, rm.edges, rm.edge_kinds, rm.lower, rm.upper,
                   rm.margin, dict(rm.stats))  # as saved before chains existed
    class Counting:  # the same field, counting evaluated configurations
        def __init__(self):
            self.dim, self.margin, self.n = field.dim, field.margin, 0

        def __call__(self, q):
            self.n += len(q)
            return field(q)

        def value_and_grad(self, q):
            self.n += len(q)
            return field.value_and_grad(q)

    fa, fb = Counting(), Counting()
    with_chains = PBRMPlanner(fa, lower, upper, rm, star=True)
    without = PBRMPlanner(fb, lower, upper, bare, star=True)
    used = 0
    for s, g in free_queries(field, lower, upper, 20, np.random.default_rng(7)):
        na, nb = fa.n, fb.n
        a, b = with_chains.plan(s, g), without.plan(s, g)
        used += fa.n - na < fb.n - nb
        assert a.success == b.success
        if not a.success:
            continue
        # both paths are free and no longer than the centre path of PBRM
        ref = PBRMPlanner(field, lower, upper, rm).plan(s, g).length
        for res in (a, b):
            assert field(densify(res.path, 2e-3)).min() > 0.0 and res.length <= ref + 1e-9
    assert used > 0  # stored chains replaced some online tracing


def test_compiled_optimise_equals_the_general_code(world3, monkeypatch):
    """PBRM*'s compiled corridor step (stored chains, chains traced between two compiled
    calls, pruning and the closed-form run answers) gives the general code's paths and
    corridors bit for bit: with stored chains (both orientations), with traced ones (a
    roadmap without chains), and when a run needs the conic program (few pull sweeps: the
    general code takes over)."""
    import nscdf.plan.pbrm as pbrm_mod

    field, lower, upper, rm = world3
    bare = Roadmap(rm.centres, rm.radii, rm.edges, rm.edge_kinds, rm.lower, rm.upper,
                   rm.margin, dict(rm.stats))
    statuses = []
    real = pbrm_mod.optimise_corridor

    def spy(*args):
        out = real(*args)
        statuses.append(int(out[0]))
        return out

    monkeypatch.setattr(pbrm_mod, "optimise_corridor", spy)
    queries = free_queries(field, lower, upper, 30, np.random.default_rng(11))
    n_ok = 0
    for roadmap, sweeps in ((rm, None), (bare, None), (rm, 1)):
        fast, general = (PBRMPlanner(field, lower, upper, roadmap, star=True, compiled_optimise=c)
                         for c in (True, False))
        for p in (fast, general):
            if sweeps is not None:
                p.corridor.pull_sweeps = sweeps
        for s, g in queries:
            a, b = fast.plan(s, g), general.plan(s, g)
            assert a.success == b.success and a.message == b.message
            if a.success:
                n_ok += 1
                np.testing.assert_array_equal(a.path, b.path)
                np.testing.assert_array_equal(a.corridor_centres, b.corridor_centres)
                np.testing.assert_array_equal(a.corridor_radii, b.corridor_radii)
                assert a.length == b.length
    assert n_ok >= 60
    assert {0, 1, 2} <= set(statuses), sorted(set(statuses))  # every branch was taken
    # the chain lookup: each stored chain from either end, nothing for other pairs or for
    # an invalidated edge
    (ptr, nb, sgn), _ = pbrm_mod._chain_arrays(rm)
    alive = np.ones(len(rm.edge_kinds), dtype=bool)
    has = np.flatnonzero(np.diff(rm.chain_ptr) > 0)
    assert len(has) > 5
    for e in has[:40].tolist():
        u, v = (int(x) for x in rm.edges[e])
        assert stored_chain_edge(u, v, ptr, nb, sgn, alive) == e + 1
        assert stored_chain_edge(v, u, ptr, nb, sgn, alive) == -(e + 1)
        alive[e] = False
        assert stored_chain_edge(u, v, ptr, nb, sgn, alive) == 0
        alive[e] = True
    no_chain = [k for k in range(len(rm.edge_kinds)) if k not in set(has.tolist())]
    u, v = (int(x) for x in rm.edges[no_chain[0]])
    assert stored_chain_edge(u, v, ptr, nb, sgn, alive) == 0
    assert stored_chain_edge(-1, v, ptr, nb, sgn, alive) == 0


def _margin_disc_world():
    """One disc (radius 0.3) with a 0.25 margin, its exact field, an 80-ball roadmap and a
    query whose start lies inside the margin but outside the disc."""
    field = SphereWorldField(np.array([[0.0, 0.0]]), np.array([0.3]), margin=0.25)
    exact = SphereWorldField(np.array([[0.0, 0.0]]), np.array([0.3]))
    lower, upper = BOX
    rm = build_roadmap(field, lower, upper, n_balls=80, rng=0)
    return field, exact, lower, upper, rm, np.array([0.0, 0.45]), np.array([0.0, -0.8])


def test_checked_fallback_connects_an_end_the_field_cannot_link():
    # the start lies inside the margin (no certified ball); the checker refuses the
    # nearest ball surface, so only the fallback over more surfaces can connect it
    field, exact, lower, upper, rm, start, goal = _margin_disc_world()
    assert effective_radius(field, start[None], lower, upper)[0] <= 0 < exact(start[None])[0]
    refused = []

    def checker(a, b):  # exact geometry, but the first segment ever asked for is refused
        out = np.array([exact(densify(np.stack([x, y]), 1e-3)).min() > 0 for x, y in zip(a, b)])
        if not refused:
            refused.append(b[0].copy())
            out[0] = False
        return out

    r = PBRMPlanner(field, lower, upper, rm, segment_checker=checker, k_neighbors=1,
                    k_fallback=1, rrt_time=0).plan(start, goal)
    assert not r.success and "start" in r.message
    refused.clear()
    r = PBRMPlanner(field, lower, upper, rm, segment_checker=checker, k_neighbors=1,
                    k_fallback=20, rrt_time=0).plan(start, goal)
    assert r.success and exact(densify(r.path, 1e-3)).min() > 0.0
    assert not np.allclose(r.path[1], refused[0])  # it entered the roadmap elsewhere


def _exact_checker(exact, counter=None):
    def checker(a, b):
        if counter is not None:
            counter.append(len(a))
        return np.array([exact(densify(np.stack([x, y]), 1e-3)).min() > 0 for x, y in zip(a, b)])

    return checker


def test_rrt_fallback_leaves_a_pocket_no_straight_segment_leaves():
    # the start lies inside the margin; the checker also refuses every segment from the
    # start longer than 0.08 (a pocket), so no straight link reaches a ball surface
    field, exact, lower, upper, rm, start, goal = _margin_disc_world()
    free = _exact_checker(exact)

    def pocket(a, b):
        out = free(a, b)
        leaves = np.all(a == start, axis=1) & (np.linalg.norm(b - a, axis=1) > 0.08)
        return out & ~leaves

    kw = {"segment_checker": pocket, "k_fallback": 80}
    r = PBRMPlanner(field, lower, upper, rm, rrt_time=0, **kw).plan(start, goal)
    assert not r.success and "start could not be connected" in r.message
    for star in (False, True):
        r = PBRMPlanner(field, lower, upper, rm, star=star, rrt_time=2.0, **kw).plan(start, goal)
        assert r.success
        assert exact(densify(r.path, 1e-3)).min() > 0.0
        assert np.linalg.norm(r.path[1] - r.path[0]) <= 0.08 + 1e-12  # out of the pocket
        # the corridor holds the RRT's checked states (radius 0) before the roadmap balls
        assert r.corridor_radii[0] <= 0 and r.corridor_radii[1] == 0.0
        assert np.any(r.corridor_radii > 0)


def _split_roadmap_world():
    """Four spheres with narrow passages between them: the margin (0.12) splits the
    roadmap, the exact geometry (margin 0) has the passages free."""
    centres = np.array([[0.0, 0.5], [0.0, -0.5], [0.6, 0.0], [-0.6, 0.0]])
    radii = np.full(4, 0.35)
    field = SphereWorldField(centres, radii, margin=0.12)
    exact = SphereWorldField(centres, radii)
    lower, upper = BOX
    return field, exact, lower, upper, build_roadmap(field, lower, upper, n_balls=150, rng=1)


def test_rrt_bridges_roadmap_components_the_margin_splits():
    # no hybrid edges join the components; a query across them fails without the RRT and
    # is answered with checked segments with it
    field, exact, lower, upper, rm = _split_roadmap_world()
    plain = PBRMPlanner(field, lower, upper, rm, segment_checker=_exact_checker(exact))
    labels = plain.graph.labels
    assert labels.max() > 0
    big = np.argsort(np.bincount(labels))[::-1][:2]  # the two largest components
    a = np.flatnonzero(labels == big[0])[0]
    b = np.flatnonzero(labels == big[1])[0]
    start, goal = rm.centres[a], rm.centres[b]
    r = plain.plan(start, goal)
    assert not r.success and "no path" in r.message
    calls = []
    bridged = PBRMPlanner(field, lower, upper, rm, segment_checker=_exact_checker(exact, calls),
                          rrt_bridge_time=2.0)
    r = bridged.plan(start, goal)
    assert r.success and calls and r.n_collision_checks >= len(calls)
    assert exact(densify(r.path, 1e-3)).min() > 0.0
    assert np.any(r.corridor_radii == 0)  # checked RRT states between the components


def test_ball_region_rrt_contract():
    from nscdf.plan.ompl_adapters import BallRegionRRT

    exact = SphereWorldField(np.array([[0.0, 0.0]]), np.array([0.4]))
    lower, upper = BOX
    seen = []
    check = _exact_checker(exact, seen)
    rrt = BallRegionRRT(lower, upper, check)
    centres, reach = np.array([[0.0, 0.8], [0.9, 0.9]]), np.array([0.1, 0.05])
    q = np.array([0.0, -0.7])
    path, j, n = rrt.plan(q, centres, reach, seconds=2.0)
    assert path is not None and np.linalg.norm(path[-1] - centres[j]) <= reach[j]
    assert n == len(seen) > 0  # every state and motion went through the checker
    pts = np.vstack([q, path])
    assert check(pts[:-1], pts[1:]).all()  # each motion of the path is free
    with pytest.raises(ValueError, match="reach"):
        rrt.plan(q, centres, np.array([0.1, 0.0]))
    # blocked everywhere: no solution within the budget, no exception
    blocked = BallRegionRRT(lower, upper, lambda a, b: np.zeros(len(a), dtype=bool))
    assert blocked.plan(q, centres, reach, seconds=0.05)[0] is None


def test_connect_components_joins_with_checked_free_edges():
    # the exact geometry proves the segments joining the components the margin splits
    _, exact, _, _, rm = _split_roadmap_world()

    def n_components(r):
        from scipy.sparse import coo_matrix
        from scipy.sparse.csgraph import connected_components

        e = r.edges.reshape(-1, 2)
        adj = coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(r.n_balls, r.n_balls))
        return connected_components(adj, directed=False)[0]

    def checker(a, b):
        return np.array([exact(densify(np.stack([x, y]), 1e-3)).min() > 0 for x, y in zip(a, b)])

    before = n_components(rm)
    assert before > 1
    added = connect_components(rm, checker)
    assert added > 0 and n_components(rm) < before
    assert rm.stats["n_hybrid_edges"] == added and len(rm.chain_ptr) == len(rm.edges) + 1
    hybrid = rm.edges[rm.edge_kinds == EDGE_HYBRID]
    assert len(hybrid) == added and np.all(hybrid[:, 0] < hybrid[:, 1])
    for i, j in hybrid:  # the whole centre segment is free, not only the checked gap
        assert exact(densify(rm.centres[[i, j]], 1e-3)).min() > 0.0


def test_bridge_components_joins_with_checked_rrt_paths():
    # no straight segment tried (connect_components not run): RRT paths, every motion
    # checked, join the components the margin splits; all new vertices have radius 0
    _, exact, _, _, rm = _split_roadmap_world()
    calls = []
    checker = _exact_checker(exact, calls)
    n0, _ = _component_labels(rm)
    assert n0 > 1
    m0, e0 = rm.n_balls, len(rm.edges)
    joined = bridge_components(rm, checker, seconds=1.0, max_components=n0, seed=3)
    n1, lab1 = _component_labels(rm)
    assert joined > 0 and n1 == n0 - joined and calls
    assert rm.stats["n_bridges"] == joined and rm.stats["n_bridge_vertices"] == rm.n_balls - m0
    assert np.all(rm.radii[m0:] == 0) and len(rm.chain_ptr) == len(rm.edges) + 1
    new = rm.edges[e0:]
    assert np.all(rm.edge_kinds[e0:] == EDGE_HYBRID) and np.all(new[:, 0] < new[:, 1])
    for i, j in new:  # every bridge segment is free in the exact geometry
        assert exact(densify(rm.centres[[i, j]], 1e-3)).min() > 0.0
    # bridge states never form a component of their own: each one holds an original vertex
    assert len(np.unique(lab1[:m0])) == n1
    with pytest.raises(ValueError, match="seconds"):
        bridge_components(rm, checker, seconds=0.0)


def test_bridge_components_never_grows_from_a_rejected_vertex(capfd):
    # a checker that rejects every vertex (a field wrong everywhere): no RRT is started
    # (OMPL would report "no valid initial states"), no motion is checked, and the roadmap
    # is unchanged
    _, _, _, _, rm = _split_roadmap_world()
    motions = []

    def reject_states(a, b):
        motions.extend(np.flatnonzero(np.any(a != b, axis=1)))
        return np.zeros(len(a), dtype=bool)

    m0, e0 = rm.n_balls, len(rm.edges)
    assert bridge_components(rm, reject_states, seconds=0.2, seed=0) == 0
    assert not motions and rm.n_balls == m0 and len(rm.edges) == e0
    assert "valid initial states" not in capfd.readouterr().err


def test_roadmap_saturation_is_reported(caplog):
    field = SphereWorldField(np.array([[0.0, 0.0]]), np.array([0.2]))
    rm = build_roadmap(field, *BOX, n_balls=500, rng=0, max_attempts=300, grow_steps=0)
    assert rm.stats["saturated"] and rm.n_balls < 500 and rm.stats["n_attempts"] == 300
    assert "saturated" in caplog.text


# ----------------------------------------------------------------------------- queries
def test_invalid_queries_raise_clear_errors(world3):
    field, lower, upper, rm = world3
    planner = PBRMPlanner(field, lower, upper, rm)
    ok = free_queries(field, lower, upper, 1, np.random.default_rng(0))[0][0]
    inside_obstacle = field.centres[0]
    with pytest.raises(ValueError, match="start in collision"):
        planner.plan(inside_obstacle, ok)
    with pytest.raises(ValueError, match="goal in collision"):
        planner.plan(ok, inside_obstacle)
    with pytest.raises(ValueError, match="outside the joint limits"):
        planner.plan(np.array([1.5, 0.0, 0.0]), ok)
    with pytest.raises(ValueError, match="shape"):
        planner.plan(ok[:2], ok)
    with pytest.raises(ValueError, match="not finite"):
        planner.plan(ok, np.array([np.nan, 0.0, 0.0]))


def test_no_path_across_a_wall_returns_failure():
    ys = np.linspace(-1.0, 1.0, 21)
    field = SphereWorldField(np.stack([np.zeros_like(ys), ys], axis=1), np.full(21, 0.15))
    lower, upper = BOX
    rm = build_roadmap(field, lower, upper, n_balls=120, rng=0)
    for star in (False, True):
        res = PBRMPlanner(field, lower, upper, rm, star=star).plan(
            np.array([-0.6, 0.3]), np.array([0.6, -0.2])
        )
        assert not res.success and res.message and res.path.shape == (0, 2)
        assert res.length == float("inf")
    # same side works
    res = PBRMPlanner(field, lower, upper, rm).plan(np.array([-0.6, 0.3]), np.array([-0.5, -0.7]))
    assert res.success


@pytest.mark.parametrize("dim", [2, 3])
def test_pbrm_star_paths_are_free_and_not_longer(dim):
    field = sphere_world(dim, 5, seed=20 + dim)
    lower, upper = -np.ones(dim), np.ones(dim)
    rm = build_roadmap(field, lower, upper, n_balls=200, rng=dim)
    pbrm = PBRMPlanner(field, lower, upper, rm)
    star = PBRMPlanner(field, lower, upper, rm, star=True)
    astar = PBRMPlanner(field, lower, upper, rm, search="astar")
    n_success = 0
    for s, g in free_queries(field, lower, upper, 25, np.random.default_rng(dim)):
        r, rs, ra = pbrm.plan(s, g), star.plan(s, g), astar.plan(s, g)
        assert r.success == rs.success == ra.success
        if not r.success:
            continue
        n_success += 1
        assert r.planner == "pbrm" and rs.planner == "pbrm_star"
        assert abs(r.length - ra.length) < 1e-9  # A* and the all-pairs table agree
        assert rs.length <= r.length + 1e-9
        assert set(rs.phases_ms) == set(r.phases_ms) == {"connect", "search", "optimize", "shortcut"}
        assert r.n_collision_checks >= 2 and r.fcl_collision_free is None
        for res in (r, rs):
            np.testing.assert_array_equal(res.path[0], s)
            np.testing.assert_array_equal(res.path[-1], g)
            pts = densify(res.path, 1e-3)
            assert field(pts).min() >= -1e-9, res.planner
            assert np.all(pts >= lower) and np.all(pts <= upper)
            assert len(res.corridor_centres) == len(res.corridor_radii) >= 2
    assert n_success >= 20


@pytest.mark.parametrize("dim", [2, 3])
def test_lazy_links_answer_as_eager_tracing_with_fewer_evaluations(dim):
    """Lazy link validation (trace a query end's candidate links only as the search needs
    them) gives the eager answer (every candidate traced first) on every query, and traces
    less: a sparse roadmap leaves most query balls meeting no roadmap ball, so the ends are
    linked by traced segments (and in 2-D some candidates are blocked by the obstacles)."""
    field = sphere_world(dim, 6, seed=40 + dim)
    lower, upper = -np.ones(dim), np.ones(dim)
    rm = build_roadmap(field, lower, upper, n_balls=15, rng=dim, grow_steps=0)
    for star in (False, True):
        lazy = PBRMPlanner(field, lower, upper, rm, star=star)
        eager = PBRMPlanner(field, lower, upper, rm, star=star, lazy_links=False)
        assert lazy.lazy_links and not eager.lazy_links
        n_traced = n_fewer = 0
        for s, g in free_queries(field, lower, upper, 40, np.random.default_rng(dim)):
            a, b = lazy.plan(s, g), eager.plan(s, g)
            assert a.success == b.success and a.message == b.message
            if a.success:
                np.testing.assert_array_equal(a.path, b.path)
                np.testing.assert_array_equal(a.corridor_radii, b.corridor_radii)
            assert a.n_collision_checks <= b.n_collision_checks
            n_traced += b.n_collision_checks > 2
            n_fewer += a.n_collision_checks < b.n_collision_checks
        assert n_traced >= 20 and n_fewer >= 15, (n_traced, n_fewer)


# ----------------------------------------------------------------------------- corridor
def random_corridor(rng, n, dim):
    """Chain of overlapping balls with start/goal inside the first/last ball."""
    c = np.cumsum(rng.normal(size=(n, dim)) * 0.4, axis=0)
    d = np.linalg.norm(np.diff(c, axis=0), axis=1)
    r = np.full(n, 0.05)
    r[:-1] = np.maximum(r[:-1], rng.uniform(0.5, 0.9, n - 1) * d)
    r[1:] = np.maximum(r[1:], rng.uniform(0.5, 0.9, n - 1) * d)
    u = rng.normal(size=(2, dim))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    start = c[0] + 0.5 * r[0] * u[0]
    goal = c[-1] + 0.5 * r[-1] * u[1]
    return start, goal, c, r


def corridor_cases(rng, trials, n_lo, n_hi):
    """``trials`` random corridors in 2-4 D with ``n_lo <= n < n_hi`` balls and limits 2
    beyond the centres: ``(start, goal, centres, radii, lower, upper)``."""
    for trial in range(trials):
        dim = 2 + trial % 3
        start, goal, c, r = random_corridor(rng, int(rng.integers(n_lo, n_hi)), dim)
        yield start, goal, c, r, c.min(0) - 2, c.max(0) + 2


def test_corridor_constraints_length_and_backends_agree():
    rng = np.random.default_rng(7)
    # the solvers themselves (no straight-segment certificate: test_corridor_straight_...)
    clar = CorridorSolver("clarabel", straight=False, pull=False)
    cvx = CorridorSolver("cvxpy", straight=False)
    for start, goal, c, r, lower, upper in corridor_cases(rng, 12, 2, 10):
        a = clar.solve(start, goal, c, r, lower, upper)
        b = cvx.solve(start, goal, c, r, lower, upper)
        assert a.ok and b.ok, (a.status, b.status)
        for sol in (a, b):
            x = sol.points[1:-1]
            np.testing.assert_array_equal(sol.points[0], start)
            np.testing.assert_array_equal(sol.points[-1], goal)
            assert np.all(np.linalg.norm(x - c[:-1], axis=1) <= r[:-1])
            assert np.all(np.linalg.norm(x - c[1:], axis=1) <= r[1:])
        # never longer than the path through the ball centres
        centre_path = np.vstack([start, c, goal])
        ref = np.linalg.norm(np.diff(centre_path, axis=0), axis=1).sum()
        assert a.length <= ref + 1e-9
        # Clarabel runs at a 1e-7 relative gap (corridor.py), cvxpy at its default 1e-8
        assert abs(a.length - b.length) <= 1e-6 * (1.0 + b.length)


def test_corridor_reduced_program_is_the_full_programs_optimum():
    """The program over the lenses where the path bends gives the full program's optimum,
    with points in every lens, also when the guess of those lenses is empty and every kept
    lens must come from the missed-lens rounds; it solves fewer lenses than the corridor has."""
    rng = np.random.default_rng(11)
    full = CorridorSolver(straight=False, reduce=False, pull=False)
    guess = CorridorSolver(straight=False, pull=False)
    rounds_only = CorridorSolver(straight=False, bend_sweeps=0, max_rounds=64, pull=False)
    smaller = 0
    for trial, (start, goal, c, r, lower, upper) in enumerate(corridor_cases(rng, 30, 3, 25)):
        n, dim = c.shape
        ref = full.solve(start, goal, c, r, lower, upper)
        assert ref.ok and ref.n_lenses == n - 1, ref.status
        for solver in (guess, rounds_only):
            sol = solver.solve(start, goal, c, r, lower, upper)
            assert sol.ok, sol.status
            x = sol.points[1:-1]
            assert x.shape == (n - 1, dim)
            assert np.all(np.linalg.norm(x - c[:-1], axis=1) <= r[:-1] + 1e-12)
            assert np.all(np.linalg.norm(x - c[1:], axis=1) <= r[1:] + 1e-12)
            assert np.all((x >= lower) & (x <= upper))
            assert abs(sol.length - ref.length) <= 1e-6 * (1.0 + ref.length), (trial, solver.bend_sweeps)
            assert sol.n_lenses <= n - 1
            smaller += solver is guess and sol.n_lenses < n - 1
    assert smaller >= 20  # the reduction is the common case on random corridors
    # rounds exhausted (no guess, one round: it only learns which lenses the straight
    # segment misses): the full program is solved and reported as such
    one_round = CorridorSolver(straight=False, bend_sweeps=0, max_rounds=1, pull=False)
    for start, goal, c, r, lower, upper in corridor_cases(rng, 5, 8, 15):
        ref = full.solve(start, goal, c, r, lower, upper)
        sol = one_round.solve(start, goal, c, r, lower, upper)
        assert sol.ok and ref.ok and sol.n_lenses == len(r) - 1
        assert sol.length == ref.length
    # a ball thinner than the shrink slack: the program is infeasible, reported (no crash)
    c = np.array([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]])
    sol = guess.solve(c[1], c[1], c, np.array([1.0, 0.0, 1.0]))
    assert not sol.ok
    from nscdf.plan._kernels import fill_lens_pieces

    kept, missed, X = np.zeros(2, dtype=bool), np.zeros(2, dtype=bool), np.zeros((2, 2))
    # the segment passes through the middle ball's centre: only its negative shrunk radius
    # can empty the two lenses
    assert fill_lens_pieces(c[0], c[2], c, np.array([1.5, 0.0, 1.5]), 1e-7, kept, X, missed) == 2
    assert missed.all()
    with pytest.raises(ValueError, match="bend_sweeps"):
        CorridorSolver(bend_sweeps=-1)


def test_corridor_straight_certificate_is_the_program_optimum():
    """Where the straight segment passes through every lens in order, the solver returns it
    without a program (status "straight"), and Clarabel's optimum has the same length;
    elsewhere the program is solved."""
    rng = np.random.default_rng(3)
    fast = CorridorSolver(reduce=False, pull=False)
    full = CorridorSolver(straight=False, reduce=False, pull=False)
    kinds = []
    for trial in range(40):
        dim = 2 + trial % 3
        n = int(rng.integers(2, 12))
        if trial % 2:  # balls along a line, jittered: the segment often stays inside
            c = np.linspace(0, 1, n)[:, None] * rng.normal(size=dim) * n * 0.3
            c += rng.normal(size=c.shape) * 0.05
            gap = np.linalg.norm(np.diff(c, axis=0), axis=1).max(initial=0.0)
            r = np.full(n, 0.6 * gap + 0.1)  # consecutive balls overlap
            start, goal = c[0] + 0.05 * rng.normal(size=dim), c[-1] + 0.05 * rng.normal(size=dim)
        else:
            start, goal, c, r = random_corridor(rng, n, dim)
        lower = np.minimum(c.min(0), np.minimum(start, goal)) - 2
        upper = np.maximum(c.max(0), np.maximum(start, goal)) + 2
        a = fast.solve(start, goal, c, r, lower, upper)
        b = full.solve(start, goal, c, r, lower, upper)
        assert a.ok and b.ok, (a.status, b.status)
        assert b.status != "straight"
        kinds.append(a.status == "straight")
        x = a.points[1:-1]
        assert np.all(np.linalg.norm(x - c[:-1], axis=1) <= r[:-1])
        assert np.all(np.linalg.norm(x - c[1:], axis=1) <= r[1:])
        if kinds[-1]:
            assert abs(a.length - np.linalg.norm(goal - start)) < 1e-12
            assert abs(b.length - a.length) < 1e-6  # the program finds the same optimum
            u = (goal - start) / np.linalg.norm(goal - start)  # the points lie on the segment
            off = (x - start) - ((x - start) @ u)[:, None] * u
            assert np.abs(off).max() < 1e-9
        else:
            assert a.length == b.length  # solved the same way
    assert 5 <= sum(kinds) <= 35  # both branches exercised
    # an L-shaped corridor: the segment leaves it, the program bends the path
    c = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0]])
    sol = fast.solve(np.zeros(2), np.array([1.0, 1.0]), c, np.full(3, 0.55))
    assert sol.ok and sol.status != "straight" and sol.length > np.sqrt(2) + 1e-3


@pytest.mark.parametrize("pull", [{}, {"pull_check": 10, "pull_relax": 1.0},
                                  {"pull_check": 1, "pull_relax": 1.6}, {"pull_tol": 1e-3}],
                         ids=["default", "gauss-seidel", "relaxed-1.6", "gap-1e-3"])
def test_corridor_pull_is_certified_optimal(pull):
    """The string-pulled path (``pull``, the default) is returned only with a dual bound
    within ``pull_tol`` of its length: that bound never exceeds cvxpy's optimum, the length
    equals it, the points lie in their lenses and limits. Random corridors pruned as the
    planner prunes its own (non-consecutive balls overlap less): most certify, the others
    are solved by the conic program (the sweeps stall where the optimum passes a point
    common to three balls). The same with plain Gauss-Seidel sweeps and with strongly
    over-relaxed ones (the certificate does not depend on how the points got there), and
    with the looser gap of the planner's settings (``corridor_gap``): certified within it,
    never shorter than the optimum."""
    from nscdf.plan.pbrm import _BALL, _prune_corridor

    rng = np.random.default_rng(21)
    gap = pull.get("pull_tol", 1e-6)
    pulled, cvx = CorridorSolver(straight=False, **pull), CorridorSolver("cvxpy", straight=False)
    statuses = []
    for start, goal, c, r, lower, upper in corridor_cases(rng, 40, 4, 25):
        c, r, _ = _prune_corridor(c, r, np.full(len(r) - 1, _BALL, dtype=np.int8))
        a = pulled.solve(start, goal, c, r, lower, upper)
        b = cvx.solve(start, goal, c, r, lower, upper)
        assert a.ok and b.ok, (a.status, b.status)
        statuses.append(a.status)
        x = a.points[1:-1]
        assert np.all(np.linalg.norm(x - c[:-1], axis=1) <= r[:-1])
        assert np.all(np.linalg.norm(x - c[1:], axis=1) <= r[1:])
        assert np.all((x >= lower) & (x <= upper))
        assert -1e-6 * (1.0 + b.length) <= a.length - b.length <= gap * (1.0 + b.length)
        if a.status == "certified":
            assert a.bound <= a.length and a.length - a.bound <= gap * a.length
            assert a.bound <= b.length * (1 + 1e-7)  # cvxpy's own tolerance
            assert a.n_lenses == 0
        else:
            assert np.isnan(a.bound)
    assert statuses.count("certified") >= 20 and "Solved" in statuses, statuses
    with pytest.raises(ValueError, match="pull_tol"):
        CorridorSolver(pull_tol=0.0)
    for bad in (0.9, 2.0, float("nan")):
        with pytest.raises(ValueError, match="pull_relax"):
            CorridorSolver(pull_relax=bad)
    with pytest.raises(ValueError, match="pull_check"):
        CorridorSolver(pull_check=0)


def test_lens_kernels_match_cvxpy():
    """The lens projection and the lens support function (minimum of a linear function,
    the dual bound's pieces) against cvxpy on random lenses, nested balls included."""
    import cvxpy as cp

    from nscdf.plan._kernels import _lens_support, _project_lens

    rng = np.random.default_rng(5)
    tmp = np.empty(3)
    for trial in range(30):
        ca, cb = rng.normal(size=3), rng.normal(size=3)
        d = np.linalg.norm(cb - ca)
        ra = rng.uniform(0.55, 1.2) * d
        rb = rng.uniform(0.55, 1.2) * d if trial % 5 else ra + 1.5 * d  # nested every 5th
        y, w = rng.normal(size=3) * 2, rng.normal(size=3)
        x = cp.Variable(3)
        cons = [cp.norm(x - ca) <= ra, cp.norm(x - cb) <= rb]
        cp.Problem(cp.Minimize(cp.sum_squares(x - y)), cons).solve(solver=cp.CLARABEL)
        proj = y.copy()
        _project_lens(proj, ca, ra, cb, rb, tmp)
        # in the lens, and as close to y as cvxpy's projection (whose x is accurate to the
        # square root of its tolerance only)
        assert np.linalg.norm(proj - ca) <= ra + 1e-12 and np.linalg.norm(proj - cb) <= rb + 1e-12
        assert np.linalg.norm(proj - y) <= np.linalg.norm(x.value - y) + 1e-8
        np.testing.assert_allclose(proj, x.value, atol=1e-3)
        lin = cp.Problem(cp.Minimize(w @ x), cons)
        lin.solve(solver=cp.CLARABEL)
        assert _lens_support(w, ca, ra, cb, rb, tmp) == pytest.approx(lin.value, abs=1e-6)


def test_corridor_reports_infeasible_and_projection_works():
    # disjoint balls: no feasible intermediate point, must not return a path
    sol = CorridorSolver().solve(
        np.zeros(2), np.array([3.0, 0.0]), np.array([[0.0, 0.0], [3.0, 0.0]]), np.array([1.0, 1.0])
    )
    assert not sol.ok and sol.points.shape == (0, 2)
    rng = np.random.default_rng(0)
    ca, cb = rng.normal(size=(50, 3)), rng.normal(size=(50, 3))
    d = np.linalg.norm(ca - cb, axis=1)
    ra, rb = 0.7 * d + 0.01, 0.7 * d + 0.01
    x = rng.normal(size=(50, 3)) * 3
    p = project_into_lens(x, ca, ra, cb, rb, 1e-9)
    assert np.all(np.linalg.norm(p - ca, axis=1) <= ra)
    assert np.all(np.linalg.norm(p - cb, axis=1) <= rb)


def test_corridor_pruning_keeps_a_valid_corridor():
    """Redundant balls are dropped only where their neighbours intersect; ends and segment
    joins stay."""
    from nscdf.plan.pbrm import _BALL, _SEGMENT, _prune_corridor

    c = np.array([[0.0, 0], [0.5, 0], [1.0, 0], [1.5, 0], [3.0, 0], [3.5, 0]])
    r = np.array([0.6, 0.6, 0.6, 0.6, 0.6, 0.6])
    j = np.array([_BALL, _BALL, _BALL, _SEGMENT, _BALL], dtype=np.int8)
    pc, pr, pj = _prune_corridor(c, r, j)
    assert pc[0].tolist() == [0.0, 0.0] and pc[-1].tolist() == [3.5, 0.0]
    assert [1.5, 0.0] in pc.tolist() and [3.0, 0.0] in pc.tolist()  # segment ends kept
    assert len(pc) < len(c)
    for k in range(len(pj)):
        d = np.linalg.norm(pc[k + 1] - pc[k])
        assert pj[k] == _SEGMENT or d < pr[k] + pr[k + 1]
    assert list(pj).count(_SEGMENT) == 1


def test_corridor_keeps_the_limits_where_balls_cross_them():
    """Box rows are left out only when every ball lies inside the limits; a corridor whose
    balls cross a limit still gets a path inside the limits, equal to cvxpy's."""
    rng = np.random.default_rng(11)
    clar, cvx = CorridorSolver("clarabel", pull=False), CorridorSolver("cvxpy")
    pulled = CorridorSolver("clarabel")
    for trial in range(6):
        dim = 2 + trial % 2
        start, goal, c, r = random_corridor(rng, int(rng.integers(3, 8)), dim)
        upper = c.max(0) + 2.0
        lower = c.min(0) + 0.3 * (c.max(0) - c.min(0))  # cuts through the corridor
        lower = np.minimum(lower, np.minimum(start, goal))  # the ends stay inside
        a = clar.solve(start, goal, c, r, lower, upper)
        b = cvx.solve(start, goal, c, r, lower, upper)
        assert a.ok and b.ok, (a.status, b.status)
        assert np.all(a.points >= lower - 1e-12) and np.all(a.points <= upper + 1e-12)
        assert abs(a.length - b.length) < 1e-6
        # the pulled path ignores the limits: certified only if it stays inside them
        p = pulled.solve(start, goal, c, r, lower, upper)
        assert p.ok and abs(p.length - b.length) < 1e-6
        assert np.all(p.points >= lower - 1e-12) and np.all(p.points <= upper + 1e-12)
        wide = clar.solve(start, goal, c, r, c.min(0) - 2, c.max(0) + 2)
        assert wide.ok and wide.length <= a.length + 1e-6  # solver tolerance
    keys = set(clar._cache)
    assert any(k[2] for k in keys) and any(not k[2] for k in keys)  # both program forms used


def test_query_kernels_match_numpy():
    """The compiled query pieces (nscdf.plan._kernels) against plain numpy on random data."""
    from scipy.sparse import csr_matrix
    from scipy.sparse.csgraph import dijkstra

    from nscdf.plan._kernels import (
        ball_scan,
        ball_scan_into,
        best_pair,
        checked_runs,
        distinct_consecutive,
        nearest_keys,
        polyline_length,
        predecessor_path,
        surface_targets,
    )
    from nscdf.plan.pbrm import _BALL, _SEGMENT, _prune_corridor

    rng = np.random.default_rng(5)
    for trial in range(200):
        m, d = int(rng.integers(0, 40)), int(rng.integers(1, 7))
        key = rng.normal(size=m)
        key[rng.random(m) < 0.2] = np.inf
        k = int(rng.integers(0, 12))
        ref = np.argsort(key, kind="stable")
        np.testing.assert_array_equal(nearest_keys(key, k), ref[np.isfinite(key[ref])][:k])
        c, rad = rng.normal(size=(m, d)), rng.uniform(0, 1, m) * (rng.random(m) < 0.8)
        alive, q, r = rng.random(m) < 0.9, rng.normal(size=d), float(rng.uniform(0, 1))
        dist, links = ball_scan(c, rad, alive, q, r, 1e-6)
        np.testing.assert_allclose(dist, np.linalg.norm(c - q, axis=1), rtol=1e-12)
        want = np.flatnonzero((np.linalg.norm(c - q, axis=1) < r + rad - 1e-6) & alive & (rad > 0))
        np.testing.assert_array_equal(links, want)
        # each ball's squared distance summed in coordinate order, as ball by ball: same bits
        seq = [math.sqrt(sum((x * x for x in c[i] - q), np.float64(0.0))) for i in range(m)]
        np.testing.assert_array_equal(dist, np.array(seq, dtype=float))
        into_d, into_l = np.full(m, np.nan), np.full(m, -1, dtype=np.int64)  # the rows a caller keeps
        n = ball_scan_into(np.ascontiguousarray(c.T), rad, alive, q, r, 1e-6, into_d, into_l)
        np.testing.assert_array_equal(into_d, dist)
        np.testing.assert_array_equal(into_l[:n], links)
        assert (into_l[n:] == -1).all()
        ids = rng.choice(m, min(m, k), replace=False) if m else np.zeros(0, dtype=np.int64)
        a, b = surface_targets(q, c, rad, dist, ids, 0.9)  # hybrid ends' checked segments
        u = (q - c[ids]) / np.maximum(dist[ids], 1e-12)[:, None]
        np.testing.assert_array_equal(a, np.broadcast_to(q, (len(ids), d)))
        np.testing.assert_allclose(b, c[ids] + 0.9 * rad[ids, None] * u, rtol=1e-12, atol=1e-15)
        poly = rng.normal(size=(m, d))
        want = np.linalg.norm(np.diff(poly, axis=0), axis=1).sum() if m > 1 else 0.0
        assert abs(polyline_length(poly) - want) <= 1e-12 * max(1.0, want)
        if m:  # repeated vertices and radius-0 corridor points on a path
            poly = poly[rng.integers(0, m, m + 3)]
            keep = np.concatenate([[True], np.any(np.diff(poly, axis=0) != 0.0, axis=1)])
            keep[-1] = True
            np.testing.assert_array_equal(distinct_consecutive(poly), keep)
            cr = rng.uniform(0, 1, len(poly)) * (rng.random(len(poly)) < 0.6)
            zero = poly[cr <= 0]
            on = (poly[:, None, :] == zero[None]).all(axis=2).any(axis=1)
            seg = on[:-1] | on[1:]
            edges = np.flatnonzero(np.diff(np.concatenate([[0], seg.astype(np.int8), [0]])))
            np.testing.assert_array_equal(checked_runs(poly, poly, cr).reshape(-1), edges)
    for trial in range(20):  # shortest start-goal path over an all-pairs table
        m = 30
        w = rng.uniform(0.1, 1, (m, m)) * (rng.random((m, m)) < 0.15)
        dist, pred = dijkstra(csr_matrix(np.triu(w, 1)), directed=False, return_predecessors=True)
        s, g = rng.choice(m, 4, replace=False), rng.choice(m, 3, replace=False)
        sw, gw = rng.uniform(0, 1, 4), rng.uniform(0, 1, 3)
        total = dist[np.ix_(s, g)] + sw[:, None] + gw[None, :]
        cost, i, j = best_pair(dist, s, sw, g, gw)
        if np.isfinite(total.min()):
            assert cost == total.min() and total[i, j] == cost
            path = predecessor_path(pred[s[i]], s[i], g[j])
            assert path[0] == s[i] and path[-1] == g[j]
            full = np.triu(w, 1) + np.triu(w, 1).T
            assert np.isclose(sum(full[u, v] for u, v in itertools.pairwise(path)), dist[s[i], g[j]])
        else:
            assert cost == np.inf and i == -1
    for trial in range(200):  # pruning: the reference loop of the docstring
        n = int(rng.integers(1, 12))
        c = np.cumsum(rng.uniform(0.1, 0.6, (n, 2)), axis=0)
        r = rng.uniform(0.2, 0.8, n)
        j = np.where(rng.random(max(n - 1, 0)) < 0.8, _BALL, _SEGMENT).astype(np.int8)
        keep, out_j, i = [0], [], 1
        while i < n:
            last = keep[-1]
            if (i < n - 1 and j[i - 1] == _BALL and j[i] == _BALL
                    and np.linalg.norm(c[i + 1] - c[last]) < r[last] + r[i + 1] - 1e-6):
                i += 1
                continue
            keep.append(i)
            out_j.append(int(j[i - 1]) if keep[-2] == i - 1 else _BALL)
            i += 1
        pc, pr, pj = _prune_corridor(c, r, j)
        np.testing.assert_array_equal(pc, c[keep])
        np.testing.assert_array_equal(pr, r[keep])
        assert pj.tolist() == out_j


def _analytic_checkers(field, lower, upper, seed: int):
    """``(checker_all, checker, sample_free)`` for an analytic field: every segment's verdict
    (densified finely), the first free segment only, in order (the hybrid checker's
    contract), and free samples from a seeded generator."""
    rng = np.random.default_rng(seed)

    def checker_all(a, b):
        return np.array([field(densify(np.stack([x, y]), 1e-3)).min() > 0 for x, y in zip(a, b)])

    def checker(a, b):
        out = np.zeros(len(a), dtype=bool)
        for k in range(len(a)):
            if checker_all(a[k : k + 1], b[k : k + 1])[0]:
                out[k] = True
                break
        return out

    def sample_free(count):
        q = rng.uniform(lower, upper, (4 * count, len(lower)))
        return q[field(q) > 0][:count]

    return checker_all, checker, sample_free


def _assert_shortened(field, a, b, s, g) -> None:
    """``b`` answers ``a``'s query (s, g) with a shortened path: the same ends, never longer,
    free in the analytic world (densified finely)."""
    np.testing.assert_array_equal(b.path[0], s)
    np.testing.assert_array_equal(b.path[-1], g)
    assert b.length <= a.length + 1e-12
    assert field(densify(b.path, 1e-3)).min() > -1e-9


def test_shortcut_pbrm_star_is_checked_free_and_never_longer():
    """PBRM* with checked shortcuts: same ends, every shortcut segment free for the checker
    (here exact: the analytic sphere world densified finely), never longer than PBRM*,
    strictly shorter on some queries; without a checker it is refused."""
    dim = 2
    field = sphere_world(dim, 5, seed=22)
    lower, upper = -np.ones(dim), np.ones(dim)
    rm = build_roadmap(field, lower, upper, n_balls=200, rng=dim)
    calls = []

    def checker(a, b):  # first free segment only, in order (the hybrid checker's contract)
        calls.append(len(a))
        out = np.zeros(len(a), dtype=bool)
        for k in range(len(a)):
            if field(densify(np.stack([a[k], b[k]]), 1e-3)).min() > 0:
                out[k] = True
                break
        return out

    star = PBRMPlanner(field, lower, upper, rm, star=True, segment_checker=checker)
    short = PBRMPlanner(field, lower, upper, rm, star=True, segment_checker=checker, shortcut=True)
    n_shorter = 0
    for s, g in free_queries(field, lower, upper, 25, np.random.default_rng(dim)):
        a, b = star.plan(s, g), short.plan(s, g)
        assert a.success == b.success
        if not a.success:
            continue
        _assert_shortened(field, a, b, s, g)
        assert len(b.path) <= len(a.path)
        assert b.phases_ms["shortcut"] > 0 and a.phases_ms["shortcut"] == 0
        n_shorter += b.length < a.length - 1e-6
    assert n_shorter >= 5 and calls
    with pytest.raises(ValueError, match="segment_checker"):
        PBRMPlanner(field, lower, upper, rm, star=True, shortcut=True)


def _hybrid_roadmap(k, n):
    """A 25-ball roadmap of a 2-D world of six spheres with up to ``n`` hybrid vertices of
    ``k`` neighbours each: ``(roadmap, balls, hybrid vertices added, segment checker)``."""
    dim = 2
    field = sphere_world(dim, 6, seed=4)
    lower, upper = -np.ones(dim), np.ones(dim)

    def free(a, b):
        return np.array([field(densify(np.stack([x, y]), 1e-3)).min() > 0 for x, y in zip(a, b)])

    rng = np.random.default_rng(1)

    def sample_free(count):
        q = rng.uniform(lower, upper, (4 * count, dim))
        return q[field(q) > 0][:count]

    rm = build_roadmap(field, lower, upper, n_balls=25, rng=3)
    n0 = len(rm.radii)
    return rm, n0, add_hybrid_vertices(rm, sample_free, free, n=n, k=k), free


def test_hybrid_vertices_take_prm_star_neighbours_by_default():
    """``add_hybrid_vertices`` with ``k=None`` tries PRM*'s ``ceil(e (1 + 1/D) ln N)``
    nearest vertices per hybrid vertex: on the same samples it keeps every edge that 6
    neighbours found and more, so no roadmap distance grows; a bad ``hybrid_k`` setting is
    named."""
    from nscdf.plan.api import PlannerSettings
    from nscdf.plan.query import RoadmapGraph
    from nscdf.plan.roadmap import prm_star_neighbours

    assert [prm_star_neighbours(750, d) for d in (3, 4, 6)] == [24, 23, 21]
    assert prm_star_neighbours(1, 3) == 1

    def hybrid_roadmap(k):
        rm, n0, _, _ = _hybrid_roadmap(k, n=80)
        e = rm.edges.reshape(-1, 2)
        hyb = e[(e >= n0).any(axis=1)]
        pairs = {tuple(sorted((tuple(rm.centres[a]), tuple(rm.centres[b])))) for a, b in hyb}
        return rm, pairs

    few, few_pairs = hybrid_roadmap(6)
    auto, auto_pairs = hybrid_roadmap(None)
    assert few_pairs < auto_pairs  # a strict superset: same candidates, more neighbours each
    assert len(auto.radii) >= len(few.radii)
    # every pair of the smaller roadmap's vertices is no further apart in the larger one
    index = {tuple(c): i for i, c in enumerate(auto.centres)}
    ids = np.array([index[tuple(c)] for c in few.centres])
    d_few, d_auto = RoadmapGraph(few).dist, RoadmapGraph(auto).dist[np.ix_(ids, ids)]
    assert np.all(d_auto <= d_few + 1e-9)
    assert np.any(d_auto < d_few - 1e-6)
    with pytest.raises(ValueError, match="hybrid_k"):
        PlannerSettings(hybrid_k=-1)


def test_hybrid_vertices_with_more_neighbours_than_vertices_see_every_free_vertex():
    """A ``k`` at least the number of vertices (the default ``hybrid_k`` 200 on small
    roadmaps) joins each kept hybrid vertex to every vertex its free centre segment reaches,
    no more: the visibility graph of the hybrid vertices. The planner's default is 200."""
    from nscdf.plan.api import PlannerSettings

    assert PlannerSettings().hybrid_k == 200
    rm, n0, n_added, free = _hybrid_roadmap(10_000, n=40)
    assert n_added > 10
    m = len(rm.radii)
    e = rm.edges.reshape(-1, 2)
    hyb = {tuple(sorted(p)) for p in e[(e >= n0).any(axis=1)].tolist()}
    expect = set()
    for h in range(n0, m):
        others = np.array([j for j in range(m) if j != h])
        ok = free(np.repeat(rm.centres[h][None], len(others), axis=0), rm.centres[others])
        expect |= {tuple(sorted((h, int(j)))) for j in others[ok]}
    assert hyb == expect


def test_hybrid_shortcut_shortens_only_the_checked_pieces():
    """PBRM* with hybrid_shortcut on a roadmap with radius-0 hybrid vertices: same ends and
    success, never longer, free for the (exact) checker, strictly shorter on some queries,
    and only vertices between two checked segments leave the path: the ends and every
    vertex of a ball piece (the corridor program's) are kept in order. Without radius-0
    vertices it changes nothing."""
    dim = 2
    field = sphere_world(dim, 6, seed=4)
    lower, upper = -np.ones(dim), np.ones(dim)

    checker_all, checker, sample_free = _analytic_checkers(field, lower, upper, seed=1)
    rm = build_roadmap(field, lower, upper, n_balls=25, rng=3)
    plain = PBRMPlanner(field, lower, upper, rm, star=True, segment_checker=checker)
    plain_h = PBRMPlanner(field, lower, upper, rm, star=True, segment_checker=checker,
                          hybrid_shortcut=True)
    queries = free_queries(field, lower, upper, 30, np.random.default_rng(7))
    for s, g in queries[:10]:  # no radius-0 vertex yet: identical answers
        a, b = plain.plan(s, g), plain_h.plan(s, g)
        assert a.success == b.success
        if a.success and not (a.corridor_radii <= 0).any():
            np.testing.assert_array_equal(a.path, b.path)
    assert add_hybrid_vertices(rm, sample_free, checker_all, n=80, k=6) > 20
    assert (rm.radii == 0).sum() > 20
    star = PBRMPlanner(field, lower, upper, rm, star=True, segment_checker=checker)
    hyb = PBRMPlanner(field, lower, upper, rm, star=True, segment_checker=checker,
                      hybrid_shortcut=True)
    n_shorter = n_hybrid = 0
    for s, g in queries:
        a, b = star.plan(s, g), hyb.plan(s, g)
        assert a.success == b.success
        if not a.success:
            continue
        _assert_shortened(field, a, b, s, g)
        zero = a.corridor_centres[a.corridor_radii <= 0]
        on_zero = (a.path[:, None] == zero[None]).all(axis=2).any(axis=1)
        checked = on_zero[:-1] | on_zero[1:]  # segments with a radius-0 end
        between = np.concatenate([[False], checked[:-1] & checked[1:], [False]])
        kept = [tuple(p) for p in a.path[~between]]  # ends and points with a ball segment
        got = [tuple(p) for p in b.path]
        assert [p for p in got if p in set(kept)] == kept  # all of them, in order
        assert {p for p in got} <= {tuple(p) for p in a.path}  # the rest: dropped ones only
        n_hybrid += bool(on_zero.any())
        n_shorter += b.length < a.length - 1e-6
    assert n_hybrid >= 5 and n_shorter >= 3, (n_hybrid, n_shorter)
    with pytest.raises(ValueError, match="hybrid_shortcut needs a segment_checker"):
        PBRMPlanner(field, lower, upper, rm, star=True, hybrid_shortcut=True)


def test_corner_cut_pulls_a_path_taut_around_an_obstacle():
    """``corner_cut`` on a path around a disc: every pass keeps the ends, never lengthens
    the path and keeps it free; it converges to the taut path (tangent, arc, tangent),
    which it cannot beat; a large ``min_excess`` or 0 passes checks nothing; next to a
    short segment the cut takes that whole segment (the same step on both sides), so the
    corner does not stall."""
    from nscdf.plan.result import check_corner_cut, corner_cut, path_length

    field = SphereWorldField(np.array([[0.0, 0.0]]), np.array([0.4]))
    calls = []

    def free(a, b):
        calls.append(len(a))
        return np.array([field(densify(np.stack([x, y]), 1e-3)).min() > 0 for x, y in zip(a, b)])

    P = np.array([[-0.8, 0.0], [-0.8, 0.8], [0.8, 0.8], [0.8, 0.0]])
    taut = 2 * np.sqrt(0.8**2 - 0.4**2) + 0.4 * np.pi / 3
    prev = path_length(P)
    for passes in range(1, 17):
        out, n = corner_cut(P, free, passes, 0.9, 0.0)
        np.testing.assert_array_equal(out[[0, -1]], P[[0, -1]])
        assert field(densify(out, 1e-3)).min() > 0
        length = path_length(out)
        assert taut - 1e-9 < length <= prev + 1e-12
        prev = length
    assert prev < 1.01 * taut, prev / taut
    calls.clear()
    assert corner_cut(P, free, 16, 0.9, 0.0)[1] == len(calls) == n  # one segment per call
    calls.clear()
    for passes, excess in ((0, 0.0), (3, 10.0)):
        out, n = corner_cut(P, free, passes, 0.5, excess)
        np.testing.assert_array_equal(out, P)
        assert n == 0 and not calls
    # a corner with one short segment: that segment is cut whole (its far end is kept)
    Q = np.array([[-0.8, 0.0], [-0.8, 0.6], [-0.79, 0.6], [0.8, 0.6]])
    out, _ = corner_cut(Q, free, 1, 0.5, 0.0)
    assert path_length(out) < path_length(Q) - 0.1
    # full: a corner whose neighbours see each other is dropped in one check; one that
    # they do not see (around the disc) is cut as without full, and the passes converge
    R = np.array([[-0.8, 0.8], [0.0, 0.95], [0.8, 0.8]])
    calls.clear()
    out, n = corner_cut(R, free, 2, 0.5, 0.0, full=True)
    np.testing.assert_array_equal(out, R[[0, 2]])
    assert n == len(calls) == 1
    assert len(corner_cut(R, free, 1, 0.5, 0.0)[0]) == 4  # without full: a cut
    prev = path_length(P)
    for passes in (1, 2, 4, 16):
        out, _ = corner_cut(P, free, passes, 0.9, 0.0, full=True)
        np.testing.assert_array_equal(out[[0, -1]], P[[0, -1]])
        assert field(densify(out, 1e-3)).min() > 0
        assert taut - 1e-9 < path_length(out) <= prev + 1e-12
        prev = path_length(out)
    assert prev < 1.01 * taut, prev / taut
    for bad, what in (((-1, 0.5, 0.0), "corner_cuts"), ((1.5, 0.5, 0.0), "corner_cuts"),
                      ((1, 0.0, 0.0), "corner_fraction"), ((1, 1.0, 0.0), "corner_fraction"),
                      ((1, 0.5, -0.1), "corner_min_excess"),
                      ((1, 0.5, float("inf")), "corner_min_excess"),
                      ((1, "x", 0.0), "must be numbers"),
                      ((1, 0.5, 0.0, "yes"), "corner_full must be a boolean")):
        with pytest.raises(ValueError, match=what):
            check_corner_cut(*bad)


@pytest.mark.parametrize("full", [False, True])
def test_corner_cut_points_lie_on_the_proven_states(full):
    """With ``resolution``, every state of the cut path at that resolution (``densify``) is a
    state of an input segment or of a segment the checker proved: the pieces ``u -> a``,
    ``b -> w`` have a whole number of their segment's steps. Without it (the same path, cut
    points anywhere) some are new states, between the proven ones."""
    from nscdf.plan.result import corner_cut

    res = 0.02
    field = SphereWorldField(np.array([[0.0, 0.0]]), np.array([0.4]))
    proven = []

    def free(a, b):
        ok = np.array([field(densify(np.stack([x, y]), 1e-3)).min() > 0 for x, y in zip(a, b)])
        proven.extend(np.stack([x, y]) for x, y, o in zip(a, b, ok) if o)
        return ok

    P = np.array([[-0.83, 0.01], [-0.79, 0.77], [0.05, 0.93], [0.81, 0.83], [0.8, -0.03]])
    n_new = {}
    for snap in (res, None):
        proven.clear()
        out, _ = corner_cut(P, free, 3, 0.5, 0.0, full=full, resolution=snap)
        assert proven and (len(out) != len(P) or not np.array_equal(out, P))  # cuts made
        known = np.vstack([densify(P, res)] + [densify(s, res) for s in proven])
        mine = densify(out, res)
        gap = np.min(np.linalg.norm(mine[:, None, :] - known[None], axis=2), axis=1)
        n_new[snap] = int((gap > 1e-9).sum())
    assert n_new[res] == 0 and n_new[None] > 0, n_new


def test_pbrm_star_corner_cuts_are_checked_free_and_never_longer():
    """PBRM* with corner cuts on a roadmap with hybrid vertices: the same ends and success as
    without, never longer, free for the (exact) checker, strictly shorter on some queries,
    and the segments it checked are counted; PBRM is unchanged; without a checker corner
    cuts are refused."""
    dim = 2
    field = sphere_world(dim, 6, seed=4)
    lower, upper = -np.ones(dim), np.ones(dim)

    checker_all, checker, sample_free = _analytic_checkers(field, lower, upper, seed=1)
    rm = build_roadmap(field, lower, upper, n_balls=25, rng=3)
    assert add_hybrid_vertices(rm, sample_free, checker_all, n=80, k=6) > 20
    kw = {"star": True, "segment_checker": checker, "hybrid_shortcut": True}
    plain = PBRMPlanner(field, lower, upper, rm, **kw)
    cut = PBRMPlanner(field, lower, upper, rm, corner_cuts=2, **kw)
    pbrm = PBRMPlanner(field, lower, upper, rm, segment_checker=checker, corner_cuts=2)
    pbrm0 = PBRMPlanner(field, lower, upper, rm, segment_checker=checker)
    n_shorter = n_ok = 0
    for s, g in free_queries(field, lower, upper, 30, np.random.default_rng(7)):
        a, b = plain.plan(s, g), cut.plan(s, g)
        assert a.success == b.success
        if not a.success:
            continue
        n_ok += 1
        _assert_shortened(field, a, b, s, g)
        assert b.n_collision_checks >= a.n_collision_checks
        n_shorter += b.length < a.length - 1e-6
        np.testing.assert_array_equal(pbrm.plan(s, g).path, pbrm0.plan(s, g).path)
    assert n_ok >= 20 and n_shorter >= 5, (n_ok, n_shorter)
    with pytest.raises(ValueError, match="corner_cuts needs a segment_checker"):
        PBRMPlanner(field, lower, upper, rm, star=True, corner_cuts=1)
    with pytest.raises(ValueError, match="corner_fraction"):
        PBRMPlanner(field, lower, upper, rm, star=True, segment_checker=checker, corner_cuts=1,
                    corner_fraction=2.0)


_FRESH_PROCESS_SOLVE = """
import numba, numpy as np
import nscdf.plan._kernels as K
from nscdf.plan.corridor import CorridorSolver

def signatures():
    return {n: len(f.signatures) for n in dir(K)
            if isinstance(f := getattr(K, n), numba.core.registry.CPUDispatcher)}

dim = 3
cs = CorridorSolver()
cs.warm_up(dim)
before = signatures()
# a bent corridor of twelve balls: the closed forms off, so the reduced program keeps the
# corner lenses and fills the straight ones
e = np.eye(dim)
c = np.array([i * e[0] for i in range(5)] + [4 * e[0] + j * e[1] for j in range(1, 4)]
             + [4 * e[0] + 3 * e[1] + k * e[2] for k in range(1, 5)])
cs.straight = cs.pull = False
sol = cs.solve(c[0], c[-1], c, np.full(len(c), 0.6), -np.full(dim, 10.0), np.full(dim, 10.0))
assert sol.ok and sol.n_lenses < len(c) - 1, (sol.status, sol.n_lenses)
after = signatures()
print({k: (before.get(k, 0), v) for k, v in after.items() if v != before.get(k, 0)})
"""


def test_corridor_warm_up_covers_the_reduced_program():
    """In a fresh process, a corridor solved through the reduced program (kept and filled
    lenses) after ``warm_up`` needs no kernel compiled or loaded from numba's cache (each
    cost the first query that needed it 5-12 ms)."""
    import subprocess
    import sys

    out = subprocess.run([sys.executable, "-c", _FRESH_PROCESS_SOLVE], capture_output=True,
                         text=True, timeout=300, check=False)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.strip() == "{}", f"kernels compiled after warm_up: {out.stdout}"


def test_corridor_warm_up_builds_every_length_once():
    """warm_up leaves a solved Clarabel program for every corridor length and both forms
    (with and without limit rows); a second call does nothing."""
    cs = CorridorSolver()
    cs.warm_up(5, max_balls=6)
    want = {(n, 5, box) for n in range(2, 7) for box in (False, True)}
    assert want <= set(cs._cache)
    assert all(cs._cache[k].solver is not None for k in want)
    before = {k: id(v) for k, v in cs._cache.items()}
    cs.warm_up(5, max_balls=6)
    assert {k: id(v) for k, v in cs._cache.items()} == before


def _bench_rows(times: dict[str, list[float]], lengths: dict[str, list[float | None]],
                rejected: dict[str, int] | None = None) -> list[dict]:
    """Benchmark rows of one world: per label, query i took ``times[label][i]`` ms and
    returned a path of ``lengths[label][i]`` (None: no path)."""
    rows = []
    for lab, ts in times.items():
        for i, (t, ln) in enumerate(zip(ts, lengths[lab], strict=True)):
            rows.append({"world_id": 0, "query_id": i, "label": lab, "success": ln is not None,
                         "time_ms": t, "length": ln,
                         "fcl_collision_free": None if ln is None else i >= (rejected or {}).get(lab, 0),
                         "n_collision_checks": 0, "message": "", "phases_ms": {}})
    return rows


def test_bench_targets_and_paired_ratios_are_computed_from_the_run():
    """``nscdf bench plan``'s ratios against the baselines (same queries) and its targets:
    the values follow from the rows, a missing baseline leaves its target unmeasured, and a
    target on the wrong side of its threshold is reported missed."""
    from nscdf.bench.plan_bench import TARGETS, _summarise, format_table, paired_ratios, targets

    times = {"pbrm": [0.1, 0.2, 0.1, 0.4], "pbrm_star": [0.2, 0.2, 0.3, 0.1],
             "prm_fcl": [11.0, 9.0, 12.0, 10.0], "prm_fastest": [0.8, 0.9, 0.7, 1.2],
             "prm_star_fcl": [1000.0] * 4}
    lengths = {"pbrm": [3.0, 2.0, 4.0, None], "pbrm_star": [2.0, 1.0, 3.0, 2.0],
               "prm_fcl": [2.5, 1.5, None, 2.5], "prm_fastest": [2.5, 1.5, None, 2.5],
               "prm_star_fcl": [1.9, 1.0, 2.9, 2.1]}
    rows = _bench_rows(times, lengths)
    summary = _summarise(rows, {lab: [] for lab in times})
    ratios = paired_ratios(rows, n_boot=500, seed=3)
    r = ratios["pbrm_star_vs_prm_fcl"]
    assert r["time_ratio"] == pytest.approx(np.median(times["prm_fcl"]) / np.median(times["pbrm_star"]))
    assert r["time_ratio_ci95"][0] <= r["time_ratio"] <= r["time_ratio_ci95"][1]
    assert r["n_solved"] == 3 and r["length_ratio"] == pytest.approx((2 + 1 + 2) / (2.5 + 1.5 + 2.5))
    assert ratios == paired_ratios(rows, n_boot=500, seed=3)  # seeded
    assert set(ratios) == {f"{a}_vs_{b}" for a in ("pbrm", "pbrm_star")
                           for b in ("prm_fcl", "prm_fastest", "prm_star_fcl")}
    t = targets(summary, ratios)
    assert list(t) == [name for name, *_ in TARGETS]
    assert t["pbrm_median_ms"]["value"] == pytest.approx(0.15) and t["pbrm_median_ms"]["met"]
    assert t["pbrm_star_vs_prm_fcl"]["value"] == pytest.approx(52.5) and t["pbrm_star_vs_prm_fcl"]["met"]
    assert t["pbrm_star_vs_prm_fastest"]["value"] == pytest.approx(4.25)
    assert t["pbrm_star_vs_prm_fastest"]["met"] is False
    length = (2 + 1 + 3 + 2) / (1.9 + 1.0 + 2.9 + 2.1)
    assert t["pbrm_star_length_vs_prm_star_fcl"]["value"] == pytest.approx(length)
    assert t["pbrm_star_length_vs_prm_star_fcl"]["met"] is (length <= 1.02)
    assert t["pbrm_star_length_vs_prm_star_fastest"]["value"] is None  # no PRM* (fastest) here
    assert t["success_vs_prm"]["value"] == pytest.approx(0.75 - 0.75) and t["success_vs_prm"]["met"]
    assert t["exact_rejects"]["value"] == 0.0 and t["exact_rejects"]["met"]
    text = format_table({"config": {"system": "sc3", "n_worlds": 1, "n_queries": 4, "setting": "paper",
                                    "field": "x", "prm_star_time": 1.0, "n_balls": 1, "prm_vertices": 1},
                         "summary": summary, "ratios": ratios, "targets": t})
    assert "target pbrm_star_vs_prm_fastest: 4.25 >= 5: MISSED" in text

    # without PRM* and the fastest checker those targets are not measured; a rejected path
    # and a lower success rate are misses
    sub = {k: v for k, v in times.items() if k in ("pbrm", "pbrm_star", "prm_fcl")}
    lens = dict(lengths, pbrm_star=[2.0, None, None, 2.0])
    rows = _bench_rows(sub, lens, rejected={"pbrm": 1})
    t = targets(_summarise(rows, {lab: [] for lab in sub}), paired_ratios(rows, n_boot=50))
    for name in ("pbrm_star_vs_prm_fastest", "pbrm_star_length_vs_prm_star_fcl",
                 "pbrm_star_length_vs_prm_star_fastest"):
        assert t[name]["value"] is None and t[name]["met"] is None
    assert t["success_vs_prm"]["value"] == pytest.approx(0.5 - 0.75) and t["success_vs_prm"]["met"] is False
    assert t["exact_rejects"]["value"] == pytest.approx(1 / 3) and t["exact_rejects"]["met"] is False


def test_a_benchmark_roadmap_is_checked_against_its_world_and_field_margins(tmp_path) -> None:
    """``load_world_roadmap`` refuses a roadmap of another world or one built with the
    other field margins (the `roadmap` stage records them), naming the problem."""
    from nscdf.bench.plan_bench import load_world_roadmap
    from nscdf.systems import get
    from nscdf.world import Obstacle, World

    s = get("sc3")
    rng = np.random.default_rng(0)
    world, other = (World("sc3", [Obstacle(s.family, g)]) for g in s.sample_obstacles(2, rng))
    rm = Roadmap(s.sample_uniform(3, rng), np.full(3, 0.1), np.zeros((0, 2), np.int64),
                 np.zeros(0, np.int8), s.lower, s.upper, 0.2,
                 {"world": world.to_dict(), "field_margins": "each"})
    rm.save(tmp_path / "world_000.npz")
    for margins in ("each", None):
        got = load_world_roadmap(tmp_path, 0, world, margins)
        assert np.array_equal(got.centres, rm.centres) and got.stats["field_margins"] == "each"
    with pytest.raises(ValueError, match="field_margins='each', not 'max'"):
        load_world_roadmap(tmp_path, 0, world, "max")
    with pytest.raises(ValueError, match="another world"):
        load_world_roadmap(tmp_path, 0, other, "each")
    with pytest.raises(FileNotFoundError, match="roadmap` stage"):
        load_world_roadmap(tmp_path, 1, world, "each")
