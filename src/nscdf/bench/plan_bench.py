"""Benchmark PBRM, PBRM*, PRM and PRM* on the same seeded worlds and queries (paper App. D).

For every world (:func:`nscdf.bench.worlds.make_worlds`) and its queries
(:func:`~nscdf.bench.worlds.make_queries`: free pairs no straight free segment connects),
every planner configuration is built offline once per world and answers every query.
Configurations (labels): ``pbrm``, ``pbrm_star``, ``pbrm_star_shortcut`` (one field, one
roadmap per world), and ``prm_<checker>``, ``prm_star_<checker>`` for each selected OMPL
validity checker (``fcl``, ``batched``, ``fastest``).
Every path is re-checked by the exact python-fcl checker at the OMPL adapters' motion
resolution (``fcl_collision_free``).

Per configuration: median and p95 query time, success rate, mean length over the queries
EVERY configuration solved (``mean_length_common``) and over its own successes
(``mean_length_own``), the rate of returned paths the exact checker rejects, and the
offline build time (mean over worlds). PRM* spends its whole budget on every query.
Against each OMPL baseline of the run, on the same queries (:func:`paired_ratios`): the
ratio of median times with a bootstrap interval and the ratio of mean lengths; and the
benchmark's targets (:data:`TARGETS`, :func:`targets`) with the measured value of each.

With ``mcap_dir`` one MCAP file per configuration, ``<mcap_dir>/<label>.mcap``
(the DVC stage passes ``results/<system>/runs``): ``/world`` once per world, ``/query``
once per query (``planner`` = the label).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from nscdf.bench.worlds import SETTINGS, make_queries, make_worlds
from nscdf.collision import ExactChecker
from nscdf.plan.api import CHECKERS, PLANNERS, SYSTEM_DEFAULTS, Planner, PlannerSettings
from nscdf.plan.cli import MARGINS, planner_option
from nscdf.plan.ompl_adapters import DEFAULT_RESOLUTION
from nscdf.plan.roadmap import Roadmap
from nscdf.systems import get

__all__ = ["TARGETS", "format_table", "paired_ratios", "run_plan_benchmark", "targets"]

_OMPL = ("prm", "prm_star")

#: the planning benchmark's targets (issue 4, 2-core machine): name, value compared, and
#: threshold; evaluated on every run by :func:`targets`
TARGETS = (
    ("pbrm_median_ms", "median query time of PBRM [ms]", "<=", 0.3),
    ("pbrm_star_median_ms", "median query time of PBRM* [ms]", "<=", 1.5),
    ("pbrm_star_vs_prm_fcl", "median PRM (fcl) / median PBRM*", ">=", 50.0),
    ("pbrm_star_vs_prm_fastest", "median PRM (fastest) / median PBRM*", ">=", 5.0),
    ("pbrm_star_length_vs_prm_star_fcl", "mean length PBRM* / PRM* (fcl), queries both solved",
     "<=", 1.02),
    ("pbrm_star_length_vs_prm_star_fastest",
     "mean length PBRM* / PRM* (fastest: more samples in its 1 s), queries both solved", "<=", 1.02),
    ("success_vs_prm", "lowest success rate of PBRM and PBRM* minus PRM's (fcl, else any)",
     ">=", 0.0),
    ("exact_rejects", "rate of PBRM and PBRM* paths python-fcl rejects", "<=", 0.0),
)


def _configs(planners, checkers) -> list[tuple[str, str | None]]:
    out = []
    for p in planners:
        if p not in PLANNERS:
            raise ValueError(f"unknown planner {p!r}; valid: {', '.join(PLANNERS)}")
        if p in _OMPL:
            out.extend((p, c) for c in checkers)
        else:
            out.append((p, None))
    for c in checkers:
        if c not in CHECKERS:
            raise ValueError(f"unknown checker {c!r}; valid: {', '.join(CHECKERS)}")
    return out


def _label(planner: str, checker: str | None) -> str:
    return planner if checker is None else f"{planner}_{checker}"


def run_plan_benchmark(
    system_id: str,
    n_worlds: int = 10,
    n_queries: int = 10,
    setting: str = "paper",
    planners=("pbrm", "pbrm_star", "prm", "prm_star"),
    checkers=("fcl", "batched"),
    prm_star_time: float = 1.0,
    n_balls: int = 250,
    prm_vertices: int = 500,
    k_neighbors: int = 10,
    field: str = "clearance",
    models_dir: str | Path | None = None,
    seed: int = 0,
    n_obstacles: int = 5,
    resolution: float = DEFAULT_RESOLUTION,
    mcap_dir: str | Path | None = None,
    metadata_params: dict | None = None,
    roadmap_dir: str | Path | None = None,
    planner_options: dict | None = None,
    warm_repeats: int = 0,
    field_margins: str = "max",
) -> dict:
    """Run the benchmark; returns a JSON-ready dict ``{"config", "summary", "queries"}``.

    Args:
        system_id: system id.
        n_worlds, n_queries: worlds and queries per world (paper: 10 x 10).
        setting: ``"paper"`` or ``"cluttered"`` (see :mod:`nscdf.bench.worlds`).
        planners: subset of :data:`nscdf.plan.api.PLANNERS`.
        checkers: OMPL validity checkers, each run as its own configuration.
        prm_star_time: PRM* budget per query (s; paper 1).
        n_balls, prm_vertices, k_neighbors: roadmap sizes and online neighbours.
        field: PBRM field, ``"clearance"`` or ``"learned"`` (``models_dir``).
        field_margins: how the learned field applies its networks' margins (``"max"``:
            the larger for all; ``"each"``: each its own; :func:`nscdf.plan.cli.load_field`).
        seed: seeds worlds, queries, roadmaps and OMPL.
        n_obstacles: obstacles per world in the cluttered setting.
        resolution: OMPL motion validation and exact path re-check (planned units).
        mcap_dir: if given, write ``<mcap_dir>/<label>.mcap`` per configuration.
        metadata_params: parameters hashed into the MCAP ``run`` record (default: the
            arguments of this call).
        roadmap_dir: prebuilt PBRM roadmaps ``world_<i>.npz`` (the ``roadmap`` stage, see
            :func:`build_roadmaps`); their recorded build times are reported. Built here
            when absent.
        planner_options: further :class:`~nscdf.plan.api.PlannerSettings` fields (hybrid
            connections, RRT budgets, bridges, repairs), e.g. params.yaml's
            ``benchmark.pbrm``; an unknown name is a ``ValueError``.
        warm_repeats: if > 0, every query is answered that many more times right after its
            timed answer, back to back (the planner's own timed part only: no input check
            and no exact re-check in between), and the fastest of them is kept as
            ``time_warm_ms``: the query's latency with its code and data in the caches.
            The timed answer (``time_ms``, the targets) follows the exact re-check of the
            previous path, about 8 ms of other work, after which this machine's caches no
            longer hold the planner's working set.

    ``summary[label]``: ``n_queries``, ``success_rate``, ``median_ms``, ``p95_ms``,
    ``mean_length_common`` (over the ``n_common`` queries every configuration solved),
    ``mean_length_own``, ``exact_reject_rate`` (of successful paths), ``build_s_mean``,
    ``build_s_total``, ``phase_median_ms`` (median time of each phase of the planner's
    ``PlanResult.phases_ms``, e.g. PBRM's connect / search / optimize / shortcut), and with
    ``warm_repeats`` ``median_warm_ms`` (median over the queries of ``time_warm_ms``).
    """
    if not (isinstance(warm_repeats, int) and warm_repeats >= 0):
        raise ValueError(f"warm_repeats must be a non-negative integer, got {warm_repeats!r}")
    from nscdf.plan.cli import load_field

    system = get(system_id)
    configs = _configs(planners, checkers)
    if not configs:
        raise ValueError("no planner configuration selected")
    rng = np.random.default_rng(seed)
    worlds = make_worlds(system, n_worlds, setting, rng, n_obstacles=n_obstacles)
    exact = ExactChecker(system)
    params = {
        "system": system_id, "n_worlds": n_worlds, "n_queries": n_queries, "setting": setting,
        "planners": list(planners), "checkers": list(checkers), "prm_star_time": prm_star_time,
        "n_balls": n_balls, "prm_vertices": prm_vertices, "k_neighbors": k_neighbors,
        "field": field, "seed": seed, "n_obstacles": n_obstacles, "resolution": resolution,
        "planner_options": dict(planner_options or {}), "warm_repeats": warm_repeats,
        "field_margins": field_margins,
    }
    # a bad option fails before any work; the settings the system decides are recorded
    resolved = PlannerSettings.with_options(planner_options).for_system(system_id)
    params["system_settings"] = {k: getattr(resolved, k) for k in SYSTEM_DEFAULTS}
    writers = {}
    if mcap_dir is not None:
        from nscdf.bench.log import RunLogWriter, run_metadata

        meta = run_metadata(metadata_params or params)
        for p, c in configs:
            lab = _label(p, c)
            writers[lab] = RunLogWriter(Path(mcap_dir) / f"{lab}.mcap", meta).open()
    rows: list[dict] = []
    builds: dict[str, list[float]] = {_label(p, c): [] for p, c in configs}
    field_name = None
    try:
        for wi, world in enumerate(worlds):
            queries = make_queries(system, world, n_queries, rng, checker=exact, resolution=resolution,
                                   min_queries=1)  # a nearly empty world gives fewer
            for w in writers.values():
                w.write_world(world, world_id=wi)
            fobj = None
            roadmap = None  # PBRM and PBRM* share one roadmap per world
            if roadmap_dir is not None and any(p.startswith("pbrm") for p, _ in configs):
                roadmap = load_world_roadmap(Path(roadmap_dir), wi, world, field_margins)
            for p, c in configs:
                lab = _label(p, c)
                if p.startswith("pbrm") and fobj is None:
                    fobj, field_name = load_field(field, system, world, models_dir, field_margins)
                settings = PlannerSettings.with_options(
                    planner_options, n_balls=n_balls, prm_vertices=prm_vertices,
                    k_neighbors=k_neighbors, prm_star_time=prm_star_time, resolution=resolution,
                    checker=c or "batched", seed=seed + wi,
                )
                shared = p.startswith("pbrm") and roadmap is not None
                planner = Planner(p, system, world, field=fobj if p.startswith("pbrm") else None,
                                  roadmap=roadmap if p.startswith("pbrm") else None, settings=settings)
                if p.startswith("pbrm"):
                    # a shared roadmap costs its build once: report the original build time
                    # and the world's field fold (PlannerSettings.fold_field)
                    builds[lab].append(roadmap.stats["time_total_s"] + getattr(fobj, "fold_seconds", 0.0)
                                       if shared else planner.build_info["build_s"])
                    roadmap = planner.roadmap
                else:
                    builds[lab].append(planner.build_info["build_s"])
                for qi, (a, b) in enumerate(queries):
                    res = planner.plan(a, b)
                    warm = {"time_warm_ms": _warm_time(planner, a, b, warm_repeats)} if warm_repeats else {}
                    rows.append({
                        "world_id": wi, "query_id": qi, "label": lab, "success": bool(res.success),
                        "time_ms": float(res.time_ms),
                        "length": float(res.length) if res.success else None,
                        "fcl_collision_free": res.fcl_collision_free,
                        "n_collision_checks": int(res.n_collision_checks), "message": res.message,
                        "phases_ms": {k: float(v) for k, v in res.phases_ms.items()},
                        **warm,
                    })
                    if lab in writers:
                        writers[lab].write_result(res, world_id=wi, query_id=qi, system=system.id,
                                                  start=a, goal=b, planner=lab)
    except BaseException:
        for w in writers.values():
            w.abort()
        raise
    for w in writers.values():
        w.close()
    summary = _summarise(rows, builds)
    ratios = paired_ratios(rows, seed=seed)
    return {
        "config": {**params, "field": field_name or field,
                   "labels": [_label(p, c) for p, c in configs],
                   "mcap_files": {k: str(w.path) for k, w in writers.items()}},
        "summary": summary,
        "ratios": ratios,
        "targets": targets(summary, ratios),
        "queries": rows,
    }


def _warm_time(planner: Planner, start: np.ndarray, goal: np.ndarray, repeats: int) -> float:
    """Fastest of ``repeats`` back-to-back answers of a query (ms; the planner's timed part,
    as ``PlanResult.time_ms``); NaN if the planner rejects the query's ends."""
    best = float("inf")
    for _ in range(repeats):
        try:
            best = min(best, float(planner._backend.plan(start, goal).time_ms))
        except ValueError:
            return float("nan")
    return best


def load_world_roadmap(roadmap_dir: Path, world_id: int, world, field_margins: str | None = None) -> Roadmap:
    """Roadmap ``world_<id>.npz`` of :func:`build_roadmaps`, checked against its world and,
    if given, the field's margins (a roadmap recorded with others is an error)."""
    path = roadmap_dir / f"world_{world_id:03d}.npz"
    if not path.is_file():
        raise FileNotFoundError(f"roadmap {path} not found; run the `roadmap` stage first")
    rm = Roadmap.load(path)
    saved = rm.stats.get("world")
    if saved is not None and saved != world.to_dict():
        raise ValueError(f"roadmap {path} was built for another world (seed or settings changed)")
    built = rm.stats.get("field_margins")
    if field_margins is not None and built is not None and built != field_margins:
        raise ValueError(f"roadmap {path} was built with field_margins={built!r}, not "
                         f"{field_margins!r}; rebuild it (the `roadmap` stage)")
    return rm


def build_roadmaps(system_id: str, n_worlds: int, setting: str, seed: int, n_balls: int,
                   field: str, models_dir: str | Path | None, out_dir: str | Path,
                   n_obstacles: int = 5, planner_options: dict | None = None,
                   field_margins: str = "max") -> dict:
    """The ``roadmap`` stage: one PBRM roadmap per benchmark world (same worlds as
    :func:`run_plan_benchmark` with the same seed), saved as ``world_<i>.npz``;
    ``planner_options`` as in :func:`run_plan_benchmark` (the offline ones, hybrid vertices
    and bridges, shape the roadmap), ``field_margins`` too (recorded in each roadmap)."""
    from nscdf.io import atomic_write_json
    from nscdf.plan.cli import load_field

    system = get(system_id)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    worlds = make_worlds(system, n_worlds, setting, rng, n_obstacles=n_obstacles)
    stats = []
    for wi, world in enumerate(worlds):
        fobj, field_name = load_field(field, system, world, models_dir, field_margins)
        # the roadmap is grown with the dense field; folding it is the benchmark's query set-up
        settings = PlannerSettings.with_options({**(planner_options or {}), "fold_field": False},
                                                n_balls=n_balls, seed=seed + wi)
        planner = Planner("pbrm", system, world, field=fobj, settings=settings)
        rm = planner.roadmap
        rm.stats["world"] = world.to_dict()
        rm.stats["field"] = field_name
        rm.stats["field_margins"] = field_margins
        tmp = out / f".world_{wi:03d}.tmp.npz"
        rm.save(tmp)
        tmp.replace(out / f"world_{wi:03d}.npz")
        stats.append({"world_id": wi, "field": field_name, "n_balls": len(rm.radii),
                      "n_edges": len(rm.edges), "build_s": float(rm.stats.get("time_total_s", 0.0)),
                      "mean_radius": float(np.mean(rm.radii))})
    summary = {"system": system_id, "setting": setting, "worlds": stats}
    atomic_write_json(out / "roadmaps.json", summary)
    return summary


def _summarise(rows: list[dict], builds: dict[str, list[float]]) -> dict:
    labels = list(builds)
    solved: dict[tuple, set] = {}
    for r in rows:
        if r["success"]:
            solved.setdefault((r["world_id"], r["query_id"]), set()).add(r["label"])
    common = {k for k, v in solved.items() if v >= set(labels)}
    out = {}
    for lab in labels:
        rs = [r for r in rows if r["label"] == lab]
        t = np.array([r["time_ms"] for r in rs])
        ok = [r for r in rs if r["success"]]
        own = [r["length"] for r in ok]
        com = [r["length"] for r in ok if (r["world_id"], r["query_id"]) in common]
        rejected = sum(1 for r in ok if r["fcl_collision_free"] is False)
        phases: dict[str, list[float]] = {}
        for r in rs:
            for k, v in r.get("phases_ms", {}).items():
                phases.setdefault(k, []).append(v)
        out[lab] = {
            "n_queries": len(rs),
            "success_rate": len(ok) / len(rs) if rs else float("nan"),
            "median_ms": float(np.median(t)) if len(t) else float("nan"),
            "p95_ms": float(np.percentile(t, 95)) if len(t) else float("nan"),
            "mean_length_common": float(np.mean(com)) if com else None,
            "n_common": len(common),
            "mean_length_own": float(np.mean(own)) if own else None,
            "exact_reject_rate": rejected / len(ok) if ok else 0.0,
            "build_s_mean": float(np.mean(builds[lab])) if builds[lab] else 0.0,
            "build_s_total": float(np.sum(builds[lab])),
            "phase_median_ms": {k: float(np.median(v)) for k, v in phases.items()},
        }
        warm = [r["time_warm_ms"] for r in rs if "time_warm_ms" in r]
        if warm:
            out[lab]["median_warm_ms"] = float(np.nanmedian(warm)) if np.isfinite(warm).any() else float("nan")
    return out


def paired_ratios(rows: list[dict], n_boot: int = 2000, seed: int = 0) -> dict[str, dict]:
    """Each PBRM planner against each OMPL baseline of the same run, on the same queries.

    Keyed ``"<planner>_vs_<baseline>"`` (e.g. ``pbrm_star_vs_prm_fcl``), per pair:
    ``time_ratio`` = median baseline time / median planner time over the queries both
    answered (solved or not: a failure's time counts, as in ``median_ms``), with a 95 %
    percentile-bootstrap interval (``time_ratio_ci95``; the queries resampled with
    replacement, both planners' times of a query kept together, ``n_boot`` resamples from
    ``seed``), and ``length_ratio`` = mean planner length / mean baseline length over the
    ``n_solved`` queries both solved (None if none).
    """
    by: dict[str, dict[tuple, dict]] = {}
    for r in rows:
        by.setdefault(r["label"], {})[(r["world_id"], r["query_id"])] = r
    mine = [lab for lab in by if lab.startswith("pbrm")]
    base = [lab for lab in by if lab.split("_")[0] == "prm"]
    rng = np.random.default_rng(seed)
    out = {}
    for a in mine:
        for b in base:
            keys = sorted(set(by[a]) & set(by[b]))
            if not keys:
                continue
            ta = np.array([by[a][k]["time_ms"] for k in keys])
            tb = np.array([by[b][k]["time_ms"] for k in keys])
            idx = rng.integers(0, len(keys), size=(n_boot, len(keys)))
            boot = np.median(tb[idx], axis=1) / np.median(ta[idx], axis=1)
            lo, hi = np.percentile(boot, [2.5, 97.5])
            both = [k for k in keys if by[a][k]["success"] and by[b][k]["success"]]
            la = [by[a][k]["length"] for k in both]
            lb = [by[b][k]["length"] for k in both]
            out[f"{a}_vs_{b}"] = {
                "planner": a, "baseline": b, "n_queries": len(keys),
                "time_ratio": float(np.median(tb) / np.median(ta)),
                "time_ratio_ci95": [float(lo), float(hi)],
                "n_solved": len(both),
                "length_ratio": float(np.mean(la) / np.mean(lb)) if both else None,
            }
    return out


def targets(summary: dict, ratios: dict[str, dict]) -> dict[str, dict]:
    """The :data:`TARGETS` of one run, keyed by name: ``what``, ``op``, ``threshold``, the
    measured ``value`` and ``met`` (None, both, when the run lacks the planners it needs:
    PBRM, PBRM*, PRM and PRM* with the ``fcl`` or ``fastest`` checker)."""
    pair = {(r["planner"], r["baseline"]): r for r in ratios.values()}

    def get(lab, key):
        return summary[lab][key] if lab in summary else None

    prm = "prm_fcl" if "prm_fcl" in summary else next(
        (lab for lab in summary if lab.split("_")[0] == "prm" and not lab.startswith("prm_star")), None)
    mine = [lab for lab in ("pbrm", "pbrm_star") if lab in summary]
    values = {
        "pbrm_median_ms": get("pbrm", "median_ms"),
        "pbrm_star_median_ms": get("pbrm_star", "median_ms"),
        "pbrm_star_vs_prm_fcl": pair.get(("pbrm_star", "prm_fcl"), {}).get("time_ratio"),
        "pbrm_star_vs_prm_fastest": pair.get(("pbrm_star", "prm_fastest"), {}).get("time_ratio"),
        "pbrm_star_length_vs_prm_star_fcl": pair.get(("pbrm_star", "prm_star_fcl"), {}).get("length_ratio"),
        "pbrm_star_length_vs_prm_star_fastest": pair.get(("pbrm_star", "prm_star_fastest"), {}).get(
            "length_ratio"),
        "success_vs_prm": (min(summary[lab]["success_rate"] for lab in mine) - summary[prm]["success_rate"]
                           if mine and prm else None),
        "exact_rejects": max(summary[lab]["exact_reject_rate"] for lab in mine) if mine else None,
    }
    out = {}
    for name, what, op, threshold in TARGETS:
        v = values[name]
        met = None if v is None else bool(v <= threshold if op == "<=" else v >= threshold)
        out[name] = {"what": what, "op": op, "threshold": threshold,
                     "value": None if v is None else float(v), "met": met}
    return out


def format_table(result: dict) -> str:
    """Plain-text summary table (times in ms, lengths in planned units)."""
    cols = ["planner", "success", "median ms", "p95 ms", "len common", "len own", "exact reject", "build s"]
    warm = any("median_warm_ms" in s for s in result["summary"].values())
    if warm:
        cols.insert(4, "warm ms")
    lines = []
    for lab, s in result["summary"].items():
        f = lambda v, fmt: "-" if v is None else format(v, fmt)
        row = [
            lab, f"{s['success_rate']:.0%}", f(s["median_ms"], ".2f"), f(s["p95_ms"], ".2f"),
            f(s["mean_length_common"], ".3f"), f(s["mean_length_own"], ".3f"),
            f"{s['exact_reject_rate']:.0%}", f(s["build_s_mean"], ".2f"),
        ]
        if warm:
            row.insert(4, f(s.get("median_warm_ms"), ".3f"))
        lines.append(row)
    widths = [max(len(c), *(len(r[i]) for r in lines)) for i, c in enumerate(cols)]
    fmt = lambda r: "  ".join(v.rjust(w) if i else v.ljust(w) for i, (v, w) in enumerate(zip(r, widths)))
    cfg = result["config"]
    head = (f"system {cfg['system']}, {cfg['n_worlds']} worlds x {cfg['n_queries']} queries "
            f"({cfg['setting']}), field {cfg['field']}, PRM* {cfg['prm_star_time']} s, "
            f"{cfg['n_balls']} balls, PRM {cfg['prm_vertices']} vertices; "
            f"common solved queries: {next(iter(result['summary'].values()))['n_common']}")
    text = [head, fmt(cols), fmt(["-" * w for w in widths]), *map(fmt, lines)]
    for r in result.get("ratios", {}).values():
        lo, hi = r["time_ratio_ci95"]
        ln = "-" if r["length_ratio"] is None else f"{r['length_ratio']:.3f}"
        text.append(f"{r['baseline']} / {r['planner']}: time {r['time_ratio']:.1f}x "
                    f"(95% CI {lo:.1f}-{hi:.1f}, {r['n_queries']} queries); length "
                    f"{r['planner']} / {r['baseline']} {ln} ({r['n_solved']} solved by both)")
    for name, t in result.get("targets", {}).items():
        v = "-" if t["value"] is None else f"{t['value']:.3g}"
        verdict = {True: "met", False: "MISSED", None: "not measured"}[t["met"]]
        text.append(f"target {name}: {v} {t['op']} {t['threshold']:g}: {verdict}")
    return "\n".join(text)


def _csv(text: str) -> list[str]:
    return [v.strip() for v in text.split(",") if v.strip()]


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--system", required=True)
    p.add_argument("--worlds", type=int, default=10)
    p.add_argument("--queries", type=int, default=10)
    p.add_argument("--setting", choices=SETTINGS, default="paper")
    p.add_argument("--obstacles", type=int, default=5, help="obstacles per world (cluttered)")
    p.add_argument("--planners", type=_csv, default=list(PLANNERS))
    p.add_argument("--checker", type=_csv, default=["fcl", "batched"], help="OMPL checkers, e.g. fcl,batched")
    p.add_argument("--prm-star-time", type=float, default=1.0)
    p.add_argument("--balls", type=int, default=250)
    p.add_argument("--prm-vertices", type=int, default=500)
    p.add_argument("--field", choices=("clearance", "learned"), default="clearance")
    p.add_argument("--models", type=Path, default=None)
    p.add_argument("--margins", choices=MARGINS, default="max",
                   help="learned field: the larger margin for all networks (default) or each its own")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--mcap-dir", type=Path, default=None, help="write <DIR>/<planner>.mcap")
    p.add_argument("--pbrm", type=planner_option, action="append", default=[], metavar="KEY=VALUE",
                   help="a PBRM setting of params.yaml's benchmark.pbrm (PlannerSettings), e.g. "
                        "--pbrm bridge_time=0 --pbrm rrt_time=0.05; repeatable")
    p.add_argument("--warm", type=int, default=0, metavar="N",
                   help="also answer every query N more times back to back and report the "
                        "fastest (median_warm_ms: latency with warm caches; PRM* spends its "
                        "budget each time)")
    p.add_argument("--json", action="store_true", help="print the full result as JSON")


def run(args: argparse.Namespace) -> int:
    t0 = time.perf_counter()
    res = run_plan_benchmark(
        args.system, n_worlds=args.worlds, n_queries=args.queries, setting=args.setting,
        planners=args.planners, checkers=args.checker, prm_star_time=args.prm_star_time,
        n_balls=args.balls, prm_vertices=args.prm_vertices, field=args.field,
        models_dir=args.models, seed=args.seed, n_obstacles=args.obstacles, mcap_dir=args.mcap_dir,
        planner_options=dict(args.pbrm), warm_repeats=args.warm, field_margins=args.margins,
    )
    res["config"]["wall_s"] = time.perf_counter() - t0
    if args.json:
        print(json.dumps(res))
    else:
        print(format_table(res))
    return 0
