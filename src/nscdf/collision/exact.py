"""The exact collision checker: python-fcl on the URDF's collision primitives and the SRDF.

This is the reference ("conventional collision detector" of the paper). Link poses come
from :meth:`nscdf.systems.System.fk`; every primitive of the URDF becomes one FCL object
(box, cylinder, sphere), obstacles become FCL spheres / boxes, or, for system mr, the
primitives of robot b at the world's offset. Self-collision checks the link pairs of
:meth:`RobotModel.self_collision_pairs`; configurations that are kinematically infeasible
(wd: A5 outside its limits) count as self-collision.

Example:
    >>> from nscdf import World, systems
    >>> from nscdf.collision import ExactChecker
    >>> s = systems.get("sc3")
    >>> chk = ExactChecker(s)
    >>> w = World("sc3", [{"family": "sphere", "g": [0.35, 0.0, 0.4, 0.05]}])
    >>> bool(chk.in_collision([[0.0, 0.0, 0.0]], w)[0])
    True
"""

from __future__ import annotations

import fcl
import numpy as np

from nscdf.systems.registry import System
from nscdf.world import World

__all__ = ["ExactChecker", "CONTACT_TOLERANCE"]

#: FCL's GJK solver for pairs without a closed-form test (cylinder-box, cylinder-cylinder)
GJK_SOLVER = fcl.GJKSolverType.GST_LIBCCD
#: FCL's GJK-based pairs may call a penetration shallower than this (m) "free"; closer to
#: contact than this the two checkers may disagree (measured: at most 6.5e-6 m, see tests)
CONTACT_TOLERANCE = 1e-5


def _geometry(kind: str, size) -> fcl.CollisionGeometry:
    if kind == "sphere":
        return fcl.Sphere(float(size[0]))
    if kind == "box":
        return fcl.Box(*(float(v) for v in size))
    if kind == "cylinder":
        return fcl.Cylinder(float(size[0]), float(size[1]))
    raise ValueError(f"unsupported primitive {kind!r}")


class ExactChecker:
    """python-fcl checker of one system.

    All methods take configurations ``q`` of shape (B, D) (or (D,)) in planned coordinates;
    they are validated (finite, inside the planned limits) and loop over configurations
    in Python, which is what makes this checker the slow reference.
    """

    def __init__(self, system: System) -> None:
        self.system = system
        m = system.model
        self.model = m
        self._objs = [fcl.CollisionObject(_geometry(p.kind, p.size)) for p in m.primitives]
        self._prims_of: dict[str, list[int]] = {}
        for i, p in enumerate(m.primitives):
            self._prims_of.setdefault(p.link, []).append(i)
        self._self_pairs = [
            (i, j)
            for a, b in m.self_collision_pairs()
            for i in self._prims_of[a]
            for j in self._prims_of[b]
        ]
        if system.family == "offset":
            self._robot = [i for ln in m.groups["robot_a"] for i in self._prims_of.get(ln, [])]
            self._other = [i for ln in m.groups["robot_b"] for i in self._prims_of.get(ln, [])]
        else:
            self._robot = list(range(len(m.primitives)))
            self._other = []
        self._req = fcl.CollisionRequest(gjk_solver_type=GJK_SOLVER)
        self._dreq = fcl.DistanceRequest()
        self.n_checks = 0  # configurations checked so far (for benchmarks)

    # -------------------------------------------------------------- internals
    def _pose_all(self, q: np.ndarray, offset: float) -> np.ndarray:
        T = self.model.link_transforms(self.system.to_urdf(q, offset))
        return self.model.primitive_poses(T)  # (B, P, 4, 4)

    def _set(self, poses: np.ndarray, idx) -> None:
        for i in idx:
            P = poses[i]
            self._objs[i].setTransform(fcl.Transform(P[:3, :3], P[:3, 3]))

    def _collide(self, a: fcl.CollisionObject, b: fcl.CollisionObject) -> bool:
        return fcl.collide(a, b, self._req, fcl.CollisionResult()) > 0

    def _distance(self, a: fcl.CollisionObject, b: fcl.CollisionObject) -> float:
        return fcl.distance(a, b, self._dreq, fcl.DistanceResult())

    def _obstacle_objects(self, family: str, g: np.ndarray) -> list[fcl.CollisionObject]:
        if family == "sphere":
            return [fcl.CollisionObject(fcl.Sphere(float(g[3])), fcl.Transform(np.asarray(g[:3], float)))]
        if family == "box":
            return [fcl.CollisionObject(fcl.Box(*(float(v) for v in g[3:6])), fcl.Transform(np.asarray(g[:3], float)))]
        raise ValueError(f"family {family!r} has no FCL obstacle objects")

    # ---------------------------------------------------------------- queries
    def collide_self(self, q) -> np.ndarray:
        """(B, D) -> (B,) self-collision (SRDF pairs) or kinematic infeasibility."""
        q = self.system.check_q(q)
        out = ~self.system.feasible(q)
        # self pairs never involve robot b's base offset: poses at offset 0 suffice for mr
        poses = self._pose_all(q, 0.0)
        used = sorted({k for pr in self._self_pairs for k in pr})
        for b in range(len(q)):
            if out[b]:
                continue
            self._set(poses[b], used)
            out[b] = any(self._collide(self._objs[i], self._objs[j]) for i, j in self._self_pairs)
        self.n_checks += len(q)
        return out

    def collide_obstacles(self, q, G) -> np.ndarray:
        """(B, D) configurations x (N, G) obstacle vectors of the system's family -> (B, N)
        verdicts, one obstacle at a time (self-collision not included)."""
        q = self.system.check_q(q)
        G = np.asarray(G, dtype=float).reshape(-1, self.system.geom_dim)
        out = np.zeros((len(q), len(G)), dtype=bool)
        if self.system.family == "offset":
            for n, p in enumerate(G[:, 0]):
                poses = self._pose_all(q, p)
                for b in range(len(q)):
                    self._set(poses[b], self._robot + self._other)
                    out[b, n] = any(
                        self._collide(self._objs[i], self._objs[j]) for i in self._robot for j in self._other
                    )
        else:
            obs = [self._obstacle_objects(self.system.family, g) for g in G]
            poses = self._pose_all(q, 0.0)
            for b in range(len(q)):
                self._set(poses[b], self._robot)
                for n, objs in enumerate(obs):
                    out[b, n] = any(self._collide(self._objs[i], o) for i in self._robot for o in objs)
        self.n_checks += len(q) * max(len(G), 1)
        return out

    def in_collision(self, q, world: World) -> np.ndarray:
        """(B, D) -> (B,): True where the configuration hits an obstacle of ``world``,
        collides with itself, or is kinematically infeasible."""
        self.system.check_world(world)
        q = self.system.check_q(q)
        hit = self.collide_self(q)
        G = world.geometry(self.system.family)
        if len(G):
            hit |= self.collide_obstacles(q, G).any(axis=1)
        return hit

    def obstacle_distance(self, q, G) -> np.ndarray:
        """(B, D) x (N, G) -> (B, N) FCL distance (m) from the robot to each obstacle
        (-1 where they penetrate, FCL's convention). Spheres and boxes only."""
        q = self.system.check_q(q)
        G = np.asarray(G, dtype=float).reshape(-1, self.system.geom_dim)
        obs = [self._obstacle_objects(self.system.family, g) for g in G]
        poses = self._pose_all(q, 0.0)
        out = np.empty((len(q), len(G)))
        for b in range(len(q)):
            self._set(poses[b], self._robot)
            for n, objs in enumerate(obs):
                out[b, n] = min(self._distance(self._objs[i], o) for i in self._robot for o in objs)
        return out

    def clearance(self, q, world: World) -> np.ndarray:
        """(B, D) -> (B,) workspace distance (m) from the robot to the nearest obstacle of
        ``world`` or self-collision pair; 0 where the configuration is in collision."""
        self.system.check_world(world)
        q = self.system.check_q(q)
        colliding = self.in_collision(q, world)
        offset = self.system.world_offset(world)
        poses = self._pose_all(q, offset)
        G = world.geometry(self.system.family)
        obs = [] if self.system.family == "offset" else [o for g in G for o in self._obstacle_objects(self.system.family, g)]
        out = np.zeros(len(q))
        for b in np.flatnonzero(~colliding):
            self._set(poses[b], range(len(self._objs)))
            d = [self._distance(self._objs[i], self._objs[j]) for i, j in self._self_pairs]
            if self.system.family == "offset":
                d += [self._distance(self._objs[i], self._objs[j]) for i in self._robot for j in self._other]
            else:
                d += [self._distance(self._objs[i], o) for i in self._robot for o in obs]
            out[b] = max(min(d), 0.0) if d else np.inf
        return out
