"""Benchmark the exact (python-fcl) and batched (numpy) collision checkers of one system.

Throughput is counted in configuration x obstacle checks per second (self-collision is
reported separately, in configurations per second); agreement is the fraction of identical
verdicts on the same random configurations and obstacles. Both run in the same process on
the same inputs, so the speed-up is a ratio measured in one run.
"""

from __future__ import annotations

import argparse
import json
import platform
import time

import numpy as np

from nscdf.collision import BatchedChecker, ExactChecker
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
    reference); agreement is measured on those. Returns a JSON-ready dict.
    """
    s = get(system_id)
    rng = np.random.default_rng(seed)
    n_obs = 1 if s.family == "offset" and obstacles < 1 else obstacles
    G = s.sample_obstacles(n_obs, rng)
    q = s.sample_uniform(samples, rng)
    batched, exact = BatchedChecker(s), ExactChecker(s)
    batched.collide_obstacles(q[:64], G)  # warm-up

    best = np.inf
    for _ in range(repeats):
        t = time.perf_counter()
        vb = batched.collide_obstacles(q, G)
        best = min(best, time.perf_counter() - t)
    t = time.perf_counter()
    sb = batched.collide_self(q)
    t_self_b = time.perf_counter() - t

    ne = min(exact_samples, samples)
    t = time.perf_counter()
    ve = exact.collide_obstacles(q[:ne], G)
    t_exact = time.perf_counter() - t
    t = time.perf_counter()
    se = exact.collide_self(q[:ne])
    t_self_e = time.perf_counter() - t

    rate_b = samples * n_obs / best
    rate_e = ne * n_obs / t_exact
    return {
        "system": system_id,
        "samples": samples,
        "obstacles": n_obs,
        "exact_samples": ne,
        "batched_checks_per_s": rate_b,
        "exact_checks_per_s": rate_e,
        "speedup": rate_b / rate_e,
        "batched_self_configs_per_s": samples / t_self_b,
        "exact_self_configs_per_s": ne / t_self_e,
        "self_speedup": (samples / t_self_b) / (ne / t_self_e),
        "agreement_obstacles": float((vb[:ne] == ve).mean()),
        "mismatches_obstacles": int((vb[:ne] != ve).sum()),
        "agreement_self": float((sb[:ne] == se).mean()),
        "mismatches_self": int((sb[:ne] != se).sum()),
        "fraction_colliding": float(ve.mean()),
        "fraction_self_colliding": float(se.mean()),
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
    print(f"system {r['system']}: {r['samples']} configurations x {r['obstacles']} obstacles")
    print(f"  batched  {r['batched_checks_per_s'] / 1e6:10.2f} M checks/s")
    print(f"  exact    {r['exact_checks_per_s'] / 1e6:10.4f} M checks/s   speed-up {r['speedup']:.0f}x")
    print(f"  agreement {r['agreement_obstacles'] * 100:.4f} % ({r['mismatches_obstacles']} mismatches of {r['exact_samples'] * r['obstacles']})")
    print(f"  self: batched {r['batched_self_configs_per_s'] / 1e6:.2f} M configs/s, exact "
          f"{r['exact_self_configs_per_s'] / 1e3:.1f} k configs/s, speed-up {r['self_speedup']:.0f}x, "
          f"agreement {r['agreement_self'] * 100:.4f} %")
    return 0
