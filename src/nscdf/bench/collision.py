"""Benchmark the exact (python-fcl), batched (numpy) and compiled (numba) collision checkers.

Throughput is counted in configuration x obstacle checks per second (self-collision is
reported separately, in configurations per second); agreement is the fraction of identical
verdicts on the same random configurations and obstacles. All run in the same process on
the same inputs, so the speed-ups are ratios measured in one run. The JSON also holds the
small-batch table (``in_collision`` time per configuration at batch sizes 1..4096, one
thread, 3 obstacles) that decides which checker is the fastest.
"""

from __future__ import annotations

import argparse
import json
import platform
import time

import numpy as np

from nscdf import Obstacle, World
from nscdf.collision import BatchedChecker, CompiledChecker, ExactChecker
from nscdf.collision.hybrid import measure_batch_sizes
from nscdf.systems import get


def bench_collision(
    system_id: str,
    samples: int = 20000,
    obstacles: int = 64,
    exact_samples: int = 2000,
    seed: int = 0,
    repeats: int = 3,
) -> dict:
    """Measure both checkers on ``samples`` random configurations x ``obstacles`` obstacles.

    The exact checker runs on the first ``exact_samples`` configurations (it is the slow
    reference); agreement is measured on those. Every checker is warmed up and timed as the
    best of ``repeats`` runs. Returns a JSON-ready dict.
    """
    s = get(system_id)
    rng = np.random.default_rng(seed)
    n_obs = 1 if s.family == "offset" and obstacles < 1 else obstacles
    G = s.sample_obstacles(n_obs, rng)
    q = s.sample_uniform(samples, rng)
    batched, compiled, exact = BatchedChecker(s), CompiledChecker(s), ExactChecker(s)

    def best_of(f, x: np.ndarray) -> tuple[float, np.ndarray]:
        f(x[:16])  # warm-up (compiled kernel's first call, FCL objects and managers)
        best, out = np.inf, None
        for _ in range(repeats):
            t = time.perf_counter()
            out = f(x)
            best = min(best, time.perf_counter() - t)
        return best, out

    t_b, vb = best_of(lambda x: batched.collide_obstacles(x, G), q)
    t_c, vc = best_of(lambda x: compiled.collide_obstacles(x, G), q)
    t_self_b, sb = best_of(batched.collide_self, q)
    t_self_c, sc = best_of(compiled.collide_self, q)

    ne = min(exact_samples, samples)
    t_exact, ve = best_of(lambda x: exact.collide_obstacles(x, G), q[:ne])  # the reference
    t_self_e, se = best_of(exact.collide_self, q[:ne])

    rate_b, rate_c = samples * n_obs / t_b, samples * n_obs / t_c
    rate_e = ne * n_obs / t_exact
    k = 1 if s.family == "offset" else 3
    world = World(system_id, [Obstacle(s.family, g) for g in G[:k]])
    sizes = measure_batch_sizes(s, world, rng=np.random.default_rng(seed + 1))
    return {
        "system": system_id,
        "samples": samples,
        "obstacles": n_obs,
        "exact_samples": ne,
        "batched_checks_per_s": rate_b,
        "compiled_checks_per_s": rate_c,
        "exact_checks_per_s": rate_e,
        "speedup": rate_b / rate_e,
        "compiled_speedup": rate_c / rate_e,
        "batched_self_configs_per_s": samples / t_self_b,
        "compiled_self_configs_per_s": samples / t_self_c,
        "exact_self_configs_per_s": ne / t_self_e,
        "self_speedup": (samples / t_self_b) / (ne / t_self_e),
        "compiled_self_speedup": (samples / t_self_c) / (ne / t_self_e),
        "agreement_obstacles": float((vb[:ne] == ve).mean()),
        "mismatches_obstacles": int((vb[:ne] != ve).sum()),
        "compiled_mismatches_obstacles": int((vc[:ne] != ve).sum()),
        "compiled_vs_batched_mismatches": int((vc != vb).sum()) + int((sc != sb).sum()),
        "agreement_self": float((sb[:ne] == se).mean()),
        "mismatches_self": int((sb[:ne] != se).sum()),
        "compiled_mismatches_self": int((sc[:ne] != se).sum()),
        "fraction_colliding": float(ve.mean()),
        "fraction_self_colliding": float(se.mean()),
        "batch_size_us_per_config": {str(n): row for n, row in sizes.items()},
        "threads": batched.n_threads,
        "machine": platform.machine(),
        "seed": seed,
    }


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--system", required=True, help="system id (nscdf systems lists them)")
    p.add_argument("--samples", type=int, default=20000, help="random configurations (batched)")
    p.add_argument("--obstacles", type=int, default=64, help="random obstacles of the system's family")
    p.add_argument("--exact-samples", type=int, default=2000, help="configurations for the exact checker")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", action="store_true", help="print JSON")


def run(args: argparse.Namespace) -> int:
    if args.samples < 1 or args.obstacles < 1 or args.exact_samples < 1:
        raise ValueError("--samples, --obstacles and --exact-samples must be positive")
    r = bench_collision(args.system, args.samples, args.obstacles, args.exact_samples, args.seed)
    if args.json:
        print(json.dumps(r, indent=2))
        return 0
    print(f"system {r['system']}: {r['samples']} configurations x {r['obstacles']} obstacles, {r['threads']} threads")
    print(f"  compiled {r['compiled_checks_per_s'] / 1e6:10.2f} M checks/s   speed-up {r['compiled_speedup']:.0f}x")
    print(f"  batched  {r['batched_checks_per_s'] / 1e6:10.2f} M checks/s   speed-up {r['speedup']:.0f}x")
    print(f"  exact    {r['exact_checks_per_s'] / 1e6:10.4f} M checks/s")
    n = r["exact_samples"] * r["obstacles"]
    print(f"  mismatches against exact: compiled {r['compiled_mismatches_obstacles']}, batched "
          f"{r['mismatches_obstacles']} of {n}; compiled vs batched {r['compiled_vs_batched_mismatches']}")
    print(f"  self: compiled {r['compiled_self_configs_per_s'] / 1e6:.2f} M configs/s ({r['compiled_self_speedup']:.0f}x), "
          f"batched {r['batched_self_configs_per_s'] / 1e6:.2f} M ({r['self_speedup']:.0f}x), exact "
          f"{r['exact_self_configs_per_s'] / 1e3:.1f} k configs/s; mismatches compiled "
          f"{r['compiled_mismatches_self']}, batched {r['mismatches_self']}")
    print("  in_collision, us per configuration (1 thread, small world): batch  exact  batched  compiled")
    for size, row in r["batch_size_us_per_config"].items():
        print(f"    {int(size):6d} {row['exact']:8.2f} {row['batched']:8.2f} {row['compiled']:8.2f}")
    return 0
