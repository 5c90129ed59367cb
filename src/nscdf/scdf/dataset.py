"""Dataset generation for one (system, family): labelled configurations with SCDF values.

Layout of ``out_dir`` (the dataset contract of docs/design.md):

* ``shard-00000.parquet``, ``shard-00001.parquet``, ...: one row per labelled
  configuration with columns ``obstacle_id`` (int64), ``q0..q{D-1}`` (float32),
  ``g0..g{G-1}`` (float32, none for self-collision), ``sdf`` (float32, the numerical SCDF
  of :mod:`nscdf.scdf.numerical`), ``in_collision`` (bool, the exact verdict) and
  ``near_boundary`` (bool: drawn near the C-obstacle boundary instead of uniformly);
* ``card.json``: seed, grid size, counts, fraction in collision, generation time and
  library versions.

Shard ``k`` holds obstacles ``[k * shard_size, min((k + 1) * shard_size, n_obstacles))``.
Its random stream is ``SeedSequence(seed, spawn_key=(k,))``, so a shard's content depends
only on ``(seed, k, shard_size, n_samples, grid, ...)``: identical whether the run was
resumed, and independent of the number of workers. The obstacle vectors of a shard are
drawn first (``sample_obstacles(n, rng)``), then for each obstacle ``n_samples``
configurations uniform in ``[lower, upper]``. Configurations and obstacle vectors are
rounded to float32 *before* labelling, so ``in_collision`` and ``sdf`` refer exactly to
the stored values.

Shards are written atomically (temporary file, then :func:`os.replace`) with a
deterministic Parquet writer (no timestamps; identical data gives identical bytes). A
shard counts as complete if it exists, its schema metadata matches the requested
parameters and its row count is right; complete shards are skipped, so a killed run
resumes where it stopped.

Example:
    >>> from nscdf.scdf.analytic import BallCObstacle
    >>> ob = BallCObstacle(lower=np.zeros(2), upper=np.ones(2), n=16)
    >>> card = generate_dataset(tmp_dir, n_obstacles=8, n_samples=64, grid=16,
    ...     shard_size=4, seed=0, sample_obstacles=ob.sample_obstacles,
    ...     label_grid=ob.label_grid, label_points=ob.label_points,
    ...     lower=ob.lower, upper=ob.upper, n_workers=1)  # doctest: +SKIP
"""

from __future__ import annotations

import json
import logging
import multiprocessing
import os
import platform
import sys
import time
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from nscdf.io import atomic_open, atomic_write_text
from nscdf.scdf.numerical import (
    DEFAULT_BISECTION_ITERS,
    LabelPoints,
    boundary_points,
    signed_distances,
    validate_box,
)

__all__ = [
    "TIMINGS_FILE",
    "ShardSpec",
    "generate_dataset",
    "generate_shard",
    "load_dataset",
    "make_specs",
    "run_shard",
    "shard_is_complete",
    "shard_path",
    "shard_rng",
    "write_json_atomic",
    "write_parquet_atomic",
]

logger = logging.getLogger(__name__)

SampleObstacles = Callable[[int, np.random.Generator], np.ndarray]
"""``sample_obstacles(n, rng) -> (n, G)``; ``None`` for self-collision (G = 0)."""
LabelGrid = Callable[[np.ndarray], np.ndarray]
"""``label_grid(g: (G,)) -> bool (N,)*D`` grid verdicts."""

_META_KEY = b"nscdf.shard"


@dataclass(frozen=True)
class ShardSpec:
    """Parameters that determine a shard's content.

    Attributes:
        index: shard index k.
        start: first obstacle id.
        stop: one past the last obstacle id.
        n_samples: configurations per obstacle.
        grid: grid points per axis.
        seed: dataset seed.
        dof: configuration dimension D.
        n_geom: obstacle vector length G.
        refine: bisection refinement of boundary points.
        n_iter: bisection iterations.
        boundary_fraction: fraction of each obstacle's configurations drawn near its
            C-obstacle boundary (a boundary point plus Gaussian noise) instead of uniformly;
            0 is the paper's uniform sampling.
        boundary_noise: standard deviation of that noise, in grid cells.
        format_version: shard layout version (part of the completeness check).
    """

    index: int
    start: int
    stop: int
    n_samples: int
    grid: int
    seed: int
    dof: int
    n_geom: int
    refine: bool = True
    n_iter: int = DEFAULT_BISECTION_ITERS
    boundary_fraction: float = 0.0
    boundary_noise: float = 1.0
    format_version: int = 2  # bump when the columns change: older shards are regenerated

    @property
    def n_rows(self) -> int:
        """Expected number of rows."""
        return (self.stop - self.start) * self.n_samples

    def to_json(self) -> str:
        """Canonical JSON (sorted keys) stored in the shard's schema metadata."""
        return json.dumps(asdict(self), sort_keys=True)


def shard_path(out_dir: str | os.PathLike, index: int) -> Path:
    """Path of shard ``index`` inside ``out_dir``."""
    return Path(out_dir) / f"shard-{index:05d}.parquet"


def shard_rng(seed: int, index: int) -> np.random.Generator:
    """Random generator of shard ``index``: ``SeedSequence(seed, spawn_key=(index,))``."""
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(index,)))


def _columns(dof: int, n_geom: int) -> list[str]:
    return (
        ["obstacle_id"]
        + [f"q{j}" for j in range(dof)]
        + [f"g{j}" for j in range(n_geom)]
        + ["sdf", "in_collision", "near_boundary"]
    )


def generate_shard(
    spec: ShardSpec,
    sample_obstacles: SampleObstacles | None,
    label_grid: LabelGrid,
    label_points: LabelPoints,
    lower: np.ndarray,
    upper: np.ndarray,
) -> pd.DataFrame:
    """Generate the rows of one shard (obstacles ``spec.start .. spec.stop - 1``).

    Args:
        spec: shard parameters.
        sample_obstacles: ``(n, rng) -> (n, G)``; ``None`` for self-collision (G = 0).
        label_grid: ``(G,) -> bool (N,)*D`` grid verdicts with ``N = spec.grid``.
        label_points: ``(B, D), (G,) -> (B,)`` exact verdicts.
        lower: (D,) lower joint limits (planned coordinates).
        upper: (D,) upper joint limits.

    Returns:
        DataFrame with ``spec.n_rows`` rows and the columns of the module docstring.

    Raises:
        ValueError: if the obstacle sampler or the labeller return wrong shapes or NaN.
    """
    lower, upper = validate_box(lower, upper)
    if lower.size != spec.dof:
        raise ValueError(f"lower has {lower.size} joints but spec.dof = {spec.dof}")
    rng = shard_rng(spec.seed, spec.index)
    n_obs = spec.stop - spec.start
    if spec.n_geom == 0:
        geoms = np.zeros((n_obs, 0), dtype=np.float32)
    else:
        if sample_obstacles is None:
            raise ValueError(f"sample_obstacles is required when n_geom = {spec.n_geom} > 0")
        geoms = np.asarray(sample_obstacles(n_obs, rng), dtype=np.float64)
        if geoms.shape != (n_obs, spec.n_geom):
            raise ValueError(
                f"sample_obstacles returned shape {geoms.shape}, expected ({n_obs}, {spec.n_geom})"
            )
        if not np.all(np.isfinite(geoms)):
            raise ValueError("sample_obstacles returned NaN or inf")
        geoms = geoms.astype(np.float32)
    qs = rng.uniform(lower, upper, size=(n_obs, spec.n_samples, spec.dof)).astype(np.float32)

    sdf = np.empty((n_obs, spec.n_samples), dtype=np.float32)
    inside = np.empty((n_obs, spec.n_samples), dtype=bool)
    expected = (spec.grid,) * spec.dof
    cached_self: np.ndarray | None = None  # self-collision: one grid for every "obstacle"
    # a labeller with ``many(G)`` labels the grid for the whole shard in one batched call
    many = getattr(label_grid, "__self__", None)
    batch = many.many(geoms.astype(np.float64)) if spec.n_geom and hasattr(many, "many") else None
    if spec.n_geom == 0:
        # self-collision: one grid and one boundary for every group; a single call gives
        # the same values as one call per group, with one boundary and one KD-tree
        labels = np.asarray(label_grid(np.zeros(0)))
        if labels.shape != expected:
            raise ValueError(f"label_grid returned shape {labels.shape}, expected {expected}")
        q = qs.reshape(-1, spec.dof).astype(np.float64)
        ins = np.asarray(label_points(q, np.zeros(0)), dtype=bool)
        d = signed_distances(
            labels, label_points, np.zeros(0), lower, upper, q,
            refine=spec.refine, n_iter=spec.n_iter, inside=ins,
        )
        sdf[:] = d.reshape(n_obs, spec.n_samples)
        inside[:] = ins.reshape(n_obs, spec.n_samples)
    n_near = int(round(spec.boundary_fraction * spec.n_samples))
    near_flag = np.zeros((n_obs, spec.n_samples), dtype=bool)
    near_rng = np.random.default_rng(np.random.SeedSequence(spec.seed, spawn_key=(spec.index, 1)))
    cell = (upper - lower) / (spec.grid - 1)
    for i in range(n_obs if spec.n_geom else 0):
        g = geoms[i].astype(np.float64)
        if batch is not None:
            labels = batch[i]
            if labels.shape != expected:
                raise ValueError(f"label_grid returned shape {labels.shape}, expected {expected}")
        elif cached_self is not None:
            labels = cached_self
        else:
            labels = np.asarray(label_grid(g))
            if labels.shape != expected:
                raise ValueError(f"label_grid returned shape {labels.shape}, expected {expected}")
            if spec.n_geom == 0:
                cached_self = labels
        if n_near and labels.any() and not labels.all():
            # importance sampling near the C-obstacle: thin obstacles get supervision
            bp = boundary_points(labels, label_points, g, lower, upper, refine=False)
            pick = bp[near_rng.integers(len(bp), size=n_near)]
            near = pick + near_rng.normal(0.0, spec.boundary_noise, pick.shape) * cell
            qs[i, :n_near] = np.clip(near, lower, upper).astype(np.float32)
            near_flag[i, :n_near] = True
        q = qs[i].astype(np.float64)
        ins = np.asarray(label_points(q, g), dtype=bool)
        d = signed_distances(
            labels, label_points, g, lower, upper, q,
            refine=spec.refine, n_iter=spec.n_iter, inside=ins,
        )
        sdf[i] = d
        inside[i] = ins

    data: dict[str, np.ndarray] = {
        "obstacle_id": np.repeat(np.arange(spec.start, spec.stop, dtype=np.int64), spec.n_samples)
    }
    flat_q = qs.reshape(-1, spec.dof)
    for j in range(spec.dof):
        data[f"q{j}"] = flat_q[:, j]
    for j in range(spec.n_geom):
        data[f"g{j}"] = np.repeat(geoms[:, j], spec.n_samples)
    data["sdf"] = sdf.ravel()
    data["in_collision"] = inside.ravel()
    data["near_boundary"] = near_flag.ravel()
    return pd.DataFrame(data, columns=_columns(spec.dof, spec.n_geom))


def write_parquet_atomic(
    df: pd.DataFrame, path: str | os.PathLike, metadata: dict[bytes, bytes] | None = None
) -> None:
    """Write a DataFrame to Parquet atomically and deterministically.

    The table is written without the pandas index, with zstd compression, to a temporary
    file in the same directory, fsynced and moved into place with :func:`os.replace`.
    pyarrow's footer holds the writer version but no timestamp, so identical data and
    metadata give identical bytes.

    Args:
        df: the table.
        path: destination.
        metadata: extra schema metadata (bytes to bytes).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    table = pa.Table.from_pandas(df, preserve_index=False)
    if metadata:
        table = table.replace_schema_metadata({**(table.schema.metadata or {}), **metadata})
    with atomic_open(path) as fh:
        pq.write_table(table, fh, compression="zstd")


def write_json_atomic(obj: object, path: str | os.PathLike) -> None:
    """Write JSON (indented, sorted keys) atomically via a temporary file and os.replace."""
    atomic_write_text(Path(path), json.dumps(obj, indent=2, sort_keys=True) + "\n")


def shard_is_complete(path: str | os.PathLike, spec: ShardSpec) -> bool:
    """True if ``path`` is a readable shard written for exactly ``spec``."""
    path = Path(path)
    if not path.is_file():
        return False
    try:
        meta = pq.read_metadata(path)
    except (OSError, pa.ArrowException) as exc:
        logger.warning("shard %s is unreadable (%s); regenerating", path, exc)
        return False
    stored = (meta.metadata or {}).get(_META_KEY)
    if stored is None or stored.decode() != spec.to_json():
        logger.warning("shard %s was written with other parameters; regenerating", path)
        return False
    return meta.num_rows == spec.n_rows


def make_specs(n_obstacles: int, n_samples: int, grid: int, shard_size: int, seed: int, dof: int,
               n_geom: int, refine: bool = True, n_iter: int = DEFAULT_BISECTION_ITERS,
               boundary_fraction: float = 0.0, boundary_noise: float = 1.0) -> list[ShardSpec]:
    """The shard specs of a dataset (shard k: obstacles ``[k * shard_size, ...)``)."""
    n_shards = -(-n_obstacles // shard_size)
    return [
        ShardSpec(index=k, start=k * shard_size, stop=min((k + 1) * shard_size, n_obstacles),
                  n_samples=n_samples, grid=grid, seed=seed, dof=dof, n_geom=n_geom,
                  refine=refine, n_iter=n_iter, boundary_fraction=float(boundary_fraction),
                  boundary_noise=float(boundary_noise))
        for k in range(n_shards)
    ]


def run_shard(spec: ShardSpec, out_dir: str | os.PathLike, sample_obstacles, label_grid, label_points,
              lower: np.ndarray, upper: np.ndarray) -> bool:
    """Generate and write one shard unless it is already complete; True if written."""
    if shard_is_complete(shard_path(out_dir, spec.index), spec):
        return False
    Path(out_dir).mkdir(parents=True, exist_ok=True)
    _run_shard(spec, str(out_dir), sample_obstacles, label_grid, label_points, lower, upper)
    return True


def _run_shard(
    spec: ShardSpec,
    out_dir: str,
    sample_obstacles: SampleObstacles | None,
    label_grid: LabelGrid,
    label_points: LabelPoints,
    lower: np.ndarray,
    upper: np.ndarray,
) -> tuple[int, int, int, float]:
    """Generate and write one shard; returns (index, rows, rows in collision, seconds)."""
    t0 = time.perf_counter()
    df = generate_shard(spec, sample_obstacles, label_grid, label_points, lower, upper)
    write_parquet_atomic(df, shard_path(out_dir, spec.index), {_META_KEY: spec.to_json().encode()})
    return spec.index, len(df), int(df["in_collision"].sum()), time.perf_counter() - t0


#: per-shard compute seconds and per-run wall seconds of a dataset directory
TIMINGS_FILE = "timings.json"


def _load_timings(out: Path, complete: set[int]) -> dict:
    """The timings of earlier runs, restricted to the shards that are complete now (none
    reused, e.g. after a change of the dataset's parameters: the earlier runs are dropped)."""
    try:
        old = json.loads((out / TIMINGS_FILE).read_text())
        shards = {str(k): float(v) for k, v in old["shards"].items() if int(k) in complete}
        runs = [dict(r) for r in old["runs"]] if shards else []
    except (OSError, ValueError, KeyError, TypeError, AttributeError):
        shards, runs = {}, []
    return {"shards": shards, "runs": runs}


def _total(timings: dict, n_shards: int, what: str) -> float | None:
    """Sum of shard compute times (``"shards"``) or run wall times (``"wall_s"``), or None
    when some shard has no recorded time."""
    if len(timings["shards"]) != n_shards:
        return None
    if what == "shards":
        return float(sum(timings["shards"].values()))
    return float(sum(r["wall_s"] for r in timings["runs"]))


def _library_versions() -> dict[str, str]:
    import scipy

    return {
        "python": platform.python_version(),
        "numpy": np.__version__,
        "scipy": scipy.__version__,
        "pandas": pd.__version__,
        "pyarrow": pa.__version__,
    }


#: card fields of one invocation; a rerun that generates nothing leaves a card that agrees on
#: every other field untouched (byte-identical: a DVC stage downstream stays up to date)
_RUN_FIELDS = ("n_shards_generated", "run_time_s", "run_shard_compute_time_s", "n_workers")


def generate_dataset(
    out_dir: str | os.PathLike,
    n_obstacles: int,
    n_samples: int,
    grid: int,
    shard_size: int,
    seed: int,
    sample_obstacles: SampleObstacles | None,
    label_grid: LabelGrid,
    label_points: LabelPoints,
    lower: np.ndarray,
    upper: np.ndarray,
    n_workers: int | None = None,
    n_geom: int | None = None,
    refine: bool = True,
    n_iter: int = DEFAULT_BISECTION_ITERS,
    progress: bool = True,
    mp_context: str = "spawn",
    boundary_fraction: float = 0.0,
    boundary_noise: float = 1.0,
) -> dict:
    """Generate (or resume) a dataset for one (system, family).

    Args:
        out_dir: output directory (created if missing).
        n_obstacles: number of obstacles (for self-collision: number of sample groups).
        n_samples: configurations per obstacle.
        grid: grid points per axis N.
        shard_size: obstacles per shard.
        seed: dataset seed; shard k uses ``SeedSequence(seed, spawn_key=(k,))``.
        sample_obstacles: ``(n, rng) -> (n, G)``; ``None`` for self-collision.
        label_grid: ``(G,) -> bool (N,)*D`` grid verdicts.
        label_points: ``(B, D), (G,) -> (B,)`` exact verdicts.
        lower: (D,) lower joint limits (planned coordinates).
        upper: (D,) upper joint limits.
        n_workers: worker processes; ``None`` = all cores; 1 runs in this process.
            With more than one, the callables must be picklable (module-level functions,
            :func:`functools.partial` of them, or methods of picklable objects).
        n_geom: G; inferred by drawing one obstacle from a throw-away generator if None.
        refine: bisection refinement of boundary points.
        n_iter: bisection iterations.
        progress: show a tqdm progress bar (log lines are always written).
        mp_context: multiprocessing start method for the pool (``spawn`` is safe when the
            parent has torch or OpenMP threads running).

    Returns:
        The card written to ``out_dir/card.json`` (a rerun that generates nothing keeps
        and returns the stored card when it agrees on everything but the run fields).

    Raises:
        ValueError: on invalid sizes.
    """
    from tqdm.auto import tqdm

    for name, val in (("n_obstacles", n_obstacles), ("n_samples", n_samples),
                      ("shard_size", shard_size)):
        if int(val) < 1:
            raise ValueError(f"{name} must be >= 1, got {val}")
    if grid < 2:
        raise ValueError(f"grid must be >= 2, got {grid}")
    lower, upper = validate_box(lower, upper)
    dof = int(lower.size)
    if n_geom is None:
        if sample_obstacles is None:
            n_geom = 0
        else:
            probe = np.asarray(sample_obstacles(1, np.random.default_rng(0)))
            if probe.ndim != 2 or probe.shape[0] != 1:
                raise ValueError(f"sample_obstacles(1, rng) returned shape {probe.shape}")
            n_geom = int(probe.shape[1])
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    t_start = time.perf_counter()

    specs = make_specs(n_obstacles, n_samples, grid, shard_size, seed, dof, n_geom, refine, n_iter,
                       boundary_fraction, boundary_noise)
    n_shards = len(specs)
    todo = [s for s in specs if not shard_is_complete(shard_path(out, s.index), s)]
    for stale in out.glob("shard-*.parquet"):  # shards of an earlier, larger run
        if int(stale.stem.split("-")[1]) >= n_shards:
            logger.info("removing stale shard %s", stale.name)
            stale.unlink()
    logger.info("%s: %d shards, %d complete, %d to generate", out, n_shards,
                n_shards - len(todo), len(todo))

    workers = (os.cpu_count() or 1) if n_workers is None else int(n_workers)
    workers = max(1, min(workers, len(todo))) if todo else 1
    args = (str(out), sample_obstacles, label_grid, label_points, lower, upper)
    bar = tqdm(total=len(todo), desc=f"generate {out.name}", unit="shard",
               disable=not progress or not todo, file=sys.stderr)
    # per-shard compute times and per-run wall times survive resumption (TIMINGS_FILE)
    timings = _load_timings(out, {s.index for s in specs} - {s.index for s in todo})
    run = {"wall_s": 0.0, "n_shards": 0, "n_workers": workers}
    if todo:
        timings["runs"].append(run)
    compute_s = 0.0

    def done(k: int, rows: int, dt: float) -> None:
        nonlocal compute_s
        compute_s += dt
        timings["shards"][str(k)] = dt
        run["wall_s"] = time.perf_counter() - t_start
        run["n_shards"] += 1
        write_json_atomic(timings, out / TIMINGS_FILE)
        logger.debug("shard %d: %d rows in %.2f s", k, rows, dt)
        bar.update(1)

    try:
        if workers == 1:
            for s in todo:
                k, rows, _, dt = _run_shard(s, *args)
                done(k, rows, dt)
        else:
            ctx = multiprocessing.get_context(mp_context)
            with ProcessPoolExecutor(max_workers=workers, mp_context=ctx) as pool:
                futures = [pool.submit(_run_shard, s, *args) for s in todo]
                for fut in as_completed(futures):
                    k, rows, _, dt = fut.result()
                    done(k, rows, dt)
    finally:
        bar.close()
    if todo:
        run["wall_s"] = time.perf_counter() - t_start
        write_json_atomic(timings, out / TIMINGS_FILE)

    n_rows = 0
    n_coll = 0
    for s in specs:
        col = pq.read_table(shard_path(out, s.index), columns=["in_collision"]).column(0)
        n_rows += len(col)
        n_coll += int(pc.sum(col).as_py() or 0)
    card = {
        "seed": int(seed),
        "grid": int(grid),
        "dof": dof,
        "n_geom": int(n_geom),
        "n_obstacles": int(n_obstacles),
        "n_samples_per_obstacle": int(n_samples),
        "shard_size": int(shard_size),
        "n_shards": n_shards,
        "n_shards_generated": len(todo),
        "n_rows": n_rows,
        "n_in_collision": n_coll,
        "fraction_in_collision": n_coll / n_rows if n_rows else 0.0,
        "refine": bool(refine),
        "bisection_iters": int(n_iter),
        "lower": lower.tolist(),
        "upper": upper.tolist(),
        # the whole dataset, over every run that generated shards of it (None: some shards
        # were written before timings were kept)
        "generation_time_s": _total(timings, len(specs), "wall_s"),
        "shard_compute_time_s": _total(timings, len(specs), "shards"),
        "n_generation_runs": len(timings["runs"]),
        # this invocation only
        "run_time_s": time.perf_counter() - t_start,
        "run_shard_compute_time_s": compute_s,
        "n_workers": workers,
        "library_versions": _library_versions(),
    }
    if not todo:  # nothing generated: keep the card of the run that did, if it still holds
        try:
            old = json.loads((out / "card.json").read_text())
        except (OSError, ValueError):
            old = None
        if isinstance(old, dict) and all(old.get(k) == v for k, v in card.items()
                                         if k not in _RUN_FIELDS):
            logger.info("%s: complete, card unchanged (%d rows)", out, n_rows)
            return old
    write_json_atomic(card, out / "card.json")
    logger.info("%s: %d rows, %.1f %% in collision, %.1f s (this run)", out, n_rows,
                100 * card["fraction_in_collision"], card["run_time_s"])
    return card


def load_dataset(out_dir: str | os.PathLike) -> pd.DataFrame:
    """Concatenate all shards of a dataset directory (sorted by shard index)."""
    paths = sorted(Path(out_dir).glob("shard-*.parquet"))
    if not paths:
        raise ValueError(f"no shards in {out_dir}")
    return pd.concat([pd.read_parquet(p) for p in paths], ignore_index=True)
