"""Plan one query with PBRM, PBRM*, PRM or PRM* in a world read from JSON.

Example::

    nscdf plan --system sc3 --world world.json --start=-1,0.5,0.5 --goal=1,-0.5,0.5 \\
        --planner pbrm_star --json

(write ``--start=...`` when the first value is negative, or argparse reads it as an option).

Field (PBRM/PBRM*): ``--field learned`` loads the trained networks through
``nscdf.learn.load_world_field(system_id, world, models_dir)`` (default models directory
``results/<system>/models``); ``--field clearance`` uses the certified
:class:`~nscdf.plan.clearance_field.ClearanceField`. Without ``--field``: learned if models
exist in the models directory and the loader is available, else clearance; the output says
which (``"field"``). ``--roadmap FILE.npz``: load the PBRM roadmap from FILE if it exists,
else build it and save it there. The returned path is re-checked by the exact python-fcl
checker at the OMPL adapters' resolution (``fcl_collision_free``). ``--pbrm KEY=VALUE``
(repeatable) sets any other :class:`~nscdf.plan.api.PlannerSettings` field, typed as in a
Hydra override, e.g. ``--pbrm hybrid_vertices=0 --pbrm lazy_links=false``; for its one
query the field is not folded (``fold_field`` is false unless ``--pbrm fold_field=true``).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from nscdf.plan.api import CHECKERS, PLANNERS, PlannerSettings, make_planner
from nscdf.plan.ompl_adapters import DEFAULT_RESOLUTION
from nscdf.plan.roadmap import Roadmap
from nscdf.systems import get
from nscdf.world import World

FIELDS = ("clearance", "learned")
#: how a learned field applies its networks' margins (nscdf.learn.world_field.MARGINS,
#: named here without importing torch), the default first
MARGINS = ("max", "each")


def _vector(text: str, what: str) -> np.ndarray:
    try:
        return np.array([float(v) for v in text.split(",")], dtype=float)
    except ValueError:
        raise ValueError(f"{what}: expected comma-separated numbers, got {text!r}") from None


def default_models_dir(system_id: str) -> Path:
    """``results/<id>/models``, the train stage's output; for a system with a proxy (arm6)
    the proxy's, whose field it plans with."""
    return Path("results") / (get(system_id).proxy or system_id) / "models"


def _has_models(models_dir: Path) -> bool:
    return models_dir.is_dir() and any(models_dir.glob("*.safetensors"))


def load_field(kind: str | None, system, world: World, models_dir: str | Path | None = None,
               margins: str = "max"):
    """The distance field ``kind`` (``"clearance"``, ``"learned"`` or None = auto).

    A learned field applies the larger of its networks' margins to every component
    (``margins="max"``, the default) or each network's own (``"each"``: larger balls where
    the network with the smaller margin is nearest, self-collision here; see
    :func:`nscdf.learn.world_field.load_world_field`).

    For a system with a proxy (arm6: ws) the field is the proxy's, in the proxy's world with
    the same obstacles (learned: the proxy's models, by default ``results/<proxy>/models``),
    and the PBRM planners plan through it (:mod:`nscdf.plan.wrist`).

    Returns:
        ``(field, name)``; the name of a proxy's field says whose, e.g. ``"learned (ws)"``.

    Raises:
        ValueError: ``learned`` requested but the models or ``nscdf.learn.load_world_field``
            are unavailable (with the command that produces them).
    """
    if system.proxy is not None:  # a field of the proxy: hybrid planning (nscdf.plan.wrist)
        from nscdf.plan.wrist import proxy_world

        proxy = get(system.proxy)
        field, name = load_field(kind, proxy, proxy_world(system, world), models_dir, margins)
        return field, f"{name} ({proxy.id})"
    models = Path(models_dir) if models_dir is not None else default_models_dir(system.id)
    if kind not in (None, *FIELDS):
        raise ValueError(f"unknown field {kind!r}; valid: {', '.join(FIELDS)}")
    if margins not in MARGINS:
        raise ValueError(f"unknown margins {margins!r}; valid: {', '.join(MARGINS)}")
    loader = None
    if kind != "clearance":  # importing nscdf.learn pulls in torch: only when needed
        try:
            from nscdf import learn

            loader = getattr(learn, "load_world_field", None)
        except ImportError:
            loader = None
    if kind is None:
        kind = "learned" if (loader is not None and _has_models(models)) else "clearance"
    if kind == "clearance":
        from nscdf.plan.clearance_field import ClearanceField

        return ClearanceField(system, world), "clearance"
    if loader is None or not _has_models(models):
        why = "nscdf.learn.load_world_field is not available" if loader is None else "no *.safetensors"
        raise ValueError(
            f"learned models not found in {models} ({why}); run `dvc repro` (the train stage "
            f"for {system.id} writes results/{system.id}/models) first, or use --field clearance"
        )
    return loader(system.id, world, models, margins=margins), "learned"


def planner_option(text: str) -> tuple[str, object]:
    """``KEY=VALUE`` of ``--pbrm`` (``nscdf plan`` and ``nscdf bench plan``), the value typed
    as in a Hydra override (``0.1``, ``true``, ``fastest``); the key is checked against
    :class:`~nscdf.plan.api.PlannerSettings` by the caller."""
    from omegaconf import OmegaConf
    from omegaconf.errors import OmegaConfBaseException

    key, sep, _ = text.partition("=")
    key = key.strip()
    if not sep or not key or "." in key:
        raise argparse.ArgumentTypeError(f"expected KEY=VALUE (a PlannerSettings field), got {text!r}")
    try:
        return key, OmegaConf.to_container(OmegaConf.from_dotlist([text.strip()]))[key]
    except OmegaConfBaseException as exc:  # e.g. a malformed interpolation
        raise argparse.ArgumentTypeError(f"{text!r}: {exc}") from None


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--system", required=True, help="system id (sc3, sc4, mr, wd, arm6, ws)")
    p.add_argument("--world", required=True, type=Path, help="world JSON (World.to_json)")
    p.add_argument("--start", required=True, help="start, comma-separated planned coordinates")
    p.add_argument("--goal", required=True, help="goal, comma-separated planned coordinates")
    p.add_argument("--planner", default="pbrm_star", choices=sorted(PLANNERS))
    p.add_argument("--field", choices=FIELDS, default=None, help="PBRM field (default: auto)")
    p.add_argument("--margins", choices=MARGINS, default="max",
                   help="learned field: the larger margin for all networks (default) or each its own")
    p.add_argument("--models", type=Path, default=None, help="models dir (default results/<system>/models)")
    p.add_argument("--roadmap", type=Path, default=None, help="PBRM roadmap .npz: load if present, else build and save")
    p.add_argument("--balls", type=int, default=250, help="PBRM roadmap balls")
    p.add_argument("--prm-vertices", type=int, default=500, help="PRM roadmap vertices")
    p.add_argument("--prm-star-time", type=float, default=1.0, help="PRM* time budget (s)")
    p.add_argument("--checker", choices=sorted(CHECKERS), default="batched", help="OMPL validity checker")
    p.add_argument("--resolution", type=float, default=DEFAULT_RESOLUTION, help="motion-validation / re-check resolution")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--pbrm", type=planner_option, action="append", default=[], metavar="KEY=VALUE",
                   help="another PlannerSettings field, e.g. --pbrm hybrid_vertices=0; repeatable")
    p.add_argument("--json", action="store_true", help="print the result as JSON")


def run(args: argparse.Namespace) -> int:
    system = get(args.system)
    # one query does not pay for folding the field (about 1 s per network and obstacle)
    settings = PlannerSettings.with_options(  # a bad option fails before any work
        {"fold_field": False, **dict(args.pbrm)}, n_balls=args.balls, prm_vertices=args.prm_vertices,
        prm_star_time=args.prm_star_time, checker=args.checker, resolution=args.resolution,
        seed=args.seed)
    if not args.world.is_file():
        raise ValueError(f"world file {args.world} not found")
    world = World.load(args.world)
    system.check_world(world)
    start, goal = _vector(args.start, "start"), _vector(args.goal, "goal")
    field, field_name, roadmap = None, None, None
    if args.planner.startswith("pbrm"):
        field, field_name = load_field(args.field, system, world, args.models, args.margins)
        if args.roadmap is not None and args.roadmap.is_file():
            roadmap = Roadmap.load(args.roadmap)
    planner = make_planner(args.planner, system, world, field=field, roadmap=roadmap,
                           build=False, **vars(settings))
    planner.check_query(start, goal)  # a bad query fails before the offline build
    planner.build()
    if args.roadmap is not None and roadmap is None and planner.roadmap is not None:
        args.roadmap.parent.mkdir(parents=True, exist_ok=True)
        planner.save_roadmap(args.roadmap)
    res = planner.plan(start, goal)
    out = res.to_dict()
    out.update(
        system=system.id, label=planner.label, field=field_name,
        checker=None if field_name else args.checker, resolution=args.resolution,
        build_s=planner.build_info.get("build_s"), verify_ms=planner.last_verify_ms,
    )
    if args.json:
        print(json.dumps(out))
    else:
        status = "solved" if res.success else f"FAILED: {res.message}"
        print(f"{planner.label} on {system.id} (field: {field_name or '-'}): {status}")
        if res.success:
            print(f"  length {res.length:.4f}  time {res.time_ms:.2f} ms  waypoints {len(res.path)}  "
                  f"exact re-check: {'free' if res.fcl_collision_free else 'COLLISION'}")
            print("  phases: " + ", ".join(f"{k} {v:.2f} ms" for k, v in res.phases_ms.items()))
        print(f"  offline build {out['build_s']:.2f} s")
    return 0 if res.success else 1
