"""Validation of a system's learned nSCDF on unseen obstacles (paper Appendix C, "Validation").

Procedure (one system):

1. draw ``n_obstacles`` geometry vectors with :meth:`System.sample_obstacles` from a random
   stream that is disjoint from every stream the dataset and the training use (below);
2. for each vector ``g_k``, the one-obstacle world ``World(system, [g_k])``;
3. the grid of ``grid**D`` configurations over the joint limits
   (:func:`nscdf.scdf.numerical.grid_points`);
4. the truth: the exact checker's verdict in that world, i.e.
   ``ExactChecker.in_collision(q, world)`` = obstacle hit OR self-collision (OR kinematic
   infeasibility). Self-collision does not depend on the obstacle, so it is computed once
   on the grid and OR-ed with the per-obstacle hits (``collide_obstacles`` of all vectors in
   one pass), which is exactly ``in_collision`` of every one-obstacle world, but checks
   self-collision once instead of ``n_obstacles`` times. The exact checker is
   single-threaded Python/FCL, so the grid is split into chunks over a pool of
   ``n_workers`` processes. ``truth='batched'`` uses the compiled
   :class:`~nscdf.collision.CompiledChecker` instead (same geometry and, per the collision
   tests, the same verdicts except within ~1e-5 m of contact; orders of magnitude faster);
5. predictions: the learned field of that world (:func:`load_world_field`, min over the
   obstacle network and the self network), "in collision" where ``field < 0`` (without
   margin, the paper's definition) and where ``field < margin`` (with the calibrated
   safety margin of the model cards; conservative);
6. accuracy, recall (fraction of colliding configurations predicted colliding) and
   precision (fraction of predicted collisions that collide), per obstacle and pooled over
   all obstacles' grid points, for both variants.

Random stream. The dataset's shard ``k`` uses ``SeedSequence(seed, spawn_key=(k,))`` and
training uses ``SeedSequence(seed, spawn_key=(1,))``: one-word spawn keys. Validation uses
``SeedSequence(seed, spawn_key=VALIDATION_SPAWN_KEY)`` with the two-word key
``(0x7A11DA7E, 0)``. NumPy hashes the entropy (padded to 4 words) followed by the spawn
key words, so a two-word key yields a different hash input (one word longer) than any
one-word key for every seed below 2**128: the validation obstacles can never be a replay
of a dataset shard's stream, whatever the number of shards. (They are also continuous
random vectors, so coinciding with a training obstacle has probability zero.)

Example:
    >>> r = validate_system("sc3", "results/sc3/models", n_obstacles=10, grid=32, seed=0)  # doctest: +SKIP
    >>> r["pooled"]["no_margin"]["recall"]  # doctest: +SKIP
    0.98
"""

from __future__ import annotations

import logging
import math
import multiprocessing as mp
import os
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from nscdf.learn.metrics import classification_metrics
from nscdf.learn.world_field import load_world_field, model_paths
from nscdf.scdf.numerical import grid_points
from nscdf.systems import get
from nscdf.world import Obstacle, World

__all__ = [
    "TRUTH_MODES",
    "VALIDATION_SPAWN_KEY",
    "exact_truth",
    "metrics_from_counts",
    "validate_system",
    "validation_obstacles",
]

logger = logging.getLogger(__name__)

#: spawn key of the validation stream (two words; the dataset and training use one word)
VALIDATION_SPAWN_KEY: tuple[int, int] = (0x7A11DA7E, 0)
TRUTH_MODES = ("exact", "batched")
#: grid points per task of the process pool
_CHUNK = 4096
#: refuse grids larger than this many points (grid**D); e.g. arm6 at grid 32 is 1e9
MAX_GRID_POINTS = 50_000_000


# ----------------------------------------------------------------------------- obstacles


def validation_obstacles(system_id: str, n: int, seed: int, ranges: dict | None = None) -> np.ndarray:
    """(n, G) validation obstacle vectors from the stream ``SeedSequence(seed,
    spawn_key=VALIDATION_SPAWN_KEY)`` (disjoint from the dataset's; see the module doc)."""
    s = get(system_id)
    rng = np.random.default_rng(np.random.SeedSequence(int(seed), spawn_key=VALIDATION_SPAWN_KEY))
    return np.asarray(s.sample_obstacles(int(n), rng, ranges), dtype=float)


# ----------------------------------------------------------------------------- truth

_WORKER_CHECKER = None


def _worker_init(system_id: str) -> None:
    global _WORKER_CHECKER
    from nscdf.collision.exact import ExactChecker

    _WORKER_CHECKER = ExactChecker(get(system_id))


def _worker_chunk(q: np.ndarray, G: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    chk = _WORKER_CHECKER
    return chk.collide_self(q), chk.collide_obstacles(q, G)


def exact_truth(system_id: str, q: np.ndarray, G: np.ndarray, n_workers: int | None = None,
                chunk: int = _CHUNK) -> np.ndarray:
    """Exact verdicts of every one-obstacle world on the configurations ``q``.

    ``out[k, i] = ExactChecker.in_collision(q[i], World(system, [G[k]]))``, computed as
    ``collide_self(q) | collide_obstacles(q, G)[:, k]`` (the definition of
    ``in_collision``) with self-collision checked once.

    Args:
        system_id: system id.
        q: (P, D) configurations.
        G: (N, G) obstacle vectors of the system's family.
        n_workers: processes (default: all cores); 1 runs in this process.
        chunk: configurations per task.

    Returns:
        (N, P) bool.
    """
    q = np.asarray(q, dtype=float)
    G = np.asarray(G, dtype=float)
    n_workers = int(n_workers or os.cpu_count() or 1)
    if n_workers < 1:
        raise ValueError(f"n_workers must be >= 1, got {n_workers}")
    starts = list(range(0, len(q), chunk))
    if n_workers == 1 or len(starts) == 1:
        from nscdf.collision.exact import ExactChecker

        chk = ExactChecker(get(system_id))
        parts = [(chk.collide_self(q[s : s + chunk]), chk.collide_obstacles(q[s : s + chunk], G))
                 for s in starts]
    else:
        # spawn, not fork: the parent has torch (OpenMP) loaded; workers need only numpy + FCL
        ctx = mp.get_context("spawn")
        with ProcessPoolExecutor(max_workers=min(n_workers, len(starts)), mp_context=ctx,
                                 initializer=_worker_init, initargs=(system_id,)) as pool:
            futs = [pool.submit(_worker_chunk, q[s : s + chunk], G) for s in starts]
            parts = [f.result() for f in futs]
    self_hit = np.concatenate([p[0] for p in parts])
    obs_hit = np.concatenate([p[1] for p in parts], axis=0)  # (P, N)
    return (obs_hit | self_hit[:, None]).T.copy()


def _batched_truth(system_id: str, q: np.ndarray, G: np.ndarray) -> np.ndarray:
    from nscdf.collision.compiled import CompiledChecker

    chk = CompiledChecker(get(system_id))
    return (chk.collide_obstacles(q, G) | chk.collide_self(q)[:, None]).T.copy()


# ----------------------------------------------------------------------------- metrics


def _ratio(a: int, b: int) -> float | None:
    return a / b if b else None


def metrics_from_counts(tp: int, fp: int, tn: int, fn: int) -> dict:
    """Accuracy, recall, precision (None where undefined) and the counts."""
    n = tp + fp + tn + fn
    return {"accuracy": _ratio(tp + tn, n), "recall": _ratio(tp, tp + fn),
            "precision": _ratio(tp, tp + fp), "tp": tp, "fp": fp, "tn": tn, "fn": fn, "n": n}


def _metrics(values: np.ndarray, truth: np.ndarray, threshold: float) -> dict:
    m = classification_metrics(values, truth, margin=threshold)
    out = metrics_from_counts(m["tp"], m["fp"], m["tn"], m["fn"])
    out["threshold"] = float(threshold)
    return out


def _pool(per: list[dict], threshold: float) -> dict:
    c = {k: sum(p[k] for p in per) for k in ("tp", "fp", "tn", "fn")}
    out = metrics_from_counts(**c)
    out["threshold"] = float(threshold)
    # macro averages over obstacles (undefined per-obstacle ratios skipped)
    for key in ("accuracy", "recall", "precision"):
        vals = [p[key] for p in per if p[key] is not None]
        out[f"mean_{key}"] = float(np.mean(vals)) if vals else None
    return out


# ----------------------------------------------------------------------------- main


def validate_system(
    system_id: str,
    models_dir: str | Path,
    n_obstacles: int = 10,
    grid: int = 32,
    seed: int = 0,
    obstacle_ranges: dict | None = None,
    truth: str = "exact",
    n_workers: int | None = None,
    arrays_path: str | Path | None = None,
) -> dict:
    """Validate the learned field of one system on unseen obstacles (App. C).

    Args:
        system_id: system id (``sc3``, ``sc4``, ``mr``, ``wd``, ``arm6``).
        models_dir: folder with ``<family>.safetensors`` and ``self.safetensors``.
        n_obstacles: validation obstacle vectors (paper: 10).
        grid: points per joint axis (paper: 32); the grid has ``grid**D`` points.
        seed: base seed (the params' top-level seed); the stream is
            ``SeedSequence(seed, spawn_key=VALIDATION_SPAWN_KEY)``.
        obstacle_ranges: overrides of the system's obstacle sampling ranges.
        truth: ``'exact'`` (python-fcl, the reference; process pool) or ``'batched'``
            (the vectorised checker; much faster, same verdicts up to contact tolerance).
        n_workers: processes for the exact truth (default: all cores).
        arrays_path: if given, an ``.npz`` with ``q`` (P, D), ``G`` (N, G), ``truth`` (N, P)
            bool, ``values`` (N, P) float32 and ``margin`` is written there (atomically).

    Returns:
        JSON-ready dict: ``system``, ``family``, ``dof``, ``grid``, ``n_grid_points``,
        ``n_obstacles``, ``seed``, ``spawn_key``, ``truth``, ``margin``, ``models``,
        ``obstacles`` (per obstacle: ``g``, ``n_colliding``, ``fraction_colliding``,
        ``no_margin`` / ``with_margin`` metrics), ``pooled`` (``no_margin``/``with_margin``:
        accuracy, recall, precision over all points, counts, macro means) and ``timing_s``.
        Undefined ratios (no colliding or no predicted-colliding point) are None.

    Raises:
        ValueError: unknown system, bad ``truth``/``grid``/``n_obstacles``, grid too large.
        FileNotFoundError: a model file is missing.
    """
    s = get(system_id)  # ValueError for unknown systems
    if truth not in TRUTH_MODES:
        raise ValueError(f"truth must be one of {TRUTH_MODES}, got {truth!r}")
    if int(n_obstacles) < 1:
        raise ValueError(f"n_obstacles must be >= 1, got {n_obstacles}")
    if int(grid) < 2:
        raise ValueError(f"grid must be >= 2 points per axis, got {grid}")
    n_obstacles, grid = int(n_obstacles), int(grid)
    n_points = grid ** s.dof
    if n_points > MAX_GRID_POINTS:
        raise ValueError(f"grid {grid}**{s.dof} = {n_points} points for {system_id} exceeds "
                         f"{MAX_GRID_POINTS}; use a smaller grid")
    paths = model_paths(system_id, models_dir)
    for fam, p in paths.items():
        if not p.is_file():
            raise FileNotFoundError(
                f"validation of {system_id}: learned model {p} (family {fam!r}) not found; "
                f"run the train stage first (`dvc repro train`)")

    t0 = time.perf_counter()
    G = validation_obstacles(system_id, n_obstacles, seed, obstacle_ranges)
    q = grid_points(s.lower, s.upper, grid)
    t_sample = time.perf_counter() - t0

    t0 = time.perf_counter()
    if truth == "exact":
        T = exact_truth(system_id, q, G, n_workers)
    else:
        T = _batched_truth(system_id, q, G)
    t_truth = time.perf_counter() - t0

    t0 = time.perf_counter()
    V = np.empty((n_obstacles, n_points), dtype=np.float32)
    margin = None
    for k, g in enumerate(G):
        world = World(system_id, [Obstacle(s.family, g)])
        field = load_world_field(system_id, world, models_dir)
        margin = field.margin
        V[k] = field(q)
    t_pred = time.perf_counter() - t0
    if not np.all(np.isfinite(V)):
        raise ValueError(f"the learned field of {system_id} returned NaN/inf on the grid")

    per = []
    for k, g in enumerate(G):
        per.append({
            "index": k,
            "g": [float(v) for v in g],
            "n_colliding": int(T[k].sum()),
            "fraction_colliding": float(T[k].mean()),
            "no_margin": _metrics(V[k], T[k], 0.0),
            "with_margin": _metrics(V[k], T[k], margin),
        })
    pooled = {v: _pool([p[v] for p in per], 0.0 if v == "no_margin" else margin)
              for v in ("no_margin", "with_margin")}

    if arrays_path is not None:
        _save_arrays(Path(arrays_path), q=q, G=G, truth=T, values=V, margin=np.float64(margin))

    result = {
        "system": system_id,
        "family": s.family,
        "dof": s.dof,
        "grid": grid,
        "n_grid_points": n_points,
        "n_obstacles": n_obstacles,
        "n_evaluations": n_points * n_obstacles,
        "seed": int(seed),
        "spawn_key": list(VALIDATION_SPAWN_KEY),
        "truth": truth,
        "n_workers": int(n_workers or os.cpu_count() or 1) if truth == "exact" else None,
        "margin": float(margin),
        "models": {fam: str(p) for fam, p in paths.items()},
        "fraction_colliding": float(T.mean()),
        "pooled": pooled,
        "obstacles": per,
        "timing_s": {"sample": t_sample, "truth": t_truth, "predict": t_pred,
                     "total": t_sample + t_truth + t_pred},
    }
    nm, wm = pooled["no_margin"], pooled["with_margin"]
    logger.info("validate %s: grid %d^%d x %d obstacles: accuracy %.3f recall %.3f precision %s "
                "(with margin %.4g: recall %s) in %.1f s", system_id, grid, s.dof, n_obstacles,
                nm["accuracy"], nm["recall"] if nm["recall"] is not None else math.nan,
                nm["precision"], margin, wm["recall"], result["timing_s"]["total"])
    return result


def _save_arrays(path: Path, **arrays) -> None:
    import io

    from nscdf.io import atomic_write_bytes

    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)
    atomic_write_bytes(path, buf.getvalue())
