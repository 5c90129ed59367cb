"""OMPL PRM / PRM* adapters on small numpy C-space worlds."""

from __future__ import annotations

import numpy as np
import pytest

from nscdf.plan.ompl_adapters import (
    DEFAULT_RESOLUTION,
    PRMBaseline,
    PRMStarBaseline,
    densify,
)
from nscdf.plan.result import PlanResult, path_length

pytestmark = pytest.mark.timeout(60)

LO2, HI2 = -np.ones(2), np.ones(2)
DISCS_C = np.array([[0.0, 0.0], [0.5, 0.5], [-0.5, -0.45]])
DISCS_R = np.array([0.35, 0.2, 0.2])
START2, GOAL2 = np.array([-0.8, 0.0]), np.array([0.8, 0.0])  # straight line hits disc 0


def discs_valid(q: np.ndarray) -> np.ndarray:
    d = np.linalg.norm(q[:, None, :] - DISCS_C[None], axis=2)
    return np.all(d > DISCS_R, axis=1)


def wall_valid(q: np.ndarray) -> np.ndarray:
    """A wall across the whole box at |x| < 0.1: no path from x < 0 to x > 0."""
    return np.abs(q[:, 0]) > 0.1


SPHERES_C = np.array([[0.0, 0.0, 0.0], [0.6, -0.5, 0.3]])
SPHERES_R = np.array([0.45, 0.25])


def spheres_valid(q: np.ndarray) -> np.ndarray:
    d = np.linalg.norm(q[:, None, :] - SPHERES_C[None], axis=2)
    return np.all(d > SPHERES_R, axis=1)


@pytest.fixture(scope="module")
def prm2():
    p = PRMBaseline(LO2, HI2, discs_valid)
    p.build(n_vertices=500, seed=11)
    return p


def _assert_valid_path(planner, res: PlanResult, start, goal, is_valid):
    assert res.success, res.message
    assert res.message == ""
    np.testing.assert_allclose(res.path[0], start)
    np.testing.assert_allclose(res.path[-1], goal)
    assert res.length == pytest.approx(path_length(res.path))
    dense = planner.densify(res.path)
    assert np.all(np.linalg.norm(np.diff(dense, axis=0), axis=1) <= planner.resolution + 1e-12)
    assert is_valid(dense).all()
    assert res.n_collision_checks > 0
    assert res.time_ms > 0


def test_straight_line_is_blocked():
    line = densify(np.vstack([START2, GOAL2]), DEFAULT_RESOLUTION)
    assert not discs_valid(line).all()
    assert discs_valid(np.vstack([START2, GOAL2])).all()


def test_prm_solves_blocked_query_over_fixed_roadmap(prm2):
    assert prm2.n_vertices == 500
    assert prm2.edges.shape[1] == 2 and len(prm2.edges) > 500
    assert discs_valid(prm2.vertices).all()
    res = prm2.plan(START2, GOAL2)
    assert res.planner == "prm"
    assert {"validate", "connect", "search"} <= set(res.phases_ms)
    _assert_valid_path(prm2, res, START2, GOAL2, discs_valid)
    # the straight line was blocked, so the path must detour
    assert res.length > np.linalg.norm(GOAL2 - START2) + 1e-6


def test_prm_roadmap_does_not_grow(prm2):
    vertices, edges = prm2.vertices.copy(), prm2.edges.copy()
    rng = np.random.default_rng(0)
    for _ in range(15):
        while True:
            s, g = rng.uniform(-1, 1, (2, 2))
            if discs_valid(np.vstack([s, g])).all():
                break
        res = prm2.plan(s, g)
        if res.success:
            assert discs_valid(prm2.densify(res.path)).all()
    assert prm2.ompl_milestone_count == 500
    np.testing.assert_array_equal(prm2.vertices, vertices)
    np.testing.assert_array_equal(prm2.edges, edges)


def test_prm_ompl_solve_grows_only_internal_roadmap():
    p = PRMBaseline(LO2, HI2, discs_valid)
    p.build(n_vertices=100, seed=5)
    vertices = p.vertices.copy()
    res = p.plan_ompl_solve(START2, GOAL2, seconds=1.0)
    _assert_valid_path(p, res, START2, GOAL2, discs_valid)
    assert res.planner == "prm_ompl"
    assert p.ompl_milestone_count >= 102  # start and goal at least were added
    np.testing.assert_array_equal(p.vertices, vertices)


def test_prm_no_path_is_a_failed_result_not_an_exception():
    p = PRMBaseline(LO2, HI2, wall_valid)
    p.build(n_vertices=200, seed=3)
    res = p.plan(np.array([-0.8, 0.0]), np.array([0.8, 0.3]))
    assert not res.success
    assert res.message
    assert res.path.shape == (0, 2)
    assert res.length == float("inf")
    assert res.planner == "prm"
    assert res.n_collision_checks > 0


def test_prm_unconnectable_start_reports_message():
    # start in a pocket enclosed by a ring: no roadmap vertex is reachable
    def ring_valid(q):
        r = np.linalg.norm(q - np.array([0.5, 0.5]), axis=1)
        return (r < 0.05) | (r > 0.15)

    p = PRMBaseline(LO2, HI2, ring_valid)
    p.build(n_vertices=200, seed=4)
    res = p.plan(np.array([0.5, 0.5]), np.array([-0.8, -0.8]))
    assert not res.success and "start" in res.message


def test_prm_3d_spheres():
    lo, hi = -np.ones(3), np.ones(3)
    p = PRMBaseline(lo, hi, spheres_valid, resolution=0.05)
    p.build(n_vertices=500, seed=2)
    s, g = np.array([-0.7, 0.0, 0.0]), np.array([0.7, 0.0, 0.0])
    assert not spheres_valid(densify(np.vstack([s, g]), 0.05)).all()
    res = p.plan(s, g)
    _assert_valid_path(p, res, s, g, spheres_valid)


def test_prm_star_solves_blocked_query():
    ps = PRMStarBaseline(LO2, HI2, discs_valid, seed=9)
    res = ps.plan(START2, GOAL2, time_limit=0.2)
    assert res.planner == "prm_star"
    _assert_valid_path(ps, res, START2, GOAL2, discs_valid)
    assert res.length > np.linalg.norm(GOAL2 - START2)
    assert 150 <= res.time_ms < 2000
    assert ps.last_milestone_count > 2


def test_prm_star_3d_and_no_path():
    lo, hi = -np.ones(3), np.ones(3)
    ps = PRMStarBaseline(lo, hi, spheres_valid, resolution=0.05, seed=1)
    s, g = np.array([-0.7, 0.0, 0.0]), np.array([0.7, 0.0, 0.0])
    _assert_valid_path(ps, ps.plan(s, g, time_limit=0.2), s, g, spheres_valid)

    pw = PRMStarBaseline(LO2, HI2, wall_valid, seed=1)
    res = pw.plan(np.array([-0.8, 0.0]), np.array([0.8, 0.0]), time_limit=0.1)
    assert not res.success and res.message and res.path.shape == (0, 2)


@pytest.mark.parametrize("cls", [PRMBaseline, PRMStarBaseline])
def test_bad_inputs_raise_value_error(cls, prm2):
    planner = prm2 if cls is PRMBaseline else cls(LO2, HI2, discs_valid)
    plan = planner.plan
    with pytest.raises(ValueError, match="shape"):
        plan(np.zeros(3), GOAL2)
    with pytest.raises(ValueError, match="finite"):
        plan(np.array([np.nan, 0.0]), GOAL2)
    with pytest.raises(ValueError, match="goal is outside the joint limits at joints \\[1\\]"):
        plan(START2, np.array([0.8, 1.5]))
    with pytest.raises(ValueError, match="start in collision"):
        plan(np.zeros(2), GOAL2)
    with pytest.raises(ValueError, match="goal in collision"):
        plan(START2, np.array([0.5, 0.5]))


def test_query_ends_are_checked_in_one_call_of_the_segment_form():
    """With a segment form, a query's start and goal are checked as two one-state segments
    in one call (the batch checker is not called; a bound compiled checker answers that in
    microseconds); a colliding end is still named, for PRM and PRM*."""
    states, motions = [], []

    def valid(q):
        states.append(q.copy())
        return discs_valid(q)

    def seg(a, b):
        motions.append((a.copy(), b.copy()))
        return discs_segments_valid(a, b)

    prm = PRMBaseline(LO2, HI2, valid, segment_valid=seg)
    prm.build(n_vertices=120, seed=5)
    star = PRMStarBaseline(LO2, HI2, valid, seed=2, segment_valid=seg)
    for plan, own_states in ((prm.plan, False), (lambda a, b: star.plan(a, b, time_limit=0.05), True)):
        states.clear()
        motions.clear()
        r = plan(START2, GOAL2)
        assert r.success
        assert bool(states) == own_states  # OMPL's PRM* samples and checks states itself
        a, b = motions[0]
        np.testing.assert_array_equal(a, [START2, GOAL2])
        np.testing.assert_array_equal(b, a)
        states.clear()
        with pytest.raises(ValueError, match="start in collision"):
            plan(np.zeros(2), GOAL2)
        with pytest.raises(ValueError, match="goal in collision"):
            plan(START2, np.array([0.5, 0.5]))
        assert not states


def test_bad_construction_raises_value_error():
    with pytest.raises(ValueError, match="upper must exceed lower"):
        PRMBaseline(np.array([0.0, 1.0]), np.array([1.0, 1.0]), discs_valid)
    with pytest.raises(ValueError, match="shape"):
        PRMStarBaseline(np.zeros(2), np.ones(3), discs_valid)
    with pytest.raises(ValueError, match="resolution"):
        PRMBaseline(LO2, HI2, discs_valid, resolution=0.0)
    with pytest.raises(ValueError, match="time_limit"):
        PRMStarBaseline(LO2, HI2, discs_valid).plan(START2, GOAL2, time_limit=0)
    with pytest.raises(RuntimeError, match="build"):
        PRMBaseline(LO2, HI2, discs_valid).plan(START2, GOAL2)


def discs_segments_valid(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Segment form of ``discs_valid``: states t = i / m, i = 0..m (the start too)."""
    out = np.empty(len(a), dtype=bool)
    for k in range(len(a)):
        m = max(1, int(np.ceil(np.linalg.norm(b[k] - a[k]) / DEFAULT_RESOLUTION)))
        t = np.arange(m + 1)[:, None] / m
        out[k] = discs_valid(a[k] + t * (b[k] - a[k])).all()
    return out


def test_segment_form_gives_the_batch_forms_roadmap_and_answers():
    """A ``segment_valid`` function replaces the per-state batch for every motion (build
    and query links): the same roadmap, paths and counted states when it decides motions
    as the batch does; a non-callable one is refused."""
    calls = []

    def seg(a, b):
        calls.append(len(a))
        return discs_segments_valid(a, b)

    plain, fused = PRMBaseline(LO2, HI2, discs_valid), PRMBaseline(LO2, HI2, discs_valid, segment_valid=seg)
    plain.build(n_vertices=120, seed=5)
    fused.build(n_vertices=120, seed=5)
    np.testing.assert_array_equal(plain.vertices, fused.vertices)
    assert len(calls) > 100  # the build's motions went through it
    calls.clear()
    r0, r1 = plain.plan(START2, GOAL2), fused.plan(START2, GOAL2)
    assert r1.success and r0.success
    np.testing.assert_array_equal(r0.path, r1.path)
    assert calls and max(calls) > 1  # the query's links: one call for all candidates
    assert r1.n_collision_checks == r0.n_collision_checks
    _assert_valid_path(fused, r1, START2, GOAL2, discs_valid)
    star = PRMStarBaseline(LO2, HI2, discs_valid, seed=2, segment_valid=seg)
    _assert_valid_path(star, star.plan(START2, GOAL2, time_limit=0.2), START2, GOAL2, discs_valid)
    with pytest.raises(ValueError, match="segment_valid must be callable"):
        PRMBaseline(LO2, HI2, discs_valid, segment_valid=3)


def test_checkers_are_called_once_before_any_budget():
    """Both checkers are called once at construction, at the box centre and uncounted, so
    that a compiled checker's first-call compilation (about a minute on a fresh install)
    falls outside the roadmap build's time limit and PRM*'s query budget."""
    seen = []

    def valid(q):
        seen.append(("state", q.copy()))
        return discs_valid(q)

    def seg(a, b):
        seen.append(("motion", a.copy(), b.copy()))
        return discs_segments_valid(a, b)

    for cls in (PRMBaseline, PRMStarBaseline):
        seen.clear()
        p = cls(LO2, HI2, valid, segment_valid=seg)
        assert [s[0] for s in seen] == ["state", "motion"]
        np.testing.assert_array_equal(seen[0][1], [[0.0, 0.0]])
        np.testing.assert_array_equal(seen[1][1], [[0.0, 0.0]])
        np.testing.assert_array_equal(seen[1][2], [[0.0, 0.0]])
        assert p.n_collision_checks == 0


def test_build_is_reproducible_with_seed():
    a = PRMBaseline(LO2, HI2, discs_valid)
    a.build(n_vertices=50, seed=123)
    b = PRMBaseline(LO2, HI2, discs_valid)
    b.build(n_vertices=50, seed=123)
    np.testing.assert_array_equal(a.vertices, b.vertices)


def test_densify_resolution_and_endpoints():
    path = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 0.05]])
    d = densify(path, 0.1)
    np.testing.assert_allclose(d[0], path[0])
    np.testing.assert_allclose(d[-1], path[-1])
    assert len(d) == 10 + 1 + 1
    assert np.all(np.linalg.norm(np.diff(d, axis=0), axis=1) <= 0.1 + 1e-12)
    for w in path:  # every waypoint is among the densified states
        assert np.min(np.linalg.norm(d - w, axis=1)) < 1e-12


def _dijkstra_reference(p: PRMBaseline, start, goal):
    """The query's shortest path by Dijkstra on the roadmap plus the query's links (the
    search before the all-pairs table): ``(length, path)`` or ``(inf, None)``."""
    from scipy.sparse import csr_matrix
    from scipy.sparse.csgraph import dijkstra

    s_to, s_len = p._connect(start)
    g_to, g_len = p._connect(goal, extra=start)
    n = len(p.vertices)
    s, g = n, n + 1
    gt = [s if j < 0 else j for j in g_to]
    rows = np.concatenate([p._rows, [s] * len(s_to), s_to, [g] * len(g_to), gt]).astype(int)
    cols = np.concatenate([p._cols, s_to, [s] * len(s_to), gt, [g] * len(g_to)]).astype(int)
    w = np.concatenate([p._weights, np.maximum(np.array(s_len + s_len + g_len + g_len, float), 1e-12)])
    dist, pred = dijkstra(csr_matrix((w, (rows, cols)), shape=(n + 2, n + 2)), indices=s,
                          return_predecessors=True)
    if not np.isfinite(dist[g]):
        return np.inf, None
    nodes = [g]
    while nodes[-1] != s:
        nodes.append(int(pred[nodes[-1]]))
    verts = [start if v == s else goal if v == g else p.vertices[v] for v in nodes[::-1]]
    return float(dist[g]), np.array(verts)


@pytest.mark.parametrize("table", [True, False])
def test_prm_search_over_the_all_pairs_table_equals_dijkstra(prm2, table, monkeypatch):
    """The fixed-roadmap query's search (min over link pairs of the offline all-pairs
    table, or for a roadmap too large for the table one Dijkstra per start link) returns
    Dijkstra's shortest path on the roadmap plus the query's links."""
    if not table:
        import nscdf.plan.ompl_adapters as oa

        monkeypatch.setattr(oa, "APSP_MAX_VERTICES", 10)
        prm2 = PRMBaseline(LO2, HI2, discs_valid)
        prm2.build(n_vertices=500, seed=11)
        assert prm2._apsp is None
    rng = np.random.default_rng(5)
    q = rng.uniform(LO2, HI2, (400, 2))
    q = q[discs_valid(q)]
    n_solved = 0
    for a, b in zip(q[0::2][:60], q[1::2][:60], strict=False):
        res = prm2.plan(a, b)
        length, path = _dijkstra_reference(prm2, a, b)
        assert res.success == np.isfinite(length)
        if res.success:
            n_solved += 1
            assert res.length == pytest.approx(path_length(path), abs=1e-9)
            np.testing.assert_allclose(res.path, path, atol=1e-12)
    assert n_solved >= 40
