"""Bounding capsules of the compiled checker's cull contain their links and are tight."""

from __future__ import annotations

import numpy as np
import pytest

from nscdf import systems
from nscdf.collision.bounds import capsule_distance, link_capsule
from nscdf.collision.compiled import _segment_gap2


def _points_in(p, rng, n=4000):
    """Points inside and on the surface of primitive ``p`` (link frame)."""
    if p.kind == "box":
        h = np.asarray(p.size) / 2
        local = rng.uniform(-h, h, (n, 3))
        face = rng.integers(0, 3, n // 2)  # half of them pushed onto a face
        local[np.arange(n // 2), face] = np.sign(local[np.arange(n // 2), face]) * h[face]
        local[:8] = np.array(np.meshgrid(*[(-x, x) for x in h])).reshape(3, -1).T
    elif p.kind == "cylinder":
        r, hl = p.size[0], p.size[1] / 2
        a = rng.uniform(0, 2 * np.pi, n)
        rho = r * np.sqrt(rng.uniform(0, 1, n))
        rho[: n // 2] = r  # the mantle and the rims
        z = rng.uniform(-hl, hl, n)
        z[: n // 4] = rng.choice([-hl, hl], n // 4)
        local = np.stack([rho * np.cos(a), rho * np.sin(a), z], axis=1)
    else:
        u = rng.normal(size=(n, 3))
        local = p.size[0] * u / np.linalg.norm(u, axis=1, keepdims=True)
    return local @ p.origin[:3, :3].T + p.origin[:3, 3]


@pytest.mark.parametrize("sid", systems.names())
def test_capsules_contain_every_primitive_and_beat_the_bounding_sphere(sid, rng):
    m = systems.get(sid).model
    for link in m.links:
        prims = [p for p in m.primitives if p.link == link]
        if not prims:
            continue
        e0, e1, r = link_capsule(prims)
        pts = np.concatenate([_points_in(p, rng) for p in prims])
        assert capsule_distance(pts, e0, e1).max() <= r, link
        # the sphere about the primitives' bounding-box centre (the cull's other bound)
        c = np.array([p.origin[:3, 3] for p in prims])
        centre = (c.min(0) + c.max(0)) / 2
        sphere = max(np.linalg.norm(p.origin[:3, 3] - centre) + p.bounding_radius for p in prims)
        assert r <= sphere * (1 + 1e-8), link  # (the fit keeps a 1e-9 relative slack)
    if sid == "sc3":  # the quill: a 0.42 m cylinder of radius 0.012 m (bounding sphere 0.21 m)
        e0, e1, r = link_capsule([p for p in m.primitives if p.link == "quill"])
        assert r < 0.013 and np.linalg.norm(e1 - e0) > 0.4


def test_link_capsule_needs_primitives():
    with pytest.raises(ValueError, match="at least one primitive"):
        link_capsule([])


def test_segment_distance_against_dense_sampling(rng):
    t = np.linspace(0.0, 1.0, 801)
    for k in range(300):
        p = rng.normal(size=(2, 3))
        d = rng.normal(size=(2, 3))
        if k % 10 == 0:
            d[k % 20 // 10] = 0.0  # a segment that is a point
        if k % 10 == 5:
            d[1] = 2.5 * d[0]  # parallel segments
        shift = float(rng.normal())
        gap = np.sqrt(_segment_gap2(p[0, 0], p[0, 1], p[0, 2], *d[0], p[1, 0] + shift, p[1, 1], p[1, 2], *d[1]))
        a = p[0] + t[:, None] * d[0]
        b = p[1] + np.array([shift, 0.0, 0.0]) + t[:, None] * d[1]
        dense = np.linalg.norm(a[:, None] - b[None], axis=2).min()
        # the exact minimum is below every sampled pair and within the sampling step of it
        step = (np.linalg.norm(d[0]) + np.linalg.norm(d[1])) / 800
        assert gap <= dense + 1e-12
        assert gap >= dense - step - 1e-12


def test_link_capsule_cache_returns_the_search_result_per_geometry():
    """Cached capsules equal a fresh search, are copies (editing one changes no later
    answer), and a moved primitive gets its own capsule."""
    import copy

    from nscdf.collision import bounds

    prims = [p for p in systems.get("wd").model.primitives if p.link == "link3"]
    fresh = bounds._link_capsule(prims, 0.05, 41)
    e0, e1, r = link_capsule(prims)
    np.testing.assert_array_equal(e0, fresh[0])
    np.testing.assert_array_equal(e1, fresh[1])
    assert r == fresh[2]
    e0[:] = 99.0
    np.testing.assert_array_equal(link_capsule(prims)[0], fresh[0])
    moved = copy.deepcopy(prims)
    moved[0].origin[0, 3] += 0.1
    e0m, e1m, rm = link_capsule(moved)
    want = bounds._link_capsule(moved, 0.05, 41)
    np.testing.assert_array_equal(e0m, want[0])
    np.testing.assert_array_equal(e1m, want[1])
    assert rm == want[2] and not (np.array_equal(e0m, fresh[0]) and rm == r)
