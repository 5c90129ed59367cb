"""A certified, conservative C-space distance field from workspace clearance.

:class:`ClearanceField` needs no learning: it divides the workspace separation computed by
the :class:`~nscdf.collision.BatchedChecker` by a Lipschitz bound of workspace motion per
unit of planned coordinates. It satisfies :class:`nscdf.plan.field.DistanceField` (margin 0)
and is used before the learned networks exist, and as a safe fallback.

Components (combined by min, paper eq. 4): one per obstacle of the world, plus one for
self-collision (which also carries the kinematic-feasibility constraint of derived joints,
e.g. wd's A5). For system mr the single obstacle is robot b at the world's offset.

Derivation (why a ball of radius ``value(q)`` around a free ``q`` is collision-free)
------------------------------------------------------------------------------------
1. *Separation is a lower bound of distance.* ``obstacle_separation(q, G, cull=False)``
   evaluates every primitive pair: sphere, vertical-cylinder and cylinder-box pairs give the
   exact Euclidean distance when apart, box-box pairs the separating-axis value, which is a
   lower bound of the distance (the distance is at least the gap along any unit axis). The
   same holds for ``self_separation(q, cull=False)``. So ``sep(q) <= dist(q)``, the true workspace
   distance between the robot and the obstacle (or between two links), and ``sep <= 0`` iff
   they touch.

2. *Point speed per unit of planned motion.* Planned coordinates map affinely to URDF joint
   values, ``u = M q + b`` (``M`` is measured from :meth:`System.to_urdf`; it holds the
   SCARA stroke scale 1/10, wd's derived ``A5 = pi/2 - A2 - A3``, mr's constant offset).
   A body point ``p`` moves with ``dp = sum_k J_k(p) du_k``, where for a revolute joint
   ``|J_k(p)| = dist(p, axis_k) <= rho_k`` and for a prismatic one ``|J_k| = 1 =: rho_k``.
   ``rho_k`` (per joint and per body it moves) is the largest distance from joint k's axis
   of any point of the body's collision primitives over *all* configurations of the joints
   in between; it is bounded from the URDF by walking the chain from joint k to the body:
   ``|P x| <= |P t| + |P R y|`` for each fixed or moving transform, where ``P`` projects
   onto the plane normal to axis k; rotations about axes parallel to axis k commute with
   ``P`` and are skipped exactly, a prismatic joint adds ``max|u| |P a|``, and after the
   first non-parallel rotation the plain norm (``|P| <= 1``) bounds the rest; each
   primitive adds its extent normal to the axis (box: largest projected corner; cylinder:
   ``h |P e| + r``; sphere: r; the bounding radius in plain-norm mode). Then
   ``|dp| <= sum_j c_j |dq_j|`` with ``c_j = sum_k rho_k |M_kj|`` and, by Cauchy-Schwarz,
   ``|dp| <= L |dq|`` with ``L = sqrt(sum_j c_j^2)`` (the brief's ``sqrt(sum_j R_j^2)``,
   with the inverse stroke scale of the prismatic joint inside ``M``).

3. *Obstacles* are fixed, so the robot-obstacle distance is L-Lipschitz in q with
   ``L_obs = max over links`` of the link's L (mr: robot b moves too, see 4).
   *Self-collision pairs* (A, B) may move both bodies, so ``2 L`` is a valid constant; we
   use the tighter (still certified, and never larger than ``2 L``) per-pair constant: the
   distance between A and B depends only on their relative pose, which joints that are
   ancestors of both do not change, so only the joints moving exactly one of them count,
   each with the rho of the body it moves: ``c_j = sum_{k in anc(A) xor anc(B)} rho_k |M_kj|``
   and ``L_self = max over pairs |c|``. For mr the robot-robot "obstacle" is the same
   construction over the cross-robot pairs.

4. Hence component ``value_i(q) = sep_i(q) / L_i`` is 1-Lipschitz and ``<= dist_i(q) / L_i``;
   if ``value_i(q) = r > 0`` and ``|q' - q| < r``, then
   ``dist_i(q') >= dist_i(q) - L_i |q' - q| > L_i r - L_i r = 0``: q' is free of that
   obstacle. The minimum over components is 1-Lipschitz too, so the ball of radius
   ``value(q)`` around a free ``q`` is collision-free (within the joint limits; planners cap
   the radius at the limit box, see :func:`nscdf.plan.tracing.effective_radius`).

5. *Derived joint limits* (wd's A5 leaves its limits inside the planned box: those
   configurations are infeasible, reported as self-collision). For each URDF joint whose
   value can leave its limits inside the planned box, the Euclidean distance in q to the
   limit hyperplanes ``(u_k - lo_k) / |M_k|``, ``(hi_k - u_k) / |M_k|`` (1-Lipschitz, exact)
   enters the self component by min.

The field is conservative (often several times smaller than the true C-space distance),
never optimistic. Values of colliding configurations are non-positive but not distances.

Gradients are central finite differences (step ``fd_step``), all ``2 D`` perturbed points
of a batch evaluated in one checker call; near a joint limit the difference is one-sided.
Points outside the joint limits are evaluated at their projection onto the limit box minus
the distance to it (the planners never use such values as free radii).

Example:
    >>> import numpy as np
    >>> from nscdf import World, systems
    >>> s = systems.get("sc3")
    >>> f = ClearanceField(s, World("sc3", [{"family": "sphere", "g": [0.3, 0.2, 0.1, 0.05]}]))
    >>> f(np.zeros((2, 3))).shape, f.components(np.zeros((2, 3)))[1].shape
    ((2,), (2, 2, 3))
"""

from __future__ import annotations

import numpy as np

from nscdf.collision.batched import BatchedChecker
from nscdf.systems.registry import System
from nscdf.world import World

__all__ = ["ClearanceField", "lipschitz_bounds"]

_PARALLEL_TOL = 1e-9


def _affine_map(system: System) -> tuple[np.ndarray, np.ndarray]:
    """``u = M q + b``: (J, D) and (J,) of :meth:`System.to_urdf` (offset 0; the offset only
    shifts ``b``). Raises if the map is not affine."""
    D = system.dof
    b = system.to_urdf(np.zeros((1, D)), 0.0)[0]
    M = (system.to_urdf(np.eye(D), 0.0) - b).T
    rng = np.random.default_rng(0)
    q = rng.uniform(system.lower, system.upper, (8, D))
    if not np.allclose(system.to_urdf(q, 0.0), q @ M.T + b, atol=1e-9):
        raise ValueError(f"system {system.id}: planned-to-URDF map is not affine; ClearanceField needs it")
    return M, b


def _extent(A: np.ndarray, prim) -> float:
    """Upper bound of ``max |A y|`` over the points ``y`` of a primitive centred at 0 in its
    own frame (``A`` = projector times rotation, ``|A| <= 1``): sphere radius; box: the
    largest corner image (|A y| is convex, so its maximum over a box is at a corner);
    cylinder (local z axis): ``h |A e_z| + r``, capped by the bounding radius."""
    if prim.kind == "sphere":
        return float(prim.size[0])
    if prim.kind == "box":
        h = np.asarray(prim.size, dtype=float) / 2
        corners = np.array(np.meshgrid(*[[-1.0, 1.0]] * 3, indexing="ij")).reshape(3, -1).T * h
        return float(np.linalg.norm(corners @ A.T, axis=1).max())
    r, hl = float(prim.size[0]), float(prim.size[1]) / 2
    return min(hl * float(np.linalg.norm(A[:, 2])) + r, prim.bounding_radius)


def _joint_reach(model, joint) -> dict[str, float]:
    """For one movable joint: ``{link: rho}``, an upper bound over all configurations of the
    distance from the joint's axis (revolute) of any collision-primitive point of each link
    it moves; 1 for every moved link of a prismatic joint (unit speed along the axis)."""
    children: dict[str, list] = {}
    for j in model.joints:
        children.setdefault(j.parent, []).append(j)
    prims: dict[str, list] = {}
    for p in model.primitives:
        prims.setdefault(p.link, []).append(p)
    out: dict[str, float] = {}
    if joint.type == "prismatic":
        stack = [joint.child]
        while stack:
            ln = stack.pop()
            if ln in prims:
                out[ln] = 1.0
            stack.extend(j.child for j in children.get(ln, []))
        return out
    a = joint.axis / np.linalg.norm(joint.axis)
    P = np.eye(3) - np.outer(a, a)
    # state: link, G (rotation from link frame to joint frame) or None (norm mode), offset bound
    stack = [(joint.child, np.eye(3), 0.0)]
    while stack:
        ln, G, s = stack.pop()
        for p in prims.get(ln, []):
            t = p.origin[:3, 3]
            if G is None:
                d = np.linalg.norm(t) + p.bounding_radius
            else:
                d = np.linalg.norm(P @ (G @ t)) + _extent(P @ G @ p.origin[:3, :3], p)
            out[ln] = max(out.get(ln, 0.0), s + d)
        for j in children.get(ln, []):
            R_O, t_O = j.origin[:3, :3], j.origin[:3, 3]
            if G is not None:
                s2 = s + np.linalg.norm(P @ (G @ t_O))
                G2 = G @ R_O
            else:
                s2, G2 = s + np.linalg.norm(t_O), None
            if j.type == "prismatic":
                umax = max(abs(j.lower), abs(j.upper))
                if not np.isfinite(umax):
                    raise ValueError(f"prismatic joint {j.name!r} needs finite limits")
                ax = j.axis if G2 is None else P @ (G2 @ j.axis)
                s2 += umax * np.linalg.norm(ax)
            elif (
                j.type in ("revolute", "continuous")
                and G2 is not None
                and np.linalg.norm(np.cross(G2 @ j.axis, a)) > _PARALLEL_TOL
            ):
                G2 = None  # rotation about a non-parallel axis: plain norms from here on
            stack.append((j.child, G2, s2))
    return out


def lipschitz_bounds(system: System) -> dict:
    """Lipschitz constants (metres of workspace motion per planned unit) of one system.

    Returns:
        ``{"L": max over links, "L_obstacle": obstacle components, "L_self": self
        component, "c": {link: (D,) per-coordinate bounds c_j}}`` (see module docs).
    """
    model = system.model
    M, _ = _affine_map(system)
    jidx = model.joint_index
    parent_joint = {j.child: j for j in model.joints}
    reach = {j.name: _joint_reach(model, j) for j in model.movable_joints}

    def ancestors(link: str) -> list[str]:
        out = []
        while link in parent_joint:
            j = parent_joint[link]
            if j.type != "fixed":
                out.append(j.name)
            link = j.parent
        return out

    def c_of(link: str, joints) -> np.ndarray:
        c = np.zeros(system.dof)
        for k in joints:
            c += reach[k].get(link, 0.0) * np.abs(M[jidx[k]])
        return c

    links = model.collision_links()
    anc = {ln: set(ancestors(ln)) for ln in links}
    per_link = {ln: c_of(ln, anc[ln]) for ln in links}
    L_link = {ln: float(np.linalg.norm(c)) for ln, c in per_link.items()}

    def pair_L(a: str, b: str) -> float:
        c = c_of(a, anc[a] - anc[b]) + c_of(b, anc[b] - anc[a])
        return float(np.linalg.norm(c))

    pairs = model.self_collision_pairs()
    L_self = max((pair_L(a, b) for a, b in pairs), default=0.0)
    if system.family == "offset":
        L_obs = max((pair_L(a, b) for a, b in model.cross_group_pairs("robot_a", "robot_b")), default=0.0)
    else:
        L_obs = max(L_link.values(), default=0.0)
    return {"L": max(L_link.values(), default=0.0), "L_obstacle": L_obs, "L_self": L_self, "c": per_link}


class ClearanceField:
    """Certified conservative signed C-space distance field of one system and world.

    ``value(q) = min(min_i sep_i(q) / L_obstacle, sep_self(q) / L_self, limit distance)``
    with the separations of :class:`~nscdf.collision.BatchedChecker` (``cull=False``) and the
    URDF-derived Lipschitz bounds of :func:`lipschitz_bounds`; see the module docs for the
    proof that the ball of radius ``value(q)`` around a free ``q`` is collision-free.

    Args:
        system: the robot system.
        world: a world of that system.
        fd_step: finite-difference step (planned units) of the gradients.
        checker: an existing BatchedChecker of ``system`` to reuse.

    Attributes:
        dim: D; margin: 0.0 (certified: no safety margin needed); name: ``"clearance"``;
        n_evals: configurations evaluated so far (incl. finite-difference points);
        L_obstacle, L_self: the Lipschitz constants (m per planned unit).
    """

    name = "clearance"

    def __init__(self, system: System, world: World, fd_step: float = 1e-5, checker: BatchedChecker | None = None) -> None:
        system.check_world(world)
        self.system, self.world = system, world
        self.dim = system.dof
        self.margin = 0.0
        self.fd_step = float(fd_step)
        self.checker = checker or BatchedChecker(system)
        self.G = world.geometry(system.family)
        b = lipschitz_bounds(system)
        self.L_obstacle, self.L_self = b["L_obstacle"], b["L_self"]
        if not (self.L_obstacle > 0 and self.L_self > 0):
            raise ValueError(f"system {system.id}: degenerate Lipschitz bound {b}")
        self.lower, self.upper = system.lower.astype(float), system.upper.astype(float)
        self._limits = self._derived_limits()
        self.n_evals = 0
        self._self_cull_arg: bool | None = None

    @property
    def n_components(self) -> int:
        """M = obstacles + 1 (self)."""
        return len(self.G) + 1

    def _derived_limits(self) -> list[tuple[np.ndarray, float, float, float]]:
        """(row of M, b_k, lo_k, hi_k) of URDF joints that can leave their limits in the box."""
        M, b = _affine_map(self.system)
        out = []
        for k, j in enumerate(self.system.model.movable_joints):
            row = M[k]
            if not np.any(row) or not (np.isfinite(j.lower) or np.isfinite(j.upper)):
                continue
            lo_u = b[k] + np.sum(np.minimum(row * self.lower, row * self.upper))
            hi_u = b[k] + np.sum(np.maximum(row * self.lower, row * self.upper))
            if lo_u >= j.lower - 1e-9 and hi_u <= j.upper + 1e-9:
                continue
            out.append((row, float(b[k]), float(j.lower), float(j.upper)))
        return out

    def _limit_distance(self, q: np.ndarray) -> np.ndarray:
        d = np.full(len(q), np.inf)
        for row, bk, lo, hi in self._limits:
            u = q @ row + bk
            d = np.minimum(d, np.minimum(u - lo, hi - u) / np.linalg.norm(row))
        return d

    def _check(self, q) -> np.ndarray:
        q = np.asarray(q, dtype=float)
        if q.ndim == 1 and q.shape[0] == self.dim:
            q = q[None]
        if q.ndim != 2 or q.shape[1] != self.dim:
            raise ValueError(f"q must have shape (B, {self.dim}), got {np.shape(q)}")
        if not np.all(np.isfinite(q)):
            raise ValueError("q has non-finite entries")
        return q

    def _raw(self, q: np.ndarray) -> np.ndarray:
        """(B, D) inside the limits -> (B, M) component values."""
        self.n_evals += len(q)
        out = np.empty((len(q), self.n_components))
        if len(q) == 0:
            return out
        if len(self.G):
            out[:, :-1] = self.checker.obstacle_separation(q, self.G, cull=False) / self.L_obstacle
        s = self._self_sep(q)
        lim = self._limit_distance(q)
        with np.errstate(invalid="ignore"):
            s = np.where(np.isfinite(s), s / self.L_self, np.minimum(lim, 0.0))
        out[:, -1] = np.minimum(s, lim)
        return out

    def _self_sep(self, q: np.ndarray) -> np.ndarray:
        # positive values must be true lower bounds: never the culled (upper-bound) variant
        if self._self_cull_arg is None:
            import inspect

            self._self_cull_arg = "cull" in inspect.signature(self.checker.self_separation).parameters
        if self._self_cull_arg:
            return self.checker.self_separation(q, cull=False)
        return self.checker.self_separation(q)

    def _values(self, q: np.ndarray) -> np.ndarray:
        qc = np.clip(q, self.lower, self.upper)
        outside = np.linalg.norm(q - qc, axis=1)
        return self._raw(qc) - outside[:, None]

    # ------------------------------------------------------------------ protocol
    def __call__(self, q) -> np.ndarray:
        """(B, D) -> (B,) certified signed distance (min over components)."""
        q = self._check(q)
        return self._values(q).min(axis=1)

    def components(self, q) -> tuple[np.ndarray, np.ndarray]:
        """(B, D) -> ((B, M), (B, M, D)): per-component values and central-difference
        gradients (one batched evaluation of the B (1 + 2D) points)."""
        q = self._check(q)
        B, D = q.shape
        h = self.fd_step
        qc = np.clip(q, self.lower, self.upper)
        plus = np.minimum(qc[:, None, :] + h * np.eye(D), self.upper)  # (B, D, D)
        minus = np.maximum(qc[:, None, :] - h * np.eye(D), self.lower)
        pts = np.concatenate([q, plus.reshape(-1, D), minus.reshape(-1, D)])
        v = self._values(pts)
        Mc = v.shape[1]
        val = v[:B]
        vp = v[B : B + B * D].reshape(B, D, Mc)
        vm = v[B + B * D :].reshape(B, D, Mc)
        step = (plus - minus)[:, np.arange(D), np.arange(D)]  # (B, D)
        step = np.where(step > 0, step, 1.0)
        grad = (vp - vm) / step[:, :, None]  # (B, D, M)
        grad = np.where(np.isfinite(grad), grad, 0.0)
        return val, np.transpose(grad, (0, 2, 1))

    def value_and_grad(self, q) -> tuple[np.ndarray, np.ndarray]:
        """(B, D) -> ((B,), (B, D)): min over components and the minimiser's gradient."""
        val, grad = self.components(q)
        k = np.argmin(val, axis=1)
        rows = np.arange(len(val))
        return val[rows, k], grad[rows, k]
