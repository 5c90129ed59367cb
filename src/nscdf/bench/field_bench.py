"""Benchmark the learned field's value+gradient latency and value throughput of one system.

Measures, on a world of K random obstacles of the system's family (plus self-collision):
value+gradient latency at batch 1 and at batch 256 (median and p95 over many calls, each
on fresh random configurations) and the time for 10^5 values in one call. The field is the
learned one from ``--models DIR`` (default ``results/<system>/models``) if its model files
exist, otherwise a freshly initialised, untrained network of the paper's architecture
(four linear layers, 128 hidden units for obstacles, 32 for self-collision): the cost is
identical, only the values are meaningless; the output says which was used. Targets:
batch-1 value+gradient <= 30 us, 10^5 values <= 50 ms.

The 10^5 values (and values with gradients) are timed with the default path (networks
folded over cells of the joint limits where that pays, :mod:`nscdf.learn.folded`; the
fold's build time is reported separately, it is paid once per world) and with the dense
float32 products only (``fold="off"``, the baseline of the same run; the largest
difference of the values is reported); the values also with the opt-in bfloat16 hidden
products (``NeuralSCDF(large_batch_precision="bf16")``); for the latter the
deviation from float32 on the same configurations is reported (max and 99.9th percentile
of the absolute difference), so the speed is never quoted without its price.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

import numpy as np
import torch

from nscdf.learn.field import NeuralSCDF
from nscdf.learn.model import OBSTACLE_HIDDEN, SELF_HIDDEN, SCDFNet
from nscdf.learn.world_field import load_world_field, model_paths
from nscdf.systems import get
from nscdf.world import Obstacle, World

__all__ = ["TARGETS", "bench_field"]

#: targets reported beside the numbers
TARGETS = {"batch1_value_grad_us": 30.0, "values_1e5_ms": 50.0}


def _latencies(fn, qs: list[np.ndarray]) -> np.ndarray:
    """Per-call wall times (s) of ``fn(q)`` for each q."""
    out = np.empty(len(qs))
    pc = time.perf_counter
    for i, q in enumerate(qs):
        t = pc()
        fn(q)
        out[i] = pc() - t
    return out


def _stats_us(t: np.ndarray) -> dict:
    return {"median_us": float(np.median(t) * 1e6), "p95_us": float(np.percentile(t, 95) * 1e6),
            "mean_us": float(t.mean() * 1e6), "calls": int(t.size)}


def bench_field(
    system_id: str,
    models_dir: str | Path | None = None,
    n_obstacles: int = 1,
    calls: int = 2000,
    calls_256: int = 300,
    repeats_1e5: int = 7,
    seed: int = 0,
    threads: int | None = None,
) -> dict:
    """Measure the field of ``system_id`` (see the module doc). Returns a JSON-ready dict.

    Args:
        system_id: system id.
        models_dir: folder of the trained models (default ``results/<system>/models``).
        n_obstacles: K obstacles in the world (mr: exactly 1).
        calls: batch-1 calls timed (after a warm-up).
        calls_256: batch-256 calls timed.
        repeats_1e5: timed calls of 10^5 values (median reported).
        seed: seed of the obstacles and configurations.
        threads: torch intra-op threads of the large-batch path (None: torch's setting).
    """
    s = get(system_id)
    if n_obstacles < 0 or (s.family == "offset" and n_obstacles != 1):
        raise ValueError(f"--obstacles must be >= 0 (system {system_id}: exactly 1), got {n_obstacles}")
    if calls < 1 or calls_256 < 1 or repeats_1e5 < 1:
        raise ValueError("calls and repeats must be positive")
    rng = np.random.default_rng(seed)
    G = s.sample_obstacles(n_obstacles, rng) if n_obstacles else np.zeros((0, s.geom_dim))
    world = World(system_id, [Obstacle(s.family, g) for g in G])
    models_dir = Path(models_dir) if models_dir is not None else Path("results") / system_id / "models"
    trained = all(p.is_file() for p in model_paths(system_id, models_dir).values())
    if trained:
        field = load_world_field(system_id, world, models_dir, torch_threads=threads)
        field_dense = load_world_field(system_id, world, models_dir, torch_threads=threads, fold="off")
        field_bf16 = load_world_field(system_id, world, models_dir, torch_threads=threads,
                                      large_batch_precision="bf16", fold="off")
        source = f"learned models from {models_dir}"
    else:
        torch.manual_seed(seed)
        obs = SCDFNet(s.dof, s.geom_dim, OBSTACLE_HIDDEN).eval()
        slf = (SCDFNet(len(s.self_groups[0]), 0, SELF_HIDDEN, groups=s.self_groups) if s.self_groups
               else SCDFNet(s.dof, 0, SELF_HIDDEN)).eval()
        box = (s.lower, s.upper)
        field = NeuralSCDF(obs, G, slf, torch_threads=threads, box=box)
        field_dense = NeuralSCDF(obs, G, slf, torch_threads=threads, fold="off")
        field_bf16 = NeuralSCDF(obs, G, slf, torch_threads=threads, large_batch_precision="bf16",
                                fold="off")
        source = (f"untrained network of the paper's architecture (no models in {models_dir}); "
                  "same cost as a trained one")

    def qs(n: int, b: int) -> list[np.ndarray]:
        return list(s.sample_uniform(n * b, rng).astype(np.float32).reshape(n, b, s.dof))

    warm = qs(200, 1)
    _latencies(field.value_and_grad, warm)
    _latencies(field, warm)
    t_vg1 = _latencies(field.value_and_grad, qs(calls, 1))
    t_v1 = _latencies(field, qs(calls, 1))
    _latencies(field.value_and_grad, qs(20, 256))
    t_vg256 = _latencies(field.value_and_grad, qs(calls_256, 256))
    big = s.sample_uniform(100_000, rng).astype(np.float32)
    t0 = time.perf_counter()
    fold = field.fold()  # once per world
    fold_s = time.perf_counter() - t0
    field(big)  # warm-up
    field_dense(big)
    t_big = _latencies(field, [big] * repeats_1e5)
    t_dense = _latencies(field_dense, [big] * repeats_1e5)
    fold_dev = np.abs(field(big).astype(np.float64) - field_dense(big))
    t_big_vg = _latencies(field.value_and_grad, [big] * max(1, repeats_1e5 // 2))
    t_dense_vg = _latencies(field_dense.value_and_grad, [big] * max(1, repeats_1e5 // 2))
    dev = np.abs(field_bf16(big).astype(np.float64) - field_dense(big))  # also the bf16 warm-up
    t_big_bf16 = _latencies(field_bf16, [big] * repeats_1e5)
    bf16_ms = float(np.median(t_big_bf16) * 1e3)

    load = round(os.getloadavg()[0], 2) if hasattr(os, "getloadavg") else None
    vg1 = _stats_us(t_vg1)
    big_ms = float(np.median(t_big) * 1e3)
    dense_ms = float(np.median(t_dense) * 1e3)
    return {
        "system": system_id,
        "dof": s.dof,
        "family": s.family,
        "n_obstacles": int(n_obstacles),
        "n_components": int(field.n_components),
        "trained": trained,
        "source": source,
        "batch1_value_grad": vg1,
        "batch1_value": _stats_us(t_v1),
        "batch256_value_grad": {**_stats_us(t_vg256),
                                "per_config_us": float(np.median(t_vg256) * 1e6 / 256)},
        "values_1e5": {"median_ms": big_ms, "min_ms": float(t_big.min() * 1e3),
                       "values_per_s": float(1e5 / np.median(t_big)), "calls": int(t_big.size)},
        "values_1e5_dense": {"median_ms": dense_ms, "calls": int(t_dense.size),
                             "folded_speedup": dense_ms / big_ms,
                             "max_abs_difference_folded": float(fold_dev.max())},
        "fold": {"build_s": fold_s, "networks": fold},
        "value_grad_1e5": {"median_ms": float(np.median(t_big_vg) * 1e3), "calls": int(t_big_vg.size),
                           "dense_median_ms": float(np.median(t_dense_vg) * 1e3)},
        "values_1e5_bf16": {"median_ms": bf16_ms, "speedup_vs_fp32": dense_ms / bf16_ms,
                            "max_abs_deviation": float(dev.max()),
                            "p999_abs_deviation": float(np.quantile(dev, 0.999)),
                            "calls": int(t_big_bf16.size)},
        "targets": TARGETS,
        "meets_targets": {"batch1_value_grad": vg1["median_us"] <= TARGETS["batch1_value_grad_us"],
                          "values_1e5": big_ms <= TARGETS["values_1e5_ms"],
                          "values_1e5_bf16": bf16_ms <= TARGETS["values_1e5_ms"]},
        "torch_threads": threads or torch.get_num_threads(),
        "cpu_count": os.cpu_count(),
        "load_average_1min": load,
        "torch_version": torch.__version__,
        "numpy_version": np.__version__,
        "machine": platform.machine(),
        "processor": platform.processor() or platform.machine(),
        "seed": seed,
    }


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--system", required=True, help="system id (nscdf systems lists them)")
    p.add_argument("--models", default=None,
                   help="folder of the trained models (default results/<system>/models); "
                        "if absent, an untrained network of the same architecture is timed")
    p.add_argument("--obstacles", type=int, default=1, help="obstacles K in the world (mr: 1)")
    p.add_argument("--calls", type=int, default=2000, help="timed batch-1 calls")
    p.add_argument("--calls-256", type=int, default=300, help="timed batch-256 calls")
    p.add_argument("--repeats", type=int, default=7, help="timed calls of 10^5 values")
    p.add_argument("--threads", type=int, default=None,
                   help="torch threads for large batches (default: torch's setting)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", action="store_true", help="print JSON")


def run(args: argparse.Namespace) -> int:
    r = bench_field(args.system, args.models, args.obstacles, args.calls, args.calls_256,
                    args.repeats, args.seed, args.threads)
    if args.json:
        print(json.dumps(r, indent=2))
        return 0
    ok = lambda b: "ok" if b else "MISSED"
    t = r["targets"]
    print(f"system {r['system']} (D={r['dof']}), {r['n_obstacles']} obstacle(s) + self: {r['source']}")
    b1, b256, big = r["batch1_value_grad"], r["batch256_value_grad"], r["values_1e5"]
    print(f"  value+grad batch 1   median {b1['median_us']:8.1f} us  p95 {b1['p95_us']:8.1f} us"
          f"   target <= {t['batch1_value_grad_us']:.0f} us: {ok(r['meets_targets']['batch1_value_grad'])}")
    print(f"  value      batch 1   median {r['batch1_value']['median_us']:8.1f} us  "
          f"p95 {r['batch1_value']['p95_us']:8.1f} us")
    print(f"  value+grad batch 256 median {b256['median_us']:8.1f} us  p95 {b256['p95_us']:8.1f} us"
          f"   ({b256['per_config_us']:.2f} us per configuration)")
    print(f"  10^5 values          median {big['median_ms']:8.2f} ms  ({big['values_per_s'] / 1e6:.1f} M/s)"
          f"   target <= {t['values_1e5_ms']:.0f} ms: {ok(r['meets_targets']['values_1e5'])}")
    d, fo = r["values_1e5_dense"], r["fold"]
    nets = ", ".join(f"{n['width']}-wide {'folded' if n['folded'] else 'dense'} ({n['gain']:.1f}x fewer "
                     f"multiply-adds{', estimated' if n['estimated'] else ''})" for n in fo["networks"])
    print(f"  10^5 values dense    median {d['median_ms']:8.2f} ms   folded / dense: "
          f"{d['folded_speedup']:.2f}x faster, max |difference| {d['max_abs_difference_folded']:.2g}")
    print(f"  fold (once per world) {fo['build_s'] * 1e3:.0f} ms: {nets}")
    bf = r["values_1e5_bf16"]
    print(f"  10^5 values bf16     median {bf['median_ms']:8.2f} ms  ({bf['speedup_vs_fp32']:.1f}x dense fp32)"
          f"   target: {ok(r['meets_targets']['values_1e5_bf16'])}; |bf16 - fp32| max "
          f"{bf['max_abs_deviation']:.2g}, 99.9% {bf['p999_abs_deviation']:.2g}")
    vg = r["value_grad_1e5"]
    print(f"  10^5 value+grad      median {vg['median_ms']:8.2f} ms   dense {vg['dense_median_ms']:.2f} ms")
    print(f"  torch threads {r['torch_threads']}, {r['cpu_count']} cores, {r['machine']}, "
          f"load average {r['load_average_1min']} (other processes distort the timings)")
    return 0
