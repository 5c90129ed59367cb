"""Benchmark the exact (python-fcl), batched (numpy) and compiled (numba) collision checkers.

Throughput is counted in configuration x obstacle checks per second (self-collision is
reported separately, in configurations per second); agreement is the fraction of identical
verdicts on the same random configurations and obstacles. All run in the same process on
the same inputs, interleaved: each round times every checker once, so a speed-up is the
median over the rounds of the ratio within a round (paired: this machine's speed drifts by
1.5x within minutes, which a ratio of two separately taken bests would carry); the
throughputs are the best round's. The JSON also holds the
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
    repeats: int = 15,
) -> dict:
    """Measure both checkers on ``samples`` random configurations x ``obstacles`` obstacles.

    The exact checker runs on the first ``exact_samples`` configurations (it is the slow
    reference); agreement is measured on those. Every checker is warmed up, then timed in
    ``repeats`` rounds, each round running every checker once (module docstring).
    Throughputs are the best round's; ``speedup``, ``compiled_speedup`` and the self
    ratios are medians of the per-round ratios (``*_best``: ratios of the best rounds, as
    before). Returns a JSON-ready dict.
    """
    if repeats < 1:
        raise ValueError(f"repeats must be >= 1, got {repeats}")
    s = get(system_id)
    rng = np.random.default_rng(seed)
    n_obs = 1 if s.family == "offset" and obstacles < 1 else obstacles
    G = s.sample_obstacles(n_obs, rng)
    q = s.sample_uniform(samples, rng)
    batched, compiled, exact = BatchedChecker(s), CompiledChecker(s), ExactChecker(s)

    ne = min(exact_samples, samples)
    runs = {  # name -> (function, configurations)
        "batched": (lambda x: batched.collide_obstacles(x, G), q),
        "compiled": (lambda x: compiled.collide_obstacles(x, G), q),
        "exact": (lambda x: exact.collide_obstacles(x, G), q[:ne]),  # the reference
        "self_batched": (batched.collide_self, q),
        "self_compiled": (compiled.collide_self, q),
        "self_exact": (exact.collide_self, q[:ne]),
    }
    for f, x in runs.values():  # warm-up (compiled kernel's first call, FCL objects)
        f(x[:16])
    times = {k: [] for k in runs}
    out = {}
    for _ in range(repeats):
        for k, (f, x) in runs.items():
            t = time.perf_counter()
            out[k] = f(x)
            times[k].append(time.perf_counter() - t)
    T = {k: np.array(v) for k, v in times.items()}
    vb, vc, ve = out["batched"], out["compiled"], out["exact"]
    sb, sc, se = out["self_batched"], out["self_compiled"], out["self_exact"]
    t_b, t_c, t_exact = T["batched"].min(), T["compiled"].min(), T["exact"].min()
    t_self_b, t_self_c, t_self_e = T["self_batched"].min(), T["self_compiled"].min(), T["self_exact"].min()
    per_check = samples / ne  # the exact checker's batch is ne configurations

    def paired(fast: str, ref: str) -> float:
        """Median over the rounds of (reference time per configuration) / (fast one's)."""
        return float(np.median(T[ref] * per_check / T[fast]))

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
        "rounds": repeats,
        "speedup": paired("batched", "exact"),
        "compiled_speedup": paired("compiled", "exact"),
        "speedup_best": rate_b / rate_e,
        "compiled_speedup_best": rate_c / rate_e,
        "compiled_speedup_rounds": (T["exact"] * per_check / T["compiled"]).tolist(),
        "batched_self_configs_per_s": samples / t_self_b,
        "compiled_self_configs_per_s": samples / t_self_c,
        "exact_self_configs_per_s": ne / t_self_e,
        "self_speedup": paired("self_batched", "self_exact"),
        "compiled_self_speedup": paired("self_compiled", "self_exact"),
        "self_speedup_best": (samples / t_self_b) / (ne / t_self_e),
        "compiled_self_speedup_best": (samples / t_self_c) / (ne / t_self_e),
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
    p.add_argument("--rounds", type=int, default=15,
                   help="timing rounds, each running every checker once (speed-ups: median of the rounds)")
    p.add_argument("--json", action="store_true", help="print JSON")


def run(args: argparse.Namespace) -> int:
    if args.samples < 1 or args.obstacles < 1 or args.exact_samples < 1 or args.rounds < 1:
        raise ValueError("--samples, --obstacles, --exact-samples and --rounds must be positive")
    r = bench_collision(args.system, args.samples, args.obstacles, args.exact_samples, args.seed,
                        repeats=args.rounds)
    if args.json:
        print(json.dumps(r, indent=2))
        return 0
    print(f"system {r['system']}: {r['samples']} configurations x {r['obstacles']} obstacles, {r['threads']} threads")
    lo, hi = np.percentile(r["compiled_speedup_rounds"], [25, 75])
    print(f"  compiled {r['compiled_checks_per_s'] / 1e6:10.2f} M checks/s   speed-up {r['compiled_speedup']:.0f}x "
          f"(median of {r['rounds']} rounds, quartiles {lo:.0f}-{hi:.0f}x)")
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
