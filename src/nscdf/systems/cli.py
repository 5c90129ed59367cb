"""List the registered systems with their joints, limits and obstacle family."""

from __future__ import annotations

import argparse
import json

import numpy as np

from nscdf.systems.registry import get, names


def summary(system_id: str) -> dict:
    """JSON-ready description of one system (joint limits, link geometry summary)."""
    s = get(system_id)
    m = s.model
    links = {}
    for p in m.primitives:
        links.setdefault(p.link, []).append({"name": p.name, "kind": p.kind, "size": list(p.size)})
    return {
        "id": s.id,
        "description": s.description,
        "dof": s.dof,
        "joints": [
            {"name": n, "lower": float(lo), "upper": float(hi)}
            for n, lo, hi in zip(s.joint_names, s.lower, s.upper)
        ],
        "family": s.family,
        "geometry_vector": list(__import__("nscdf.world", fromlist=["FAMILIES"]).FAMILIES[s.family]),
        "obstacle_ranges": s.obstacle_ranges,
        "urdf": s.urdf_path.name,
        "srdf": s.srdf_path.name,
        "urdf_joints": [j.name for j in m.movable_joints],
        "collision_links": links,
        "n_primitives": len(m.primitives),
        "self_collision_pairs": [list(p) for p in m.self_collision_pairs()],
        "c_space_diagonal": float(np.linalg.norm(s.upper - s.lower)),
    }


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--json", action="store_true", help="print JSON")


def run(args: argparse.Namespace) -> int:
    data = [summary(n) for n in names()]
    if args.json:
        print(json.dumps(data, indent=2))
        return 0
    for d in data:
        joints = ", ".join(f"{j['name']} [{j['lower']:.3g}, {j['upper']:.3g}]" for j in d["joints"])
        print(f"{d['id']:5s} D={d['dof']} family={d['family']:6s} {joints}")
        print(f"      {d['description']}")
    return 0
