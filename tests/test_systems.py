"""Robot assets, registry, kinematics and worlds."""

from __future__ import annotations

import json

import numpy as np
import pytest
import yourdfpy

from nscdf import Obstacle, World, systems
from nscdf.collision import ExactChecker
from nscdf.systems.urdf import load_robot

ALL = systems.names()


def test_registry_lists_the_systems():
    assert ALL == ["sc3", "sc4", "mr", "wd", "arm6", "ws"]
    with pytest.raises(ValueError, match="valid systems: sc3, sc4, mr, wd, arm6, ws"):
        systems.get("sc5")


@pytest.mark.parametrize("sid", ALL)
def test_assets_exist_load_and_have_provenance(sid):
    s = systems.get(sid)
    assert s.urdf_path.is_file() and s.srdf_path.is_file()
    readme = s.urdf_path.parent / "README.md"
    assert readme.is_file() and "source" in readme.read_text().lower()
    m = s.model
    assert len(m.primitives) >= 6  # not a single stick per link
    assert {p.kind for p in m.primitives} <= {"box", "cylinder", "sphere"}
    assert m.self_collision_pairs(), "every system checks some self-collision pairs"
    # SRDF disables only adjacent pairs that exist
    for pair in m.disabled_pairs:
        assert all(ln in m.link_index for ln in pair)


def _random_world(s, rng, n=3):
    k = 1 if s.family == "offset" else n
    return World(s.id, [Obstacle(s.family, g) for g in s.sample_obstacles(k, rng)])


@pytest.mark.parametrize("sid", ALL)
def test_fk_matches_yourdfpy(sid, rng):
    s = systems.get(sid)
    u = yourdfpy.URDF.load(str(s.urdf_path), load_meshes=False, build_collision_scene_graph=False)
    assert list(u.actuated_joint_names) == [j.name for j in s.model.movable_joints]
    world = _random_world(s, rng)
    q = s.sample_uniform(25, rng)
    T = s.fk(q, world)
    offset = s.world_offset(world)
    for b in range(len(q)):
        u.update_cfg(s.to_urdf(q[b : b + 1], offset)[0])
        for name in s.model.collision_links():
            ref = u.get_transform(name, s.model.root)
            np.testing.assert_allclose(T[b, s.model.link_index[name]], ref, atol=1e-12)


def test_planned_coordinates_map_to_urdf_units(rng):
    s = systems.get("sc3")
    vals = s.urdf_joint_values([0.1, -0.2, 1.8])
    assert vals == pytest.approx({"j1": 0.1, "j2": -0.2, "j3": 0.18})
    mr = systems.get("mr")
    w = World("mr", [Obstacle("offset", [0.7])])
    v = mr.urdf_joint_values([0.1, 0.2, 0.3, 0.4], w)
    assert v["b_base_offset"] == 0.7 and v["b_j1"] == 0.3 and v["a_j3"] == 0.0
    with pytest.raises(ValueError, match="offset"):
        mr.urdf_joint_values([0.1, 0.2, 0.3, 0.4])


def test_wrist_down_tool_axis_is_vertical(rng):
    s = systems.get("wd")
    q = s.sample_uniform(2000, rng)
    R = s.tool_pose(q)[:, :3, :3]
    tool_axis = R[:, :, 0]  # URDF tool axis is the tool frame's x
    np.testing.assert_allclose(tool_axis, np.tile([0.0, 0.0, -1.0], (len(q), 1)), atol=1e-12)
    vals = s.urdf_joint_values(q[0])
    assert vals["a4"] == 0.0
    assert vals["a5"] == pytest.approx(np.pi / 2 - q[0, 1] - q[0, 2])
    # feasibility is exactly the A5 limit
    a5 = np.pi / 2 - q[:, 1] - q[:, 2]
    np.testing.assert_array_equal(s.feasible(q), (a5 >= np.radians(-125)) & (a5 <= np.radians(120)))


@pytest.mark.parametrize("sid", ALL)
def test_samplers_stay_inside_limits_and_are_free(sid, rng):
    s = systems.get(sid)
    G = s.sample_obstacles(200, rng)
    assert G.shape == (200, s.geom_dim)
    for i, (name, (lo, hi)) in enumerate(
        {"sphere": {}, "box": {}, "offset": {"p": s.obstacle_ranges.get("p", [0, 0])}}[s.family].items()
    ):
        assert np.all((G[:, i] >= lo) & (G[:, i] <= hi)), name
    if s.family == "sphere":
        rho = np.hypot(G[:, 0], G[:, 1])
        lo, hi = s.obstacle_ranges["rho"]
        assert np.all((rho >= lo - 1e-12) & (rho <= hi + 1e-12))
        assert np.all((G[:, 3] >= s.obstacle_ranges["r"][0]) & (G[:, 3] <= s.obstacle_ranges["r"][1]))
    world = _random_world(s, rng)
    q = s.sample_free(300, world, rng)
    assert q.shape == (300, s.dof)
    assert np.all((q >= s.lower) & (q <= s.upper))
    assert not ExactChecker(s).in_collision(q, world).any()


def test_world_json_round_trip(tmp_path, rng):
    for sid in ALL:
        s = systems.get(sid)
        w = _random_world(s, rng)
        assert World.from_json(w.to_json()) == w
        w.save(tmp_path / f"{sid}.json")
        assert World.load(tmp_path / f"{sid}.json") == w


@pytest.mark.parametrize(
    "family, g, match",
    [
        ("sphere", [0.1, 0.2, 0.3], "length 4"),
        ("sphere", [0.1, 0.2, np.nan, 0.1], "field 'z' is not finite"),
        ("sphere", [0.1, 0.2, 0.3, 0.0], "field 'r' must be positive"),
        ("sphere", [0.1, 0.2, 0.3, -0.1], "field 'r' must be positive"),
        ("box", [0, 0, 0, 0.1, -0.2, 0.1], "field 'dy' must be positive"),
        ("box", [0, 0, 0, 0.1, 0.2], "length 6"),
        ("offset", [0.0], "field 'p' must be positive"),
        ("cone", [1.0], "unknown obstacle family 'cone'"),
    ],
)
def test_invalid_obstacles_name_obstacle_and_field(family, g, match):
    with pytest.raises(ValueError, match=match):
        World("sc3", [{"family": family, "g": g}])
    with pytest.raises(ValueError, match="obstacle 1"):
        World("wd", [{"family": "box", "g": [0.4, 0, 0.2, 0.1, 0.1, 0.1]}, {"family": family, "g": g}])


def test_malformed_world_files(tmp_path):
    with pytest.raises(ValueError, match="malformed JSON"):
        World.from_json("{not json")
    with pytest.raises(ValueError, match="missing key 'system'"):
        World.from_json(json.dumps({"obstacles": []}))
    with pytest.raises(ValueError, match="missing key"):
        World.from_json(json.dumps({"system": "sc3", "obstacles": [{"g": [1, 2, 3, 4]}]}))
    s = systems.get("sc3")
    with pytest.raises(ValueError, match="not supported by system sc3"):
        s.check_world(World("sc3", [{"family": "box", "g": [0.4, 0, 0.2, 0.1, 0.1, 0.1]}]))
    with pytest.raises(ValueError, match="world is for system 'wd'"):
        s.check_world(World("wd", []))
    with pytest.raises(ValueError, match="exactly one 'offset'"):
        systems.get("mr").check_world(World("mr", []))


def test_bad_configurations_are_named():
    s = systems.get("sc4")
    with pytest.raises(ValueError, match=r"expects shape \(B, 4\)"):
        s.check_q(np.zeros((2, 3)))
    with pytest.raises(ValueError, match="non-finite"):
        s.check_q([0.0, np.nan, 0.0, 0.0])
    with pytest.raises(ValueError, match="joint 'q2' = 3 is outside its limits"):
        s.check_q([0.0, 3.0, 0.0, 0.0])
    with pytest.raises(ValueError, match="joint 'q3'"):
        s.check_q([0.0, 0.0, -0.5, 0.0])


def test_malformed_urdf_is_a_clear_error(tmp_path):
    bad = tmp_path / "bad.urdf"
    bad.write_text("<robot name='x'><link name='a'><collision><geometry><mesh filename='m.stl'/></geometry></collision></link></robot>")
    with pytest.raises(ValueError, match="unsupported geometry <mesh>"):
        load_robot(bad)
    bad.write_text("<robot><link")
    with pytest.raises(ValueError, match="malformed URDF"):
        load_robot(bad)


def test_mr_self_collision_splits_into_two_identical_robots(rng):
    """``System.self_groups`` of mr: the exact checker's self-collision verdict of a cell
    configuration is robot a's at ``q[0:2]`` or robot b's at ``q[2:4]``, and both robots are
    the same (b's verdict at ``q[2:4]`` equals a's at those joints): what lets one 2-D
    network learn mr's self-collision. Random configurations plus pairs bisected to the
    boundary of robot a's self-collision."""
    from nscdf.scdf.labelling import family_space

    s = systems.get("mr")
    space = family_space("mr", "self")
    assert space.groups == ((0, 1), (2, 3)) and space.dof == 2
    np.testing.assert_array_equal(space.lower, s.lower[:2])
    ex = ExactChecker(s)
    assert not ex.collide_self(space.rest[None])[0]
    q = s.sample_uniform(3000, rng)
    a = ex.collide_self(space.embed(q[:, :2]))
    b_as_a = ex.collide_self(space.embed(q[:, 2:]))
    rest = np.broadcast_to(space.rest[:2], (len(q), 2))
    b = ex.collide_self(np.hstack([rest, q[:, 2:]]))
    np.testing.assert_array_equal(ex.collide_self(q), a | b)
    np.testing.assert_array_equal(b, b_as_a)
    assert 0.02 < a.mean() < 0.2 and (a & ~b).any() and (b & ~a).any()
    # near contact: bisect between a free and a colliding robot-a configuration
    lo, hi = q[~a, :2][:40], q[a, :2][:40]
    for _ in range(30):
        mid = 0.5 * (lo + hi)
        hit = ex.collide_self(space.embed(mid))
        hi = np.where(hit[:, None], mid, hi)
        lo = np.where(hit[:, None], lo, mid)
    near = np.vstack([lo, hi])
    other = s.sample_uniform(len(near), rng)[:, 2:]
    for qa, qb in ((near, other), (other, near)):
        full = np.hstack([qa, qb])
        np.testing.assert_array_equal(
            ex.collide_self(full),
            ex.collide_self(space.embed(qa)) | ex.collide_self(space.embed(qb)))
    with pytest.raises(ValueError, match="families"):
        family_space("mr", "sphere")
