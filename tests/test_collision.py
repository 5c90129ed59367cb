"""The batched checker agrees with the exact python-fcl checker, also at contact."""

from __future__ import annotations

import zlib

import numpy as np
import pytest

from nscdf import Obstacle, World, systems
from nscdf.collision import BatchedChecker, CompiledChecker, ExactChecker
from nscdf.collision.exact import CONTACT_TOLERANCE

ALL = systems.names()
N_RANDOM = 20_000


def _world(s, rng, n=3):
    k = 1 if s.family == "offset" else n
    return World(s.id, [Obstacle(s.family, g) for g in s.sample_obstacles(k, rng)])


def _bisect_to_contact(s, fast, world, rng, n_pairs=1000, tol=1e-10):
    """Free/colliding configuration pairs closer than ``tol`` (planned units) to a contact,
    found by bisection along random segments between a free and a colliding configuration."""
    q = s.sample_uniform(20 * n_pairs, rng)
    hit = fast.in_collision(q, world)
    free, coll = q[~hit], q[hit]
    m = min(n_pairs, len(free), len(coll))
    a, b = free[:m].copy(), coll[:m].copy()
    while np.max(np.linalg.norm(a - b, axis=1)) > tol:
        mid = 0.5 * (a + b)
        h = fast.in_collision(mid, world)
        b[h], a[~h] = mid[h], mid[~h]
    return np.concatenate([a, b])


@pytest.mark.parametrize("cls", [BatchedChecker, CompiledChecker])
@pytest.mark.parametrize("sid", ALL)
def test_batched_equals_exact_on_random_and_near_contact_configurations(sid, cls):
    rng = np.random.default_rng(zlib.crc32(sid.encode()))
    s = systems.get(sid)
    exact, fast, num = ExactChecker(s), cls(s), BatchedChecker(s)
    world = _world(s, rng)
    q = s.sample_uniform(N_RANDOM, rng)
    ve, vb = exact.in_collision(q, world), fast.in_collision(q, world)
    assert 0.02 < ve.mean() < 0.98, "the world must produce both verdicts"
    np.testing.assert_array_equal(vb, ve)
    # per obstacle and self-collision separately, too
    G = world.geometry(s.family)
    np.testing.assert_array_equal(fast.collide_obstacles(q[:5000], G), exact.collide_obstacles(q[:5000], G))
    np.testing.assert_array_equal(fast.collide_self(q), exact.collide_self(q))
    # near contact: both sides of 1000 contacts found by bisection to 1e-10
    # near contact: both sides of 1000 contacts found by bisection to 1e-10. FCL decides
    # cylinder-box and cylinder-cylinder pairs by GJK, which may call a penetration shallower
    # than CONTACT_TOLERANCE free; every disagreement must lie within that band of contact,
    # and pairs FCL decides in closed form (boxes and spheres: wd, arm6) must agree exactly.
    qc = _bisect_to_contact(s, fast, world, rng)
    assert len(qc) >= 400
    vb, ve = fast.in_collision(qc, world), exact.in_collision(qc, world)
    sep = np.minimum(num.self_separation(qc), num.obstacle_separation(qc, G, cull=False).min(axis=1))
    half = len(qc) // 2
    kinematic = s.feasible(qc[:half]) != s.feasible(qc[half:])  # wd: the A5-limit boundary
    assert np.abs(sep[np.r_[~kinematic, ~kinematic]]).max() < 1e-8, "bisection must end at contact"
    mismatch = vb != ve
    assert np.all(np.abs(sep[mismatch]) <= CONTACT_TOLERANCE)
    assert np.all(vb[mismatch]), "only FCL's GJK may miss a shallow penetration"
    if not any(p.kind == "cylinder" for p in s.model.primitives):
        assert not mismatch.any()
    # a little deeper than the tolerance, the verdicts agree again
    a, b = qc[: len(qc) // 2], qc[len(qc) // 2 :]
    step = (b - a) / np.linalg.norm(b - a, axis=1, keepdims=True)
    deeper = np.clip(b + 1e-3 * step, s.lower, s.upper)
    np.testing.assert_array_equal(fast.in_collision(deeper, world), exact.in_collision(deeper, world))


@pytest.mark.parametrize("sid", ["sc3", "wd", "mr"])
def test_culling_does_not_change_verdicts_or_contacts(sid, rng):
    s = systems.get(sid)
    fast = BatchedChecker(s)
    G = s.sample_obstacles(8, rng)
    q = s.sample_uniform(3000, rng)
    full = fast.obstacle_separation(q, G, cull=False)
    culled = fast.obstacle_separation(q, G, cull=True)
    np.testing.assert_array_equal(culled <= 0, full <= 0)
    hit = culled <= 0
    assert hit.any() and (~hit).any()
    np.testing.assert_allclose(culled[hit], full[hit], atol=1e-12)
    assert np.all(culled >= full - 1e-12)


@pytest.mark.parametrize("sid", ["sc3", "sc4", "wd"])
def test_separation_against_fcl_distance(sid, rng):
    """Sphere obstacles: the batched separation is FCL's distance. Box obstacles (SAT): a
    lower bound of it, positive exactly when FCL's is."""
    s = systems.get(sid)
    exact, fast = ExactChecker(s), BatchedChecker(s)
    G = s.sample_obstacles(4, rng)
    q = s.sample_uniform(300, rng)
    dist = exact.obstacle_distance(q, G)
    sep = fast.obstacle_separation(q, G, cull=False)
    apart = dist > 0
    assert apart.any() and (~apart).any()
    np.testing.assert_array_equal(sep > 0, apart)
    if s.family == "sphere":
        np.testing.assert_allclose(sep[apart], dist[apart], atol=2e-6)
    else:
        assert np.all(sep[apart] <= dist[apart] + 1e-9)


def test_collision_against_hand_computed_cases():
    s = systems.get("sc3")
    exact, fast = ExactChecker(s), BatchedChecker(s)
    # q = 0: arm along +x; link2 plate spans z 0.395..0.465 and x 0.155..0.495 (end radius 0.045)
    touching = World("sc3", [Obstacle("sphere", [0.35, 0.0, 0.5, 0.04])])  # 0.5-0.04 = 0.46 < 0.465
    apart = World("sc3", [Obstacle("sphere", [0.35, 0.0, 0.52, 0.05])])  # 0.47 > 0.465, quill x 0.45
    q0 = np.zeros((1, 3))
    for chk in (exact, fast):
        assert chk.in_collision(q0, touching)[0]
        assert not chk.in_collision(q0, apart)[0]
    # wd: A5 out of its limits counts as self-collision
    wd = systems.get("wd")
    q_bad = np.array([[0.0, np.radians(-30), np.radians(-90)]])  # A5 = 90 + 120 = 210 deg
    assert ExactChecker(wd).collide_self(q_bad)[0] and BatchedChecker(wd).collide_self(q_bad)[0]


def test_checkers_reject_bad_input():
    s = systems.get("sc3")
    fast, exact, comp = BatchedChecker(s), ExactChecker(s), CompiledChecker(s)
    w = World("sc3", [])
    for chk in (fast, exact, comp):
        with pytest.raises(ValueError, match="outside its limits"):
            chk.in_collision([[0.0, 0.0, 5.0]], w)
        with pytest.raises(ValueError, match="non-finite"):
            chk.in_collision([[0.0, np.nan, 0.0]], w)
    for chk in (fast, comp):
        with pytest.raises(ValueError, match=r"shape \(N, 4\)"):
            chk.collide_obstacles(np.zeros((2, 3)), np.zeros((3, 3)))
        with pytest.raises(ValueError, match="non-finite"):
            chk.collide_obstacles(np.zeros((2, 3)), [[0.3, 0.0, 0.2, np.nan]])
    with pytest.raises(ValueError, match="not 'sc3'"):
        comp.in_collision(np.zeros((1, 3)), World("sc4", []))


@pytest.mark.slow
@pytest.mark.parametrize("sid", ALL)
def test_agreement_on_many_configurations_and_cluttered_worlds(sid):
    """Slow tier: 200,000 configurations against 5-obstacle worlds (mr: one offset)."""
    rng = np.random.default_rng(zlib.crc32(f"slow-{sid}".encode()))
    s = systems.get(sid)
    world = _world(s, rng, n=5)
    q = s.sample_uniform(200_000, rng)
    want = ExactChecker(s).in_collision(q, world)
    np.testing.assert_array_equal(BatchedChecker(s).in_collision(q, world), want)
    np.testing.assert_array_equal(CompiledChecker(s).in_collision(q, world), want)


@pytest.mark.parametrize("sid", ALL)
def test_compiled_equals_batched_exactly(sid):
    """The compiled kernel evaluates the numpy checker's formulas: identical verdicts on
    random configurations against many obstacles (mr: many offsets), on cluttered worlds,
    and on both sides of contacts found by bisection with the numpy checker."""
    rng = np.random.default_rng(zlib.crc32(f"compiled-{sid}".encode()))
    s = systems.get(sid)
    num, comp = BatchedChecker(s), CompiledChecker(s)
    q = s.sample_uniform(N_RANDOM, rng)
    G = s.sample_obstacles(64, rng)
    vo = num.collide_obstacles(q[:5000], G)
    assert 0.005 < vo.mean() < 0.5
    np.testing.assert_array_equal(comp.collide_obstacles(q[:5000], G), vo)
    np.testing.assert_array_equal(comp.collide_self(q), num.collide_self(q))
    world = _world(s, rng, n=8)
    np.testing.assert_array_equal(comp.in_collision(q, world), num.in_collision(q, world))
    qc = _bisect_to_contact(s, num, world, rng, n_pairs=500)
    np.testing.assert_array_equal(comp.in_collision(qc, world), num.in_collision(qc, world))
    # small batches and the (D,) shape take the same kernel
    np.testing.assert_array_equal(
        np.concatenate([comp.in_collision(c, world) for c in np.array_split(qc[:700], 100)]),
        num.in_collision(qc[:700], world),
    )
    assert comp.in_collision(qc[0], world).shape == (1,)
    # an obstacle over the robot's fixed base collides at every configuration
    if s.family != "offset":
        m = s.model
        i = next(i for i, p in enumerate(m.primitives) if p.link in num._fixed)
        poses = m.primitive_poses(m.link_transforms(s.to_urdf(q[:1])))
        g = np.zeros(s.geom_dim)
        g[:3] = poses[0, i, :3, 3]  # the centre of a primitive of a link that never moves
        g[3:] = 0.02
        np.testing.assert_array_equal(comp.collide_obstacles(q[:50], g), np.ones((50, 1), bool))
        assert comp.in_collision(q[:50], World(s.id, [Obstacle(s.family, g)])).all()


def _assert_kernel_fk_equals_urdf(s, q):
    """The compiled kernel's link frames at ``q`` equal the URDF model's (to 1e-12)."""
    from nscdf.collision.compiled import _fk

    M = CompiledChecker(s)._model
    jpar, jchild, jtype, jR, jT, jax, jq, root, lc = M[:9]
    Aq, cq = M[22:24]
    Rs, ts = s.model.link_frames(s.to_urdf(q, 0.0))
    L = len(lc)
    for b in range(len(q)):
        LR, Lt = np.zeros((L, 3, 3)), np.zeros((L, 3))
        LR[root] = np.eye(3)
        _fk(Aq @ q[b] + cq, jpar, jchild, jtype, jR, jT, jax, jq, LR, Lt)
        np.testing.assert_allclose(LR, np.stack([R[b] for R in Rs]), rtol=0, atol=1e-12)
        np.testing.assert_allclose(Lt, np.stack([t[b] for t in ts]), rtol=0, atol=1e-12)


@pytest.mark.parametrize("sid", ALL)
def test_compiled_forward_kinematics_equals_the_urdf_model(sid, rng):
    """The kernel's link frames (joints the system holds constant folded into fixed
    origins) equal the URDF model's."""
    s = systems.get(sid)
    _assert_kernel_fk_equals_urdf(s, s.sample_uniform(200, rng))


def test_compiled_forward_kinematics_for_negative_and_general_axes(rng):
    """The kernel's unit-axis shortcut (x, y or z, either sign) and its general Rodrigues
    path give the URDF model's link frames: arm6 with one axis negated and one tilted."""
    import dataclasses

    def edit_axes(model):
        names = [j.name for j in model.movable_joints]
        tilt = np.array([1.0, 1.0, 0.0]) / np.sqrt(2.0)
        new = {names[1]: np.array([0.0, -1.0, 0.0]), names[3]: tilt}
        joints = [dataclasses.replace(j, axis=new[j.name]) if j.name in new else j for j in model.joints]
        return dataclasses.replace(model, joints=joints)

    s = _variant("arm6", edit_axes)
    kinds = set(CompiledChecker(s)._model[2].tolist())  # joint types
    assert kinds & {1, 4} and kinds & {7, 10, 13, 16, 19, 22}  # both paths are used
    _assert_kernel_fk_equals_urdf(s, s.sample_uniform(100, rng))


def _variant(system_id, edit):
    """A copy of a system whose robot model is edited by ``edit(model) -> model``."""
    import copy
    import dataclasses

    s = copy.deepcopy(systems.get(system_id))
    model = edit(s.model)
    try:
        s.model = model
    except dataclasses.FrozenInstanceError:
        object.__setattr__(s, "model", model)
    return s


def test_unsupported_geometry_is_an_error_not_a_wrong_verdict():
    # the closed-form tests assume vertical cylinders (SCARA columns and links); a tilted one
    # must stop both fast checkers instead of giving verdicts python-fcl would not
    import dataclasses

    from nscdf.collision.primitives import check_vertical

    def tilt_first_cylinder(model):
        i = next(k for k, p in enumerate(model.primitives) if p.kind == "cylinder")
        rx = np.eye(4)
        rx[1:3, 1:3] = [[0.0, -1.0], [1.0, 0.0]]  # local z -> world y
        prims = list(model.primitives)
        prims[i] = dataclasses.replace(prims[i], origin=prims[i].origin @ rx)
        return dataclasses.replace(model, primitives=prims)

    s = _variant("sc3", tilt_first_cylinder)
    rng = np.random.default_rng(5)
    world = _world(s, rng)
    q = s.sample_uniform(64, rng)
    with pytest.raises(NotImplementedError, match="batched checker supports cylinders"):
        BatchedChecker(s).in_collision(q, world)
    with pytest.raises(NotImplementedError, match="compiled checker supports cylinder"):
        CompiledChecker(s).in_collision(q, world)
    # the unmodified system passes the same guard
    ok = systems.get("sc3")
    assert BatchedChecker(ok).in_collision(q, world).shape == (64,)
    check_vertical(np.eye(3)[None], "upright")  # no error
    tilted = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
    with pytest.raises(NotImplementedError, match="tilted"):
        check_vertical(tilted[None], "tilted")


def test_compiled_checker_rejects_unknown_joint_types():
    import dataclasses

    def planar_joint(model):
        first = model.movable_joints[0].name
        joints = [dataclasses.replace(j, type="planar") if j.name == first else j
                  for j in model.joints]
        return dataclasses.replace(model, joints=joints)

    s = _variant("sc3", planar_joint)
    with pytest.raises(NotImplementedError, match="joint type 'planar' is not supported"):
        CompiledChecker(s)


def test_interval_masks_give_every_overlapping_box(rng):
    """The broad phase for many obstacles, on their boxes (``compiled._interval_masks``):
    the boxes outside ``left | right`` of a query interval's bins include every box it overlaps
    (also for queries partly or wholly outside the grid, and across two mask words), and,
    for queries inside the grid, not many more: none further than two bins away on any axis."""
    from nscdf.collision.compiled import _MASK_BINS, _bin, _interval_masks

    N = 100
    centre = rng.uniform(-0.6, 0.6, (N, 3))
    centre[7] = [5.0, -3.0, 2.0]  # an outlier stretches the grid
    half = rng.uniform(0.01, 0.1, (N, 3))
    lo, hi = centre - half, centre + half
    left, right, g0, inv = _interval_masks(lo, hi, _MASK_BINS, 1e-9)
    assert left.shape == right.shape == (3, _MASK_BINS, 2)
    width = 1.0 / inv

    def members(word_row):
        return np.array([(int(word_row[n // 64]) >> (n % 64)) & 1 for n in range(N)], dtype=bool)

    inside = 0
    for _ in range(300):
        qc = rng.uniform(-1.0, 1.5, 3) * rng.choice([1.0, 4.0])
        qh = rng.uniform(0.0, 0.3, 3)
        q0, q1 = qc - qh, qc + qh
        cand = np.ones(N, dtype=bool)
        for a in range(3):
            k0, k1 = _bin(q0[a], g0[a], inv[a], _MASK_BINS), _bin(q1[a], g0[a], inv[a], _MASK_BINS)
            cand &= ~members(left[a, k0]) & ~members(right[a, k1])
        overlap = np.all((lo <= q1) & (hi >= q0), axis=1)
        assert not (overlap & ~cand).any(), "a box the query overlaps is missing"
        if np.all(q0 >= g0) and np.all(q1 <= g0 + _MASK_BINS * width):  # inside the grid
            inside += 1
            near = np.all((lo <= q1 + 2 * width) & (hi >= q0 - 2 * width), axis=1)
            assert not (cand & ~near).any(), "a candidate far from the query"
    assert inside > 50


@pytest.mark.parametrize("sid", ["sc3", "sc4", "wd", "arm6"])
def test_compiled_many_obstacles_broad_phase_keeps_every_verdict(sid):
    """Kernel calls with many obstacles take the interval-mask broad phase (at least
    ``_MASK_MIN_N`` obstacles and ``_MASK_MIN_CHECKS`` configuration x obstacle pairs),
    smaller ones the pass over every obstacle: both give python-fcl's verdicts on random
    configurations, per obstacle against 100 obstacles (two mask words) and per
    configuration in a world of 16, and each other's on both sides of contacts found by
    bisection (python-fcl's there too where it decides every pair in closed form: boxes and
    spheres, wd and arm6)."""
    from nscdf.collision import compiled

    rng = np.random.default_rng(zlib.crc32(f"masks-{sid}".encode()))
    s = systems.get(sid)
    comp, exact = CompiledChecker(s, n_threads=1), ExactChecker(s)
    G = s.sample_obstacles(100, rng)
    world = World(s.id, [Obstacle(s.family, g) for g in G[:16]])  # 100 would leave nothing free
    q = s.sample_uniform(2000, rng)
    small = 40  # configurations per call below the threshold
    assert 16 >= compiled._MASK_MIN_N and small * len(G) < compiled._MASK_MIN_CHECKS <= 300 * 16

    def per_call(f, x):
        return np.concatenate([f(c) for c in np.array_split(x, -(-len(x) // small))])

    want = exact.collide_obstacles(q, G)
    assert 0.005 < want.mean() < 0.2
    np.testing.assert_array_equal(comp.collide_obstacles(q, G), want)
    np.testing.assert_array_equal(per_call(lambda c: comp.collide_obstacles(c, G), q), want)
    np.testing.assert_array_equal(comp.in_collision(q, world), exact.in_collision(q, world))
    qc = _bisect_to_contact(s, comp, world, rng, n_pairs=300)
    got = comp.in_collision(qc, world)
    assert 0.3 < got.mean() < 0.7
    np.testing.assert_array_equal(per_call(lambda c: comp.in_collision(c, world), qc), got)
    np.testing.assert_array_equal(per_call(lambda c: comp.collide_obstacles(c, G), qc), comp.collide_obstacles(qc, G))
    if not any(p.kind == "cylinder" for p in s.model.primitives):
        np.testing.assert_array_equal(got, exact.in_collision(qc, world))
        np.testing.assert_array_equal(comp.collide_obstacles(qc, G), exact.collide_obstacles(qc, G))


def test_compiled_sincos_is_within_an_ulp_of_libm(rng):
    """The kernel's forward kinematics takes cos and sin from ``compiled._sincos``: within
    one ulp of libm's on joint-range angles, at the quadrant boundaries and signed zeros,
    and libm itself beyond its reduction's range."""
    import math

    from numba import njit

    from nscdf.collision.compiled import _sincos

    @njit
    def both(x, out):
        for i in range(x.shape[0]):
            out[i, 0], out[i, 1] = _sincos(x[i])

    x = np.concatenate([rng.uniform(-4 * np.pi, 4 * np.pi, 200_000), np.arange(-16, 17) * (np.pi / 4),
                        np.nextafter(np.pi / 4, [0.0, 1.0]), [0.0, -0.0, 1e-300, 3e4, -9.9e4, 1e5, -2e7, 1e300]])
    got = np.zeros((len(x), 2))
    both(x, got)
    want = np.array([(math.cos(v), math.sin(v)) for v in x])
    ulps = np.abs(got - want) / np.spacing(np.abs(want))
    assert ulps.max() <= 1.0, f"{ulps.max()} ulps at x = {x[np.argmax(ulps.max(axis=1))]}"
    assert ulps[-3:].max() == 0.0  # |x| >= 1e5: libm's values
    assert np.abs(got[:, 0] ** 2 + got[:, 1] ** 2 - 1.0).max() < 4e-16
