"""Matplotlib drawings of a system's collision geometry and a world's obstacles."""

from __future__ import annotations

import numpy as np
from matplotlib.axes import Axes
from mpl_toolkits.mplot3d.art3d import Poly3DCollection

from nscdf.systems.registry import System
from nscdf.world import World

__all__ = ["draw_configuration", "draw_world"]

_BOX_FACES = [[0, 1, 3, 2], [4, 5, 7, 6], [0, 1, 5, 4], [2, 3, 7, 6], [0, 2, 6, 4], [1, 3, 7, 5]]


def _box(ax: Axes, T: np.ndarray, size, color, alpha: float) -> None:
    h = np.asarray(size) / 2
    corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * h
    w = corners @ T[:3, :3].T + T[:3, 3]
    ax.add_collection3d(Poly3DCollection([w[f] for f in _BOX_FACES], facecolor=color, edgecolor="k", linewidths=0.2, alpha=alpha))


def _cylinder(ax: Axes, T: np.ndarray, r: float, length: float, color, alpha: float) -> None:
    t = np.linspace(0, 2 * np.pi, 24)
    z = np.array([-length / 2, length / 2])
    tt, zz = np.meshgrid(t, z)
    pts = np.stack([r * np.cos(tt), r * np.sin(tt), zz], axis=-1) @ T[:3, :3].T + T[:3, 3]
    ax.plot_surface(pts[..., 0], pts[..., 1], pts[..., 2], color=color, alpha=alpha, linewidth=0)


def _sphere(ax: Axes, c, r: float, color, alpha: float) -> None:
    u, v = np.meshgrid(np.linspace(0, 2 * np.pi, 20), np.linspace(0, np.pi, 12))
    ax.plot_surface(c[0] + r * np.cos(u) * np.sin(v), c[1] + r * np.sin(u) * np.sin(v), c[2] + r * np.cos(v),
                    color=color, alpha=alpha, linewidth=0)


def draw_configuration(ax: Axes, system: System, q: np.ndarray, world: World | None = None,
                       color="tab:blue", alpha: float = 0.5, skip_links: set[str] = frozenset()) -> None:
    """Draw every collision primitive of ``system`` at configuration ``q`` (D,); the tool in
    red; links in ``skip_links`` are left out (e.g. fixed bases already drawn)."""
    T = system.fk(np.asarray(q)[None], world)[0]
    m = system.model
    for p in m.primitives:
        if p.link in skip_links:
            continue
        P = T[m.link_index[p.link]] @ p.origin
        c = "tab:red" if p.link == "tool" else color
        if p.kind == "box":
            _box(ax, P, p.size, c, alpha)
        elif p.kind == "cylinder":
            _cylinder(ax, P, p.size[0], p.size[1], c, alpha)
        else:
            _sphere(ax, P[:3, 3], p.size[0], c, alpha)


def draw_world(ax: Axes, world: World, color="0.5", alpha: float = 0.35) -> None:
    """Draw a world's spheres and boxes (offset obstacles are drawn with the robot)."""
    for o in world.obstacles:
        g = np.asarray(o.g)
        if o.family == "sphere":
            _sphere(ax, g[:3], g[3], color, alpha)
        elif o.family == "box":
            T = np.eye(4)
            T[:3, 3] = g[:3]
            _box(ax, T, g[3:6], color, alpha)
