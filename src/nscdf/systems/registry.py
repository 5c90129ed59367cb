"""The robot systems of the paper (Appendix B) and the registry ``names()`` / ``get(id)``.

Every system plans in *planned coordinates* ``q`` of shape ``(B, D)``, in which the plain
Euclidean norm is the C-space metric (DESIGN.md). They equal the URDF joint values except:

- SCARA z stroke (sc3, sc4): ``q3 = 10 * d`` with ``d`` the quill travel in metres (0 = top,
  0.18 = bottom), so one planned unit is 0.1 m and the stroke spans 1.8 units, comparable to
  the revolute ranges (about 5 rad); :meth:`System.to_urdf` undoes the scale.
- mr: ``q = (a_q1, a_q2, b_q1, b_q2)``; the quills stay up (travel 0) and the offset ``p`` of
  robot b's base along x comes from the world's one ``offset`` obstacle.
- wd: ``q = (A1, A2, A3)``; ``A4 = 0``, ``A6 = 0`` (the tool is a sphere about the A6 axis, so
  A6 is free) and ``A5 = pi/2 - A2 - A3``, which keeps the tool axis pointing straight down
  (A2, A3 and A5 rotate about parallel axes when A4 = 0, and the tool axis is +x at zero).
  Configurations where this A5 leaves its limits (-125..120 deg) are kinematically
  infeasible; both checkers report them as self-collision.

Example:
    >>> from nscdf import systems
    >>> s = systems.get("sc3")
    >>> s.dof, s.family
    (3, 'sphere')
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

import numpy as np

from nscdf.systems.urdf import RobotModel, load_robot
from nscdf.world import FAMILIES, World

__all__ = ["DEFAULT_OBSTACLE_RANGES", "FreeSpaceError", "System", "get", "names"]


class FreeSpaceError(RuntimeError):
    """A world leaves too few collision-free configurations for the requested work (free
    samples, a roadmap): obstacles over the robot's base, or a world that blocks nearly every
    configuration. The message names the system and the count."""

ASSETS = Path(__file__).parent / "assets"
DEG = np.pi / 180.0
SCARA_Z_SCALE = 10.0  # planned units per metre of quill travel

#: default sampling ranges of obstacles per system (SI units; part of params.yaml)
DEFAULT_OBSTACLE_RANGES: dict[str, dict[str, list[float]]] = {
    "sc3": {"rho": [0.15, 0.55], "z": [0.0, 0.6], "r": [0.03, 0.10]},
    "sc4": {"rho": [0.15, 0.55], "z": [0.0, 0.6], "r": [0.03, 0.10]},
    "mr": {"p": [0.30, 1.10]},
    "wd": {"rho": [0.25, 0.60], "z": [0.0, 0.6], "d": [0.05, 0.25]},
    "arm6": {"rho": [0.25, 0.60], "z": [0.0, 0.6], "d": [0.05, 0.25]},
    "ws": {"rho": [0.25, 0.60], "z": [0.0, 0.6], "d": [0.05, 0.25]},
}


@dataclass
class System:
    """One planning system: a robot model, its planned joints and its obstacle family.

    Attributes:
        id: registry name (``sc3``, ``sc4``, ``mr``, ``wd``, ``arm6``, ``ws``).
        description: one line.
        joint_names: names of the D planned coordinates.
        lower, upper: (D,) limits in planned coordinates.
        family: obstacle family of the system (``sphere``, ``box``, ``offset``).
        urdf_path, srdf_path: the robot files (the single source of geometry).
        obstacle_ranges: default sampling ranges of :meth:`sample_obstacles`.
        self_groups: None, or groups of planned coordinates that split self-collision into
            identical robots: configuration ``q`` self-collides iff one robot does at its
            own coordinates ``q[group]``, and every group sees the same robot (mr: robot a
            at ``q[0:2]``, robot b at ``q[2:4]``; its SRDF's self pairs never cross robots).
            The self-collision network then learns one robot over ``len(group)``
            coordinates and the field takes its minimum over the groups. Tested against
            the exact checker (``tests/test_systems.py``).
        proxy: None, or the id of a system over this one's first ``proxy.dof`` planned
            coordinates whose robot contains this one's for every value of the others, so
            that a configuration free for the proxy at ``q[:proxy.dof]`` is free here for
            every value of ``q[proxy.dof:]`` (arm6: ``ws``, the arm with its wrist and tool
            bounded by one sphere; tested against python-fcl in
            ``tests/test_wrist_hybrid.py``). The hybrid planner of :mod:`nscdf.plan.wrist`
            plans in the proxy's coordinates with the proxy's field and moves the other
            coordinates freely inside its balls.
    """

    id: str
    description: str
    joint_names: tuple[str, ...]
    lower: np.ndarray
    upper: np.ndarray
    family: str
    urdf_path: Path
    srdf_path: Path
    _to_urdf: Callable[[np.ndarray, float], np.ndarray] = field(repr=False)
    _feasible: Callable[[np.ndarray], np.ndarray] | None = field(default=None, repr=False)
    obstacle_ranges: dict[str, list[float]] = field(default_factory=dict)
    max_obstacles: int | None = None
    tool_link: str = "tool"
    self_groups: tuple[tuple[int, ...], ...] | None = None
    proxy: str | None = None

    @property
    def dof(self) -> int:
        return len(self.joint_names)

    @property
    def geom_dim(self) -> int:
        """Length G of the obstacle geometry vector."""
        return len(FAMILIES[self.family])

    @cached_property
    def model(self) -> RobotModel:
        return load_robot(self.urdf_path, self.srdf_path)

    @cached_property
    def _limits_tol(self) -> tuple[np.ndarray, np.ndarray]:
        """Limits widened by the tolerance of :meth:`check_q` (1e-9)."""
        return np.asarray(self.lower, dtype=float) - 1e-9, np.asarray(self.upper, dtype=float) + 1e-9

    @cached_property
    def batched_checker(self):
        """The system's :class:`nscdf.collision.BatchedChecker` (built once, for the samplers)."""
        from nscdf.collision.batched import BatchedChecker

        return BatchedChecker(self)

    @cached_property
    def compiled_checker(self):
        """The system's :class:`nscdf.collision.CompiledChecker` (built once, for the samplers)."""
        from nscdf.collision.compiled import CompiledChecker

        return CompiledChecker(self)

    # ------------------------------------------------------------------ inputs
    def check_q(self, q, name: str = "q") -> np.ndarray:
        """Validate configurations: (D,) or (B, D), finite, inside the planned limits.

        Returns:
            (B, D) float array.

        Raises:
            ValueError: naming the shape, the non-finite entry, or the joint out of limits.
        """
        arr = np.asarray(q, dtype=float)
        if arr.ndim == 1:
            arr = arr[None]
        if arr.ndim != 2 or arr.shape[1] != self.dof:
            raise ValueError(
                f"{name}: system {self.id} expects shape (B, {self.dof}) or ({self.dof},) "
                f"for joints {self.joint_names}, got {np.shape(q)}"
            )
        lo, hi = self._limits_tol
        if ((arr >= lo) & (arr <= hi)).all():  # one pass: NaN fails both comparisons
            return arr
        if not np.all(np.isfinite(arr)):
            b = int(np.argwhere(~np.isfinite(arr))[0, 0])
            raise ValueError(f"{name}: configuration {b} has non-finite entries: {arr[b]}")
        bad = (arr < lo) | (arr > hi)
        if bad.any():
            b, j = (int(v) for v in np.argwhere(bad)[0])
            raise ValueError(
                f"{name}: configuration {b} joint {self.joint_names[j]!r} = {arr[b, j]:.6g} is "
                f"outside its limits [{self.lower[j]:.6g}, {self.upper[j]:.6g}]"
            )
        return arr

    def world_offset(self, world: World | None) -> float:
        """Offset p of robot b's base (system mr); 0 for the other systems."""
        if self.family != "offset":
            return 0.0
        if world is None:
            raise ValueError(f"system {self.id} needs a world with one 'offset' obstacle")
        G = world.geometry("offset")
        if len(G) != 1:
            raise ValueError(f"system {self.id}: a world needs exactly one 'offset' obstacle, got {len(G)}")
        return float(G[0, 0])

    def check_world(self, world: World) -> World:
        """Raise ValueError if ``world`` is not a world of this system."""
        if not isinstance(world, World):
            raise ValueError(f"expected a World, got {type(world).__name__}")
        if world.system != self.id:
            raise ValueError(f"world is for system {world.system!r}, not {self.id!r}")
        for i, o in enumerate(world.obstacles):
            if o.family != self.family:
                raise ValueError(
                    f"obstacle {i}: family {o.family!r} is not supported by system {self.id} "
                    f"(expects {self.family!r})"
                )
        if self.max_obstacles is not None and len(world.obstacles) > self.max_obstacles:
            raise ValueError(f"system {self.id} supports at most {self.max_obstacles} obstacle(s)")
        if self.family == "offset":
            self.world_offset(world)
        return world

    # ------------------------------------------------------------- kinematics
    def to_urdf(self, q: np.ndarray, offset: float = 0.0) -> np.ndarray:
        """(B, D) planned coordinates -> (B, J) URDF joint values (order of
        ``model.movable_joints``); ``offset`` is robot b's base offset for mr."""
        return self._to_urdf(np.asarray(q, dtype=float), float(offset))

    def urdf_joint_values(self, q, world: World | None = None) -> dict[str, float]:
        """One configuration (D,) -> ``{urdf joint name: value}`` in the URDF's units."""
        arr = self.check_q(q)
        if arr.shape[0] != 1:
            raise ValueError("urdf_joint_values takes one configuration of shape (D,)")
        vals = self.to_urdf(arr, self.world_offset(world))[0]
        return {j.name: float(v) for j, v in zip(self.model.movable_joints, vals)}

    def feasible(self, q: np.ndarray) -> np.ndarray:
        """(B, D) -> (B,) kinematic feasibility (False only where a derived joint leaves its
        limits, e.g. wd's A5); infeasible configurations count as self-collision."""
        if self._feasible is None:
            return np.ones(len(q), dtype=bool)
        return self._feasible(np.asarray(q, dtype=float))

    def fk(self, q, world: World | None = None) -> np.ndarray:
        """Batched forward kinematics: (B, D) -> (B, L, 4, 4) link poses (``model.links`` order)."""
        arr = self.check_q(q)
        return self.model.link_transforms(self.to_urdf(arr, self.world_offset(world)))

    def tool_pose(self, q, world: World | None = None) -> np.ndarray:
        """(B, D) -> (B, 4, 4) pose of the tool link (``tool``, or robot a's quill for mr)."""
        return self.fk(q, world)[:, self.model.link_index[self.tool_link]]

    # --------------------------------------------------------------- sampling
    def sample_uniform(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """(n, D) configurations uniform in the planned limits."""
        return rng.uniform(self.lower, self.upper, size=(n, self.dof))

    def sample_obstacles(
        self, n: int, rng: np.random.Generator, ranges: dict | None = None
    ) -> np.ndarray:
        """(n, G) random obstacle vectors in the robot's workspace.

        Spheres and boxes: centre at horizontal distance ``rho`` from the base axis (uniform
        in the disc annulus by area), azimuth uniform, height ``z``; sphere radius ``r`` or
        box edges ``d`` uniform. Obstacles that touch the robot's fixed base would collide
        at every configuration and are redrawn. Offsets (mr): ``p`` uniform.

        Args:
            n: number of obstacles.
            rng: numpy Generator (the only randomness used).
            ranges: overrides of :attr:`obstacle_ranges` (same keys).
        """
        rg = dict(self.obstacle_ranges)
        if ranges:
            unknown = set(ranges) - set(rg)
            if unknown:
                raise ValueError(f"unknown obstacle range(s) {sorted(unknown)} for {self.id}; valid: {sorted(rg)}")
            rg.update(ranges)
        for k, (lo, hi) in rg.items():
            if not lo <= hi:
                raise ValueError(f"obstacle range {k!r}: lower {lo} above upper {hi}")
        if self.family == "offset":
            return rng.uniform(*rg["p"], size=(n, 1))
        checker = self.batched_checker
        out = np.empty((0, self.geom_dim))
        for _ in range(1000):
            m = max(2 * (n - len(out)), 16)
            rho = np.sqrt(rng.uniform(rg["rho"][0] ** 2, rg["rho"][1] ** 2, m))
            phi = rng.uniform(-np.pi, np.pi, m)
            z = rng.uniform(*rg["z"], m)
            centre = np.stack([rho * np.cos(phi), rho * np.sin(phi), z], axis=1)
            if self.family == "sphere":
                G = np.concatenate([centre, rng.uniform(*rg["r"], (m, 1))], axis=1)
            else:
                G = np.concatenate([centre, rng.uniform(*rg["d"], (m, 3))], axis=1)
            keep = ~checker.collide_fixed(G)
            out = np.concatenate([out, G[keep]])
            if len(out) >= n:
                return out[:n]
        raise RuntimeError(f"could not sample {n} obstacles clear of the base of {self.id}")

    def sample_free(
        self, n: int, world: World, rng: np.random.Generator, max_batches: int = 1000
    ) -> np.ndarray:
        """(n, D) configurations uniform in the limits and collision-free in ``world``
        (obstacles and self-collision, by the compiled checker).

        Raises:
            FreeSpaceError: if fewer than n free configurations were found in
                ``max_batches`` batches (the world is (almost) fully blocked).
        """
        checker = self.compiled_checker
        self.check_world(world)
        out = []
        have = 0
        batch = max(64, 2 * n)
        for _ in range(max_batches):
            q = self.sample_uniform(batch, rng)
            free = q[~checker.in_collision(q, world)]
            out.append(free)
            have += len(free)
            if have >= n:
                return np.concatenate(out)[:n]
        raise FreeSpaceError(
            f"found only {have} of {n} collision-free configurations for {self.id} in this world "
            f"({max_batches} batches of {batch} uniform samples): it blocks (almost) every configuration")


# ---------------------------------------------------------------- mappings
def _scara_sym(q: np.ndarray, offset: float) -> np.ndarray:
    return np.stack([q[:, 0], q[:, 1], q[:, 2] / SCARA_Z_SCALE], axis=1)


def _scara_gripper(q: np.ndarray, offset: float) -> np.ndarray:
    return np.stack([q[:, 0], q[:, 1], q[:, 2] / SCARA_Z_SCALE, q[:, 3]], axis=1)


def _scara_pair(q: np.ndarray, offset: float) -> np.ndarray:
    # URDF movable joints: a_j1, a_j2, a_j3, b_base_offset, b_j1, b_j2, b_j3
    z = np.zeros(len(q))
    return np.stack([q[:, 0], q[:, 1], z, np.full(len(q), offset), q[:, 2], q[:, 3], z], axis=1)


def wd_a5(a2: np.ndarray, a3: np.ndarray) -> np.ndarray:
    """A5 that points the tool straight down with A4 = 0: ``A5 = pi/2 - A2 - A3``."""
    return np.pi / 2 - a2 - a3


def _wrist_down(q: np.ndarray, offset: float) -> np.ndarray:
    z = np.zeros(len(q))
    return np.stack([q[:, 0], q[:, 1], q[:, 2], z, wd_a5(q[:, 1], q[:, 2]), z], axis=1)


_A5_LIMITS = (-125 * DEG, 120 * DEG)


def _wrist_down_feasible(q: np.ndarray) -> np.ndarray:
    a5 = wd_a5(q[:, 1], q[:, 2])
    return (a5 >= _A5_LIMITS[0]) & (a5 <= _A5_LIMITS[1])


def _identity(q: np.ndarray, offset: float) -> np.ndarray:
    return np.array(q, dtype=float)


def _deg(*pairs) -> tuple[np.ndarray, np.ndarray]:
    arr = np.array(pairs, dtype=float) * DEG
    return arr[:, 0], arr[:, 1]


def _build() -> dict[str, System]:
    sc_lo, sc_hi = _deg((-140, 140), (-150, 150))
    z_hi = 0.18 * SCARA_Z_SCALE
    out: dict[str, System] = {}
    sym = ASSETS / "irb910sc_sym"
    out["sc3"] = System(
        "sc3",
        "ABB IRB 910SC-class SCARA, rotationally symmetric tool, spheres",
        ("q1", "q2", "q3"),
        np.r_[sc_lo, 0.0],
        np.r_[sc_hi, z_hi],
        "sphere",
        sym / "irb910sc_sym.urdf",
        sym / "irb910sc_sym.srdf",
        _scara_sym,
        obstacle_ranges=DEFAULT_OBSTACLE_RANGES["sc3"],
    )
    grip = ASSETS / "irb910sc_gripper"
    out["sc4"] = System(
        "sc4",
        "ABB IRB 910SC-class SCARA, gripper bar offset from the tool axis, spheres",
        ("q1", "q2", "q3", "q4"),
        np.r_[sc_lo, 0.0, -np.pi],
        np.r_[sc_hi, z_hi, np.pi],
        "sphere",
        grip / "irb910sc_gripper.urdf",
        grip / "irb910sc_gripper.srdf",
        _scara_gripper,
        obstacle_ranges=DEFAULT_OBSTACLE_RANGES["sc4"],
    )
    pair = ASSETS / "irb910sc_pair"
    out["mr"] = System(
        "mr",
        "two IRB 910SC-class SCARAs sharing a cell, robot b offset by p along x",
        ("a_q1", "a_q2", "b_q1", "b_q2"),
        np.r_[sc_lo, sc_lo],
        np.r_[sc_hi, sc_hi],
        "offset",
        pair / "irb910sc_pair.urdf",
        pair / "irb910sc_pair.srdf",
        _scara_pair,
        obstacle_ranges=DEFAULT_OBSTACLE_RANGES["mr"],
        max_obstacles=1,
        tool_link="a_quill",
        self_groups=((0, 1), (2, 3)),
    )
    irb = ASSETS / "irb1100_sphere_tool"
    wd_lo, wd_hi = _deg((-180, 180), (-30, 110), (-90, 55))
    out["wd"] = System(
        "wd",
        "ABB IRB 1100-4/0.58 wrist down (A1..A3 planned, A4 = 0, A5 keeps the tool vertical), boxes",
        ("a1", "a2", "a3"),
        wd_lo,
        wd_hi,
        "box",
        irb / "irb1100_sphere_tool.urdf",
        irb / "irb1100_sphere_tool.srdf",
        _wrist_down,
        _wrist_down_feasible,
        obstacle_ranges=DEFAULT_OBSTACLE_RANGES["wd"],
    )
    a6_lo, a6_hi = _deg((-230, 230), (-115, 113), (-205, 55), (-230, 230), (-125, 120), (-180, 180))
    out["arm6"] = System(
        "arm6",
        "ABB IRB 1100-4/0.58, all six joints, tool bounded by a sphere, boxes",
        ("a1", "a2", "a3", "a4", "a5", "a6"),
        a6_lo,
        a6_hi,
        "box",
        irb / "irb1100_sphere_tool.urdf",
        irb / "irb1100_sphere_tool.srdf",
        _identity,
        obstacle_ranges=DEFAULT_OBSTACLE_RANGES["arm6"],
        proxy="ws",
    )
    ws = ASSETS / "irb1100_wrist_sphere"
    out["ws"] = System(
        "ws",
        "ABB IRB 1100-4/0.58, axes 1-3, wrist and tool bounded by one sphere (arm6's proxy), boxes",
        ("a1", "a2", "a3"),
        a6_lo[:3],
        a6_hi[:3],
        "box",
        ws / "irb1100_wrist_sphere.urdf",
        ws / "irb1100_wrist_sphere.srdf",
        _identity,
        obstacle_ranges=DEFAULT_OBSTACLE_RANGES["ws"],
        tool_link="wrist_bound",
    )
    return out


_REGISTRY = _build()


def names() -> list[str]:
    """Registered system ids."""
    return list(_REGISTRY)


def get(system_id: str) -> System:
    """The system with this id.

    Raises:
        ValueError: unknown id, listing the valid ones.
    """
    try:
        return _REGISTRY[system_id]
    except (KeyError, TypeError):
        raise ValueError(f"unknown system {system_id!r}; valid systems: {', '.join(_REGISTRY)}") from None
