"""The ``systems`` stage: a picture and a JSON summary of every robot system."""

from __future__ import annotations

import logging
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from nscdf.io import atomic_write_json
from nscdf.report.draw import draw_configuration, draw_world
from nscdf.systems.cli import summary
from nscdf.systems.registry import get
from nscdf.world import Obstacle, World

log = logging.getLogger(__name__)
_COLORS = ["tab:blue", "tab:green", "tab:orange", "tab:purple", "tab:cyan"]


def render_system(system_id: str, out_png: Path, n_configs: int, n_obstacles: int, seed: int,
                  obstacle_ranges: dict | None = None) -> dict:
    """Draw ``n_configs`` random free configurations of a system in a random world."""
    s = get(system_id)
    rng = np.random.default_rng(seed)
    k = 1 if s.family == "offset" else n_obstacles
    world = World(s.id, [Obstacle(s.family, g) for g in s.sample_obstacles(k, rng, obstacle_ranges)])
    q = s.sample_free(n_configs, world, rng)
    fig = plt.figure(figsize=(6, 6))
    ax = fig.add_subplot(projection="3d")
    draw_world(ax, world)
    from nscdf.collision import BatchedChecker

    fixed = BatchedChecker(s)._fixed  # links whose pose never changes: draw them once
    base_links = set(s.model.links) - fixed
    draw_configuration(ax, s, q[0], world, color="0.35", alpha=0.6, skip_links=base_links)
    for i, qi in enumerate(q):
        draw_configuration(ax, s, qi, world, color=_COLORS[i % len(_COLORS)], alpha=0.45, skip_links=fixed)
    x0, x1 = (-0.6, 0.6) if s.family != "offset" else (-0.6, s.world_offset(world) + 0.6)
    ax.set_xlim(x0, x1)
    ax.set_ylim(-0.6, 0.6)
    ax.set_zlim(0, 0.8)
    ax.set_box_aspect((x1 - x0, 1.2, 0.8))
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_zlabel("z [m]")
    ax.set_title(f"{s.id}: {n_configs} free configurations, {len(world.obstacles)} obstacle(s)", fontsize=9)
    out_png.parent.mkdir(parents=True, exist_ok=True)
    tmp = out_png.with_name(f".{out_png.name}.tmp.png")
    fig.savefig(tmp, dpi=110)
    plt.close(fig)
    tmp.replace(out_png)
    return {"world": world.to_dict(), "configurations": q.tolist()}


def run_systems_stage(system_ids: list[str], out_dir: Path, n_configs: int, n_obstacles: int, seed: int,
                      obstacle_ranges: dict[str, dict] | None = None) -> None:
    """Write ``<out_dir>/<id>.png`` for each system and ``<out_dir>/systems.json``."""
    out_dir = Path(out_dir)
    data = {}
    for i, sid in enumerate(system_ids):
        log.info("drawing %s", sid)
        drawn = render_system(sid, out_dir / f"{sid}.png", n_configs, n_obstacles, seed + i,
                              (obstacle_ranges or {}).get(sid))
        data[sid] = {**summary(sid), "drawn": drawn}
    atomic_write_json(out_dir / "systems.json", data)
