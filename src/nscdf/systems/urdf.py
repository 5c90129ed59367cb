"""A small URDF/SRDF reader and batched forward kinematics.

Only what the collision checkers need is read: the kinematic tree (fixed, revolute,
continuous and prismatic joints with origin, axis and limits) and the collision elements
made of primitives (box, cylinder, sphere). Meshes are rejected with a clear error, since
both checkers must see exactly the same analytic geometry.

Forward kinematics is batch first: ``joint_values`` has shape ``(B, J)`` in the order of
:attr:`RobotModel.movable_joints`, and :meth:`RobotModel.link_transforms` returns
``(B, L, 4, 4)`` homogeneous transforms of every link in the URDF's root frame.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

__all__ = ["Joint", "Primitive", "RobotModel", "load_robot", "rpy_matrix"]


def rpy_matrix(rpy: np.ndarray) -> np.ndarray:
    """Rotation matrix of URDF roll-pitch-yaw angles (fixed axes x, y, z): Rz(y) Ry(p) Rx(r)."""
    r, p, y = (float(v) for v in rpy)
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


def _origin(elem: ET.Element | None, where: str) -> np.ndarray:
    T = np.eye(4)
    if elem is None:
        return T
    xyz = _floats(elem.get("xyz", "0 0 0"), 3, f"{where} origin xyz")
    rpy = _floats(elem.get("rpy", "0 0 0"), 3, f"{where} origin rpy")
    T[:3, :3] = rpy_matrix(rpy)
    T[:3, 3] = xyz
    return T


def _floats(text: str, n: int, where: str) -> np.ndarray:
    try:
        vals = np.array([float(v) for v in text.split()])
    except ValueError as exc:
        raise ValueError(f"{where}: cannot parse numbers from {text!r}") from exc
    if vals.shape != (n,) or not np.all(np.isfinite(vals)):
        raise ValueError(f"{where}: expected {n} finite numbers, got {text!r}")
    return vals


@dataclass(frozen=True)
class Joint:
    """One URDF joint. ``origin`` is the parent-to-joint transform, ``axis`` a unit vector."""

    name: str
    type: str
    parent: str
    child: str
    origin: np.ndarray
    axis: np.ndarray
    lower: float
    upper: float


@dataclass(frozen=True)
class Primitive:
    """One collision primitive of a link.

    Attributes:
        link: name of the link it belongs to.
        name: the collision element's name (or ``<link>#<index>``).
        kind: ``"box"``, ``"cylinder"`` or ``"sphere"``.
        size: box full edge lengths (3,), cylinder (radius, length), sphere (radius,).
        origin: (4, 4) pose in the link frame (URDF cylinders run along the local z axis).
    """

    link: str
    name: str
    kind: str
    size: tuple[float, ...]
    origin: np.ndarray

    @property
    def bounding_radius(self) -> float:
        """Radius of the smallest sphere about the primitive's centre containing it."""
        if self.kind == "sphere":
            return self.size[0]
        if self.kind == "cylinder":
            return float(np.hypot(self.size[0], self.size[1] / 2))
        return float(np.linalg.norm(self.size) / 2)


@dataclass
class RobotModel:
    """Kinematic tree and collision primitives read from a URDF (and optional SRDF)."""

    name: str
    links: list[str]
    joints: list[Joint]
    primitives: list[Primitive]
    disabled_pairs: set[frozenset[str]] = field(default_factory=set)
    groups: dict[str, list[str]] = field(default_factory=dict)
    root: str = ""

    def __post_init__(self) -> None:
        self.link_index = {n: i for i, n in enumerate(self.links)}
        self.movable_joints = [j for j in self.joints if j.type != "fixed"]
        self.joint_index = {j.name: i for i, j in enumerate(self.movable_joints)}
        # joints in topological order (parents before children)
        children: dict[str, list[Joint]] = {}
        for j in self.joints:
            children.setdefault(j.parent, []).append(j)
        order: list[Joint] = []
        stack = [self.root]
        while stack:
            link = stack.pop()
            for j in children.get(link, []):
                order.append(j)
                stack.append(j.child)
        self._order = order

    @property
    def lower(self) -> np.ndarray:
        """(J,) lower limits of the movable joints, URDF units."""
        return np.array([j.lower for j in self.movable_joints])

    @property
    def upper(self) -> np.ndarray:
        """(J,) upper limits of the movable joints, URDF units."""
        return np.array([j.upper for j in self.movable_joints])

    def _check_joint_values(self, joint_values: np.ndarray) -> np.ndarray:
        qv = np.asarray(joint_values, dtype=float)
        if qv.ndim != 2 or qv.shape[1] != len(self.movable_joints):
            raise ValueError(
                f"joint_values must have shape (B, {len(self.movable_joints)}), got {qv.shape}"
            )
        return qv

    def link_frames(self, joint_values: np.ndarray) -> tuple[list[np.ndarray], list[np.ndarray]]:
        """Batched forward kinematics as per-link rotations and translations.

        Args:
            joint_values: (B, J) values of :attr:`movable_joints` (rad or m).

        Returns:
            ``(R, t)``: lists indexed like :attr:`links` of (B, 3, 3) rotations and (B, 3)
            positions in the root frame (contiguous arrays; the hot path of the checkers).
        """
        qv = self._check_joint_values(joint_values)
        B = qv.shape[0]
        Rs: dict[str, np.ndarray] = {self.root: np.broadcast_to(np.eye(3), (B, 3, 3))}
        ts: dict[str, np.ndarray] = {self.root: np.zeros((B, 3))}
        for j in self._order:
            Rp, tp = Rs[j.parent], ts[j.parent]
            Ro, to = j.origin[:3, :3], j.origin[:3, 3]
            t_joint = tp + Rp @ to if np.any(to) else tp
            R_joint = Rp @ Ro if not np.array_equal(Ro, np.eye(3)) else Rp
            if j.type == "fixed":
                Rs[j.child], ts[j.child] = R_joint, t_joint
                continue
            x = qv[:, self.joint_index[j.name]]
            if j.type == "prismatic":
                Rs[j.child] = R_joint
                ts[j.child] = t_joint + x[:, None] * (R_joint @ j.axis)
            else:
                Rs[j.child] = R_joint @ _axis_angle(j.axis, x)
                ts[j.child] = t_joint
        return [Rs[n] for n in self.links], [ts[n] for n in self.links]

    def link_transforms(self, joint_values: np.ndarray) -> np.ndarray:
        """Batched forward kinematics.

        Args:
            joint_values: (B, J) values of :attr:`movable_joints` (rad or m).

        Returns:
            (B, L, 4, 4) pose of every link (order of :attr:`links`) in the root frame.
        """
        Rs, ts = self.link_frames(joint_values)
        B = len(ts[0])
        T = np.zeros((B, len(self.links), 4, 4))
        for i in range(len(self.links)):
            T[:, i, :3, :3] = Rs[i]
            T[:, i, :3, 3] = ts[i]
        T[:, :, 3, 3] = 1.0
        return T

    def primitive_poses(self, link_T: np.ndarray) -> np.ndarray:
        """(B, L, 4, 4) link poses -> (B, P, 4, 4) world poses of every primitive."""
        idx = [self.link_index[p.link] for p in self.primitives]
        origins = np.stack([p.origin for p in self.primitives])
        return link_T[:, idx] @ origins

    def collision_links(self) -> list[str]:
        """Links that carry at least one collision primitive, in link order."""
        have = {p.link for p in self.primitives}
        return [n for n in self.links if n in have]

    def self_collision_pairs(self) -> list[tuple[str, str]]:
        """Link pairs checked for self-collision: all pairs of collision links minus the
        SRDF's ``disable_collisions`` pairs; for a model with SRDF groups, only pairs inside
        one group (pairs across groups are the other robot, an obstacle)."""
        links = self.collision_links()
        group_of = {ln: g for g, lns in self.groups.items() for ln in lns}
        pairs = []
        for i, a in enumerate(links):
            for b in links[i + 1 :]:
                if frozenset((a, b)) in self.disabled_pairs:
                    continue
                if self.groups and group_of.get(a) != group_of.get(b):
                    continue
                pairs.append((a, b))
        return pairs

    def cross_group_pairs(self, group_a: str, group_b: str) -> list[tuple[str, str]]:
        """All collision-link pairs with one link in each SRDF group."""
        have = set(self.collision_links())
        return [
            (a, b)
            for a in self.groups[group_a]
            if a in have
            for b in self.groups[group_b]
            if b in have
        ]


def _axis_angle(axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """(B,) angles about a fixed unit axis -> (B, 3, 3) rotations (Rodrigues)."""
    x, y, z = axis
    c, s = np.cos(angle), np.sin(angle)
    C = 1.0 - c
    R = np.empty(angle.shape + (3, 3))
    R[..., 0, 0] = c + x * x * C
    R[..., 0, 1] = x * y * C - z * s
    R[..., 0, 2] = x * z * C + y * s
    R[..., 1, 0] = y * x * C + z * s
    R[..., 1, 1] = c + y * y * C
    R[..., 1, 2] = y * z * C - x * s
    R[..., 2, 0] = z * x * C - y * s
    R[..., 2, 1] = z * y * C + x * s
    R[..., 2, 2] = c + z * z * C
    return R


def _parse_urdf(path: Path) -> RobotModel:
    try:
        root = ET.parse(path).getroot()
    except ET.ParseError as exc:
        raise ValueError(f"{path}: malformed URDF XML: {exc}") from exc
    if root.tag != "robot":
        raise ValueError(f"{path}: root element must be <robot>, got <{root.tag}>")
    links = [ln.get("name") for ln in root.findall("link")]
    if len(set(links)) != len(links) or None in links:
        raise ValueError(f"{path}: link names must be present and unique")
    prims: list[Primitive] = []
    for ln in root.findall("link"):
        lname = ln.get("name")
        for k, col in enumerate(ln.findall("collision")):
            where = f"{path.name}: link {lname!r} collision {k}"
            geom = col.find("geometry")
            if geom is None or len(geom) != 1:
                raise ValueError(f"{where}: needs exactly one geometry")
            g = geom[0]
            if g.tag == "box":
                size = tuple(_floats(g.get("size", ""), 3, f"{where} box size"))
            elif g.tag == "cylinder":
                size = (float(g.get("radius")), float(g.get("length")))
            elif g.tag == "sphere":
                size = (float(g.get("radius")),)
            else:
                raise ValueError(f"{where}: unsupported geometry <{g.tag}> (primitives only)")
            if not all(np.isfinite(size)) or min(size) <= 0:
                raise ValueError(f"{where}: sizes must be positive, got {size}")
            prims.append(
                Primitive(
                    link=lname,
                    name=col.get("name") or f"{lname}#{k}",
                    kind=g.tag,
                    size=size,
                    origin=_origin(col.find("origin"), where),
                )
            )
    joints = []
    for jn in root.findall("joint"):
        name, jtype = jn.get("name"), jn.get("type")
        where = f"{path.name}: joint {name!r}"
        if jtype not in ("fixed", "revolute", "continuous", "prismatic"):
            raise ValueError(f"{where}: unsupported joint type {jtype!r}")
        parent, child = jn.find("parent").get("link"), jn.find("child").get("link")
        for ln in (parent, child):
            if ln not in links:
                raise ValueError(f"{where}: unknown link {ln!r}")
        axis_el = jn.find("axis")
        axis = _floats(axis_el.get("xyz"), 3, f"{where} axis") if axis_el is not None else np.array([1.0, 0, 0])
        if jtype != "fixed":
            n = np.linalg.norm(axis)
            if n == 0:
                raise ValueError(f"{where}: zero axis")
            axis = axis / n
        lim = jn.find("limit")
        lo, hi = -np.inf, np.inf
        if jtype in ("revolute", "prismatic"):
            if lim is None:
                raise ValueError(f"{where}: {jtype} joint needs <limit>")
            lo, hi = float(lim.get("lower", 0)), float(lim.get("upper", 0))
            if not lo <= hi:
                raise ValueError(f"{where}: lower limit {lo} above upper {hi}")
        joints.append(Joint(name, jtype, parent, child, _origin(jn.find("origin"), where), axis, lo, hi))
    children = {j.child for j in joints}
    roots = [ln for ln in links if ln not in children]
    if len(roots) != 1:
        raise ValueError(f"{path}: expected one root link, found {roots}")
    return RobotModel(root.get("name", path.stem), links, joints, prims, root=roots[0])


def _parse_srdf(path: Path, model: RobotModel) -> None:
    try:
        root = ET.parse(path).getroot()
    except ET.ParseError as exc:
        raise ValueError(f"{path}: malformed SRDF XML: {exc}") from exc
    for dc in root.findall("disable_collisions"):
        a, b = dc.get("link1"), dc.get("link2")
        for ln in (a, b):
            if ln not in model.link_index:
                raise ValueError(f"{path}: disable_collisions names unknown link {ln!r}")
        model.disabled_pairs.add(frozenset((a, b)))
    for grp in root.findall("group"):
        names = [ln.get("name") for ln in grp.findall("link")]
        for ln in names:
            if ln not in model.link_index:
                raise ValueError(f"{path}: group {grp.get('name')!r} names unknown link {ln!r}")
        model.groups[grp.get("name")] = names


def load_robot(urdf_path: str | Path, srdf_path: str | Path | None = None) -> RobotModel:
    """Read a URDF (and SRDF) into a :class:`RobotModel`.

    Raises:
        ValueError: malformed XML, unsupported geometry or joint, unknown link names.
    """
    urdf_path = Path(urdf_path)
    model = _parse_urdf(urdf_path)
    if srdf_path is not None:
        _parse_srdf(Path(srdf_path), model)
    return model
