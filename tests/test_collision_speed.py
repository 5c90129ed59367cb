"""Correctness of the speed-ups of the exact checker and of the fastest (compiled) one.

No timing assertions: the optimised :class:`ExactChecker` (batched FK, quaternions, bounding
sphere broad phase, cached obstacles, scalar path for small batches) and
:class:`FastestChecker` must give the batched checker's verdicts on random configurations
(away from contact, where ``tests/test_collision.py`` shows both agree exactly), for every
batch size and with its caches of worlds and fixed-link verdicts.
"""

from __future__ import annotations

import itertools
import zlib

import fcl
import numpy as np
import pytest

from nscdf import Obstacle, World, systems
from nscdf.collision import BatchedChecker, CompiledChecker, ExactChecker, FastestChecker
from nscdf.collision import exact as exact_mod
from nscdf.collision.exact import rotation_to_quaternion
from nscdf.collision.hybrid import measure_batch_sizes

ALL = systems.names()
N_RANDOM = 5000


def _seed(*parts) -> int:
    return zlib.crc32("/".join(str(p) for p in parts).encode())


def _world(s, rng, n=3):
    k = 1 if s.family == "offset" else n
    return World(s.id, [Obstacle(s.family, g) for g in s.sample_obstacles(k, rng)])


def _quat_to_matrix(q: np.ndarray) -> np.ndarray:
    w, x, y, z = np.moveaxis(q, -1, 0)
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        -2,
    )


def _axis_angle(axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    axis = axis / np.linalg.norm(axis, axis=-1, keepdims=True)
    K = np.zeros(axis.shape[:-1] + (3, 3))
    K[..., 0, 1], K[..., 0, 2], K[..., 1, 2] = -axis[..., 2], axis[..., 1], -axis[..., 0]
    K = K - np.swapaxes(K, -1, -2)
    a = angle[..., None, None]
    return np.eye(3) + np.sin(a) * K + (1 - np.cos(a)) * (K @ K)


def _test_rotations(rng) -> np.ndarray:
    """Random rotations plus the hard cases: identity, exactly and nearly 180 degrees about
    the coordinate axes and random axes, and near-180 about axes close to x, y, z."""
    n = 2000
    q = rng.normal(size=(n, 4))
    R = [_quat_to_matrix(q / np.linalg.norm(q, axis=1, keepdims=True))]
    eye = np.eye(3)
    R.append(eye[None])
    for e in eye:
        for ang in (np.pi, np.pi - 1e-9, np.pi - 1e-4, -np.pi + 1e-7):
            R.append(_axis_angle(e[None], np.array([ang])))
    axes = rng.normal(size=(500, 3))
    R.append(_axis_angle(axes, np.pi - rng.uniform(0, 1e-6, 500)))
    R.append(_axis_angle(axes, np.full(500, np.pi)))
    for e in eye:  # axes near a coordinate axis: that component dominates the diagonal
        ax = e + 1e-3 * rng.normal(size=(100, 3))
        R.append(_axis_angle(ax, np.pi - rng.uniform(0, 1e-3, 100)))
    return np.concatenate(R)


def test_quaternion_round_trips_all_shepperd_branches():
    rng = np.random.default_rng(_seed("quaternion"))
    R = _test_rotations(rng)
    q = rotation_to_quaternion(R)
    np.testing.assert_allclose(np.linalg.norm(q, axis=-1), 1.0, atol=1e-14)
    np.testing.assert_allclose(_quat_to_matrix(q), R, atol=1e-12)
    # every branch was exercised: trace, R00, R11, R22 largest
    diag = np.stack([np.trace(R, axis1=-2, axis2=-1), R[:, 0, 0], R[:, 1, 1], R[:, 2, 2]], -1)
    assert set(np.argmax(diag, axis=-1).tolist()) == {0, 1, 2, 3}
    # the scalar version (small batches) gives the same quaternions
    qs = np.array([exact_mod._quat(tuple(r.ravel())) for r in R])
    np.testing.assert_allclose(qs, q, atol=1e-14)
    # FCL's order is (w, x, y, z): FCL rebuilds the same matrix
    obj = fcl.CollisionObject(fcl.Sphere(0.1))
    for i in rng.choice(len(R), 200, replace=False):
        obj.setQuatRotation(q[i])
        np.testing.assert_allclose(obj.getRotation(), R[i], atol=1e-12)
    # batch axes are kept
    assert rotation_to_quaternion(R[:12].reshape(3, 4, 3, 3)).shape == (3, 4, 4)


@pytest.mark.parametrize("sid", ALL)
def test_scalar_poses_equal_batched_poses(sid):
    s = systems.get(sid)
    chk = ExactChecker(s)
    rng = np.random.default_rng(_seed(sid, "poses"))
    q = s.sample_uniform(50, rng)
    offset = 0.7 if s.family == "offset" else 0.0
    fr = chk._frames(q, offset)
    for b, u in enumerate(s.to_urdf(q, offset).tolist()):
        PR, PT = chk._scalar_poses(u)
        np.testing.assert_allclose(np.array(PT), fr.t[b], atol=1e-12)
        qs = np.array([exact_mod._quat(r) for r in PR])
        np.testing.assert_allclose(_quat_to_matrix(qs), _quat_to_matrix(fr.quat[b]), atol=1e-12)
    # and both equal the model's own forward kinematics
    P = s.model.primitive_poses(s.model.link_transforms(s.to_urdf(q, offset)))
    np.testing.assert_allclose(fr.t, P[..., :3, 3], atol=1e-12)
    np.testing.assert_allclose(_quat_to_matrix(fr.quat), P[..., :3, :3], atol=1e-12)


@pytest.mark.parametrize("sid", ALL)
def test_optimised_exact_equals_batched_on_random_configurations(sid):
    rng = np.random.default_rng(_seed(sid, "random"))
    s = systems.get(sid)
    exact, fast = ExactChecker(s), BatchedChecker(s)
    world = _world(s, rng)
    q = s.sample_uniform(N_RANDOM, rng)
    vb = fast.in_collision(q, world)
    assert 0.02 < vb.mean() < 0.98, "the world must produce both verdicts"
    np.testing.assert_array_equal(exact.in_collision(q, world), vb)
    # small batches take the scalar (plain float) path
    small = np.concatenate([exact.in_collision(c, world) for c in np.array_split(q, N_RANDOM // 7)])
    np.testing.assert_array_equal(small, vb)
    ones = np.array([exact.in_collision(x, world)[0] for x in q[:500]])
    np.testing.assert_array_equal(ones, vb[:500])
    # self-collision and per obstacle, big and small batches
    np.testing.assert_array_equal(exact.collide_self(q), fast.collide_self(q))
    np.testing.assert_array_equal(
        np.concatenate([exact.collide_self(c) for c in np.array_split(q[:1000], 1000 // 7)]),
        fast.collide_self(q[:1000]),
    )
    G = world.geometry(s.family)
    np.testing.assert_array_equal(exact.collide_obstacles(q, G), fast.collide_obstacles(q, G))
    G8 = s.sample_obstacles(8, rng)  # several obstacles at once (mr: several offsets)
    np.testing.assert_array_equal(
        exact.collide_obstacles(q[:1000], G8), fast.collide_obstacles(q[:1000], G8)
    )
    # an empty world: self-collision only
    if s.family != "offset":
        empty = World(sid, [])
        np.testing.assert_array_equal(
            exact.in_collision(q[:1000], empty), fast.collide_self(q[:1000])
        )
        np.testing.assert_array_equal(exact.in_collision(q[:3], empty), fast.collide_self(q[:3]))


@pytest.mark.parametrize("sid", ALL)
def test_fastest_checker_equals_batched_for_all_batch_sizes(sid):
    """FastestChecker (the compiled kernel) at batch sizes 1, 7 and beyond its thread chunk."""
    rng = np.random.default_rng(_seed(sid, "fastest"))
    s = systems.get(sid)
    fast, fastest = BatchedChecker(s), FastestChecker(s, n_threads=2)
    assert isinstance(fastest, CompiledChecker)
    world = _world(s, rng)
    q = s.sample_uniform(N_RANDOM, rng)  # > one thread chunk: split over the pool
    vb = fast.in_collision(q, world)
    np.testing.assert_array_equal(fastest.in_collision(q, world), vb)
    np.testing.assert_array_equal(
        np.array([fastest.in_collision(x, world)[0] for x in q[:300]]), vb[:300]
    )
    np.testing.assert_array_equal(fastest.in_collision(q[0], world), vb[:1])  # shape (D,)
    chunks = np.array_split(q[:2100], 300)
    assert {len(c) for c in chunks} == {7}
    np.testing.assert_array_equal(
        np.concatenate([fastest.in_collision(c, world) for c in chunks]), vb[:2100]
    )
    G = world.geometry(s.family)
    np.testing.assert_array_equal(fastest.collide_self(q[:7]), fast.collide_self(q[:7]))
    np.testing.assert_array_equal(fastest.collide_obstacles(q[:7], G), fast.collide_obstacles(q[:7], G))
    np.testing.assert_array_equal(fastest.collide_self(q), fast.collide_self(q))
    np.testing.assert_array_equal(fastest.collide_obstacles(q, G), fast.collide_obstacles(q, G))
    one = CompiledChecker(s, n_threads=1)  # the same answers without the thread pool
    np.testing.assert_array_equal(one.in_collision(q, world), vb)


def test_measure_batch_sizes_reports_every_checker_and_size():
    s = systems.get("sc3")
    world = _world(s, np.random.default_rng(3))
    table = measure_batch_sizes(s, world, sizes=(1, 8), seconds=0.005)
    assert sorted(table) == [1, 8]
    for row in table.values():
        assert set(row) == {"exact", "batched", "compiled"}
        assert all(np.isfinite(v) and v > 0 for v in row.values())


@pytest.mark.parametrize("sid", ["sc3", "mr", "wd"])
def test_obstacle_cache_does_not_leak_across_worlds(sid):
    rng = np.random.default_rng(_seed(sid, "cache"))
    s = systems.get(sid)
    q = s.sample_uniform(2000, rng)
    fast = BatchedChecker(s)
    worlds = [_world(s, rng) for _ in range(2)]
    want = [fast.in_collision(q, w) for w in worlds]
    assert (want[0] != want[1]).any(), "the two worlds must give different verdicts"
    Ga, Gb = s.sample_obstacles(3, rng), s.sample_obstacles(3, rng)
    # one checker, both worlds interleaved, big and small batches (the compiled checker
    # caches validated worlds and, per obstacle set, the verdicts of the fixed links)
    for chk in (ExactChecker(s), CompiledChecker(s)):
        for _ in range(2):
            for w, v in zip(worlds, want):
                np.testing.assert_array_equal(chk.in_collision(q, w), v)
                np.testing.assert_array_equal(
                    np.array([chk.in_collision(x, w)[0] for x in q[:200]]), v[:200]
                )
        # obstacles passed directly: each G gets its own objects
        for G in (Ga, Gb, Ga):
            np.testing.assert_array_equal(chk.collide_obstacles(q, G), fast.collide_obstacles(q, G))
        # a world equal to a cached one (same obstacles, new object) gives the same verdicts
        again = World(sid, [Obstacle(o.family, o.g) for o in worlds[0].obstacles])
        np.testing.assert_array_equal(chk.in_collision(q, again), want[0])


def test_optimised_exact_still_validates_input():
    s = systems.get("sc3")
    chk = ExactChecker(s)
    w = World("sc3", [])
    for q in ([[0.0, 0.0, 5.0]], [[0.0, 0.0, 5.0]] * 40):
        with pytest.raises(ValueError, match="outside its limits"):
            chk.in_collision(q, w)
    with pytest.raises(ValueError, match="non-finite"):
        chk.collide_self([[0.0, np.nan, 0.0]])
    with pytest.raises(ValueError, match="not 'sc3'"):
        chk.in_collision([[0.0, 0.0, 0.0]], World("sc4", []))


@pytest.mark.parametrize("sid", ["sc3", "mr", "wd"])
def test_compiled_segments_equal_densified_exact_checks(sid):
    """``CompiledChecker.segments_valid``: a segment is free exactly when every state of
    ``densify`` is free for python-fcl; ``first_only`` reports only the first free one."""
    from nscdf.plan.ompl_adapters import densify

    rng = np.random.default_rng(_seed(sid, "segments"))
    s = systems.get(sid)
    world = _world(s, rng, n=5)
    chk, exact = CompiledChecker(s), ExactChecker(s)
    a = s.sample_uniform(150, rng)
    b = a + 0.15 * (s.sample_uniform(150, rng) - a)
    want = np.array([not exact.in_collision(densify(np.stack([x, y]), 0.02), world).any()
                     for x, y in zip(a, b)])
    assert want.any() and (~want).any()
    np.testing.assert_array_equal(chk.segments_valid(a, b, world, 0.02), want)
    first = chk.segments_valid(a, b, world, 0.02, first_only=True)
    assert np.flatnonzero(first).tolist() == [int(np.flatnonzero(want)[0])]
    # the per-segment fallback (systems the kernel cannot map) gives the same answers
    slow = CompiledChecker(s)
    slow._seg_feasibility = None
    np.testing.assert_array_equal(slow.segments_valid(a[:40], b[:40], world, 0.02), want[:40])
    # a zero-length segment is its one state
    one = chk.segments_valid(a[:20], a[:20], world, 0.02)
    np.testing.assert_array_equal(one, ~exact.in_collision(a[:20], world))
    with pytest.raises(ValueError, match="resolution"):
        chk.segments_valid(a, b, world, 0.0)
    with pytest.raises(ValueError, match="same shape"):
        chk.segments_valid(a, b[:3], world, 0.02)
    # bound to the world: the same answers, and the same errors for bad input
    valid = chk.segments_validator(world, 0.02)
    np.testing.assert_array_equal(valid(a, b), want)
    np.testing.assert_array_equal(valid(a, b, first_only=True), first)
    np.testing.assert_array_equal(valid(a[:20].tolist(), a[:20].tolist()), one)
    # arrays the compiled entry point does not take as they are: the checked path, the same
    ro = b.copy()
    ro.flags.writeable = False
    np.testing.assert_array_equal(valid(np.asfortranarray(a), ro), want)
    np.testing.assert_array_equal(valid(a[::2], b[::2]), want[::2])
    with pytest.raises(ValueError, match=f"expects shape \\(B, {s.dof}\\)"):
        valid(a[:, :-1].copy(), b[:, :-1].copy())
    bad = a[:3].copy()
    bad[1, 0] = s.upper[0] + 0.1
    with pytest.raises(ValueError, match="outside its limits"):
        valid(a[:3], bad)
    bad[1, 0] = np.nan
    with pytest.raises(ValueError, match="non-finite"):
        valid(bad, a[:3])
    with pytest.raises(ValueError, match="same shape"):
        valid(a, b[:3])
    with pytest.raises(ValueError, match="resolution"):
        chk.segments_validator(world, -1.0)


def _volume_points(chk, rng, per_link: int = 24) -> list[np.ndarray]:
    """Points (link frame) on each link's bounding sphere, capsule and box, the volumes the
    compiled checker's culls and certified motion use (empty for a link without primitives)."""
    M = chk._model
    lc, lrad, lps, lpe, ce0, ced, crad, lbc, lbh = (M[8], M[9], M[10], M[11], M[24], M[25],
                                                    M[26], M[28], M[29])
    out = []
    for k in range(len(lc)):
        if lpe[k] == lps[k]:
            out.append(np.zeros((0, 3)))
            continue
        u = rng.normal(size=(per_link, 3))
        u /= np.linalg.norm(u, axis=1, keepdims=True)
        s = rng.uniform(size=(per_link, 1))
        corners = np.array(list(itertools.product((-1.0, 1.0), repeat=3))) * lbh[k] + lbc[k]
        out.append(np.vstack([lc[k] + lrad[k] * u, ce0[k] + s * ced[k] + crad[k] * u, corners]))
    return out


@pytest.mark.parametrize("sid", ["sc3", "sc4", "mr", "wd", "arm6"])
def test_motion_bounds_hold_for_random_joint_changes(sid):
    """The compiled checker's certified segment motion rests on these bounds: a change of
    the joint values moves every point of a link's bounding volumes by at most
    ``links[k] @ |dv|`` and changes the distance between points of a self pair's two links
    by at most ``pairs[p] @ |dv|`` (large and small changes, anywhere in the limits), and
    neither bound is loose by orders of magnitude."""
    rng = np.random.default_rng(_seed(sid, "motion"))
    s = systems.get(sid)
    chk = CompiledChecker(s, n_threads=1)
    M = chk._model
    sa, sb, mpair, mlink = M[20], M[21], M[31], M[32]
    pts = _volume_points(chk, rng)
    q0 = s.sample_uniform(300, rng)
    q1 = np.clip(q0 + rng.choice([0.01, 0.3, 3.0], size=(300, 1)) * rng.normal(size=q0.shape),
                 s.lower, s.upper)
    w = _world(s, rng) if s.family == "offset" else None  # mr: robot b's base where it stays
    T0, T1 = s.fk(q0, w), s.fk(q1, w)
    dv = np.abs(s.to_urdf(q1) - s.to_urdf(q0))
    world = [lambda T, k=k: np.einsum("bij,pj->bpi", T[:, k, :3, :3], pts[k]) + T[:, k, None, :3, 3]
             for k in range(len(pts))]
    tight = []
    for k in range(len(pts)):
        if len(pts[k]) == 0:
            continue
        move = np.linalg.norm(world[k](T1) - world[k](T0), axis=2).max(axis=1)
        bound = dv @ mlink[k]
        assert np.all(move <= bound + 1e-12), (k, float((move - bound).max()))
        tight.append(move.max() / bound.max() if bound.max() > 0 else 1.0)
    assert max(tight) > 0.1  # the bounds follow the robot's real reach
    for p, (a, b) in enumerate(zip(sa, sb)):
        d0 = np.linalg.norm(world[a](T0)[:, :, None] - world[b](T0)[:, None], axis=3)
        d1 = np.linalg.norm(world[a](T1)[:, :, None] - world[b](T1)[:, None], axis=3)
        change = np.abs(d1 - d0).max(axis=(1, 2))
        assert np.all(change <= dv @ mpair[p] + 1e-12), (p, float((change - dv @ mpair[p]).max()))


@pytest.mark.parametrize("sid", ["sc3", "sc4", "mr", "wd", "arm6"])
def test_certified_segment_motion_keeps_every_verdict(sid):
    """``segments_valid`` skips the states and pairs that an earlier state of the same
    segment proves apart; its verdicts are still exactly those of checking every state
    (``in_collision`` of the densified segment), for short and long segments in worlds with
    one and with five obstacles, and for segments along the contact boundary (ends pulled to
    the last free state of a colliding segment)."""
    from nscdf.plan.ompl_adapters import densify

    rng = np.random.default_rng(_seed(sid, "certified"))
    s = systems.get(sid)
    chk = CompiledChecker(s, n_threads=1)
    for n in (1, 5):
        world = _world(s, rng, n=n)
        a = s.sample_uniform(240, rng)
        step = rng.choice([0.05, 0.3, 1.0], size=(240, 1))
        b = np.clip(a + step * (s.sample_uniform(240, rng) - a), s.lower, s.upper)
        states = [densify(np.stack([x, y]), 0.02) for x, y in zip(a, b)]
        hits = [chk.in_collision(q, world) for q in states]
        # grazing segments: a colliding segment cut at its last free state before the hit
        for k in np.flatnonzero([h.any() for h in hits])[:60]:
            i = int(np.argmax(hits[k]))
            if i >= 2:
                b[k] = states[k][i - 1]
        want = np.array([not chk.in_collision(densify(np.stack([x, y]), 0.02), world).any()
                         for x, y in zip(a, b)])
        assert want.sum() > 40 and (~want).sum() > 10
        np.testing.assert_array_equal(chk.segments_valid(a, b, world, 0.02), want)


@pytest.mark.parametrize("sid", ["sc4", "wd", "arm6"])
def test_certified_self_motion_keeps_every_verdict_at_the_self_contact(sid):
    """Certified motion of the self pairs at their contact: without obstacles, segments that
    end at their last free state before a self-collision (and the colliding segments
    themselves) get the verdicts of checking every state. (With the self pairs' primitive
    separations overstated by 0.02, tried in a session, this failed for sc4 and wd, and
    the test above with obstacles for sc4 only.)"""
    from nscdf.plan.ompl_adapters import densify

    rng = np.random.default_rng(_seed(sid, "certified-self"))
    s = systems.get(sid)
    chk = CompiledChecker(s, n_threads=1)
    world = World(s.id, [])
    a = s.sample_uniform(1500, rng)
    b = np.clip(a + rng.choice([0.1, 0.5, 1.0], size=(1500, 1)) * (s.sample_uniform(1500, rng) - a),
                s.lower, s.upper)
    free = ~chk.in_collision(a, world)
    a, b = a[free], b[free]
    grazing = []
    for x, y in zip(a, b):
        states = densify(np.stack([x, y]), 0.02)
        hit = chk.in_collision(states, world)
        if hit.any() and int(np.argmax(hit)) >= 2:
            grazing.append((x, states[int(np.argmax(hit)) - 1]))
    assert len(grazing) >= 15
    a2 = np.vstack([a, [g[0] for g in grazing]])
    b2 = np.vstack([b, [g[1] for g in grazing]])
    want = np.array([not chk.in_collision(densify(np.stack([x, y]), 0.02), world).any()
                     for x, y in zip(a2, b2)])
    assert want[len(a):].all() and (~want).sum() >= 15
    np.testing.assert_array_equal(chk.segments_valid(a2, b2, world, 0.02), want)


@pytest.mark.parametrize("sid", ["sc3", "mr", "wd"])
def test_compiled_shortcut_equals_the_greedy_loop(sid):
    """``CompiledChecker.shortcut`` (one kernel call) keeps exactly the vertices of the
    greedy loop over ``segments_valid(first_only=True)`` (``nscdf.plan.result.greedy_shortcut``)
    and counts the same segments; every kept segment that skips a vertex is free for
    python-fcl; the per-segment fallback agrees; bad input is refused."""
    from nscdf.plan.ompl_adapters import densify
    from nscdf.plan.result import greedy_shortcut

    rng = np.random.default_rng(_seed(sid, "shortcut"))
    s = systems.get(sid)
    world = _world(s, rng, n=5)
    chk, exact = CompiledChecker(s), ExactChecker(s)
    bound = chk.shortcut_validator(world, 0.02)
    n_skips = 0
    for trial in range(12):
        n = int(rng.integers(1, 14))
        q0 = s.sample_free(1, world, rng)[0]
        steps = 0.25 * (s.sample_uniform(n, rng) - s.sample_uniform(n, rng))
        path = np.clip(q0 + np.cumsum(steps, axis=0), s.lower, s.upper)
        keep, checked = chk.shortcut(path, world, 0.02)
        k1, c1 = bound(path)  # the form bound to the world: the same answer
        np.testing.assert_array_equal(k1, keep)
        assert c1 == checked
        want, want_checked = greedy_shortcut(
            path, lambda a, b: chk.segments_valid(a, b, world, 0.02, first_only=True))
        np.testing.assert_array_equal(keep, want)
        assert checked == want_checked
        assert keep[0] == 0 and keep[-1] == n - 1 and np.all(np.diff(keep) > 0)
        for i, j in itertools.pairwise(keep):
            if j > i + 1:
                n_skips += 1
                seg = densify(np.stack([path[i], path[j]]), 0.02)
                assert not exact.in_collision(seg, world).any()
        slow = CompiledChecker(s)
        slow._seg_feasibility = None
        k2, c2 = slow.shortcut(path, world, 0.02)
        np.testing.assert_array_equal(k2, keep)
        assert c2 == checked
    assert n_skips > 0
    with pytest.raises(ValueError, match="resolution"):
        chk.shortcut(path, world, float("nan"))
    with pytest.raises(ValueError, match="path"):
        chk.shortcut(np.full((3, s.dof), np.nan), world, 0.02)
    with pytest.raises(ValueError, match="path"):  # the bound form names it the same way
        bound(np.full((3, s.dof), np.nan))
    with pytest.raises(ValueError, match="outside its limits"):
        bound(np.vstack([path[:1], s.upper + 1.0, path[-1:]]))
    with pytest.raises(ValueError, match="resolution"):
        chk.shortcut_validator(world, 0.0)


@pytest.mark.parametrize("sid", ["sc3", "mr", "wd"])
def test_compiled_corner_cut_equals_the_loop(sid):
    """``nscdf.plan.corner`` (one kernel call over the compiled checker's segment kernel)
    returns exactly the path of ``nscdf.plan.result.corner_cut`` over ``segments_valid`` and
    counts the same segments; the result keeps the ends, is never longer, and every segment
    it adds is free for python-fcl; the per-segment fallback agrees; bad input is refused."""
    from nscdf.plan.corner import compiled_corner_cut, corner_cut_validator
    from nscdf.plan.ompl_adapters import densify
    from nscdf.plan.result import corner_cut, path_length

    rng = np.random.default_rng(_seed(sid, "corner"))
    s = systems.get(sid)
    world = _world(s, rng, n=5)
    chk, exact = CompiledChecker(s), ExactChecker(s)
    bound = corner_cut_validator(chk, world, 0.02)
    n_cut = n_drop = 0
    for trial in range(10):
        # a free path: greedy shortcuts of a random walk's free prefix
        q = s.sample_free(1, world, rng)[0]
        path = [q]
        while len(path) < 8:
            nxt = np.clip(path[-1] + 0.3 * (s.sample_uniform(1, rng)[0] - path[-1]), s.lower,
                          s.upper)
            if chk.segments_valid(path[-1][None], nxt[None], world, 0.02)[0]:
                path.append(nxt)
        path = np.array(path)
        for passes, frac, excess, full in ((3, 0.5, 0.03, False), (1, 0.25, 0.0, False),
                                           (0, 0.5, 0.0, False), (2, 0.5, 0.05, True)):
            got, checked = compiled_corner_cut(chk, path, world, 0.02, passes, frac, excess, full)
            g1, c1 = bound(path, passes, frac, excess, full)
            np.testing.assert_array_equal(g1, got)
            assert c1 == checked
            want, want_checked = corner_cut(
                path, lambda a, b: chk.segments_valid(a, b, world, 0.02, first_only=True),
                passes, frac, excess, full, resolution=0.02)
            np.testing.assert_array_equal(got, want)
            assert checked == want_checked
            np.testing.assert_array_equal(got[[0, -1]], path[[0, -1]])
            assert path_length(got) <= path_length(path) + 1e-12
            if passes == 0:
                np.testing.assert_array_equal(got, path)
            assert not exact.in_collision(densify(got, 0.02), world).any()
            n_cut += len(got) > len(path)
            n_drop += full and len(got) < len(path)
        slow = CompiledChecker(s)
        slow._seg_feasibility = None
        for full in (False, True):
            g2, c2 = compiled_corner_cut(slow, path, world, 0.02, 3, 0.5, 0.03, full)
            g3, c3 = compiled_corner_cut(chk, path, world, 0.02, 3, 0.5, 0.03, full)
            np.testing.assert_array_equal(g2, g3)
            assert c2 == c3
    assert n_cut > 0 and n_drop > 0, (n_cut, n_drop)
    with pytest.raises(ValueError, match="corner_fraction"):
        compiled_corner_cut(chk, path, world, 0.02, 1, 1.0, 0.0)
    with pytest.raises(ValueError, match="corner_cuts"):
        compiled_corner_cut(chk, path, world, 0.02, -1, 0.5, 0.0)
    with pytest.raises(ValueError, match="corner_min_excess"):
        compiled_corner_cut(chk, path, world, 0.02, 1, 0.5, float("nan"))
    bad = path.copy()
    bad[1, 0] = np.nan
    with pytest.raises(ValueError, match="path"):
        bound(bad, 1, 0.5, 0.0)
    with pytest.raises(ValueError, match="outside its limits"):
        bound(np.vstack([path[:1], s.upper + 1.0, path[-1:]]), 1, 0.5, 0.0)

