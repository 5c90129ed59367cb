"""Spread dataset shards over a cluster with Hydra's submitit launcher.

Each Hydra job generates one shard of ``data/<system>/<family>`` with exactly the seed and
parameters of the `generate` stage (shard k: ``SeedSequence(seed + family index,
spawn_key=(k,))``), so after the jobs finish, ``dvc repro generate@<system>-<family>`` finds
the shards complete, skips them and only writes ``card.json``. On SLURM::

    python -m nscdf.scdf.cluster --multirun hydra/launcher=submitit_slurm \\
        hydra.launcher.partition=cpu hydra.launcher.cpus_per_task=1 \\
        system=sc4 family=sphere shard='range(0,256)' scale=paper

Locally (what the tests run): ``hydra/launcher=submitit_local``. ``params`` points at the
project's params.yaml; ``scale`` and further ``overrides`` are applied on top of it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import hydra
from hydra.core.config_store import ConfigStore

__all__ = ["ShardJob", "run_job"]


@dataclass
class ShardJob:
    system: str = "sc3"
    family: str = "sphere"
    shard: int = 0
    scale: str = "quick"
    params: str = "params.yaml"
    data_root: str = "data"
    overrides: list[str] = field(default_factory=list)


ConfigStore.instance().store(name="shard_job", node=ShardJob)


def run_job(job: ShardJob) -> dict:
    """Generate one shard as the `generate` stage would; returns what was done."""
    from nscdf.config import load_params
    from nscdf.scdf.dataset import make_specs, run_shard, shard_path
    from nscdf.scdf.generation import family_sizes
    from nscdf.scdf.labelling import SystemLabeller, families

    cfg = load_params([f"scale={job.scale}", *job.overrides], path=job.params)
    per = family_sizes(cfg.scales[cfg.scale].generate.per_system[job.system], job.family)
    g = cfg.generate
    ranges = {k: list(v) for k, v in cfg.systems.obstacles[job.system].items()}
    lab = SystemLabeller(job.system, job.family, per["grid"], ranges, threads=1)
    seed = int(cfg.seed) + families(job.system).index(job.family)
    specs = make_specs(per["n_obstacles"], per["n_samples"], per["grid"], int(g.shard_size), seed,
                       lab.dof, lab.n_geom, bool(g.refine), int(g.n_iter),
                       float(g.get("boundary_fraction", 0.0)), float(g.get("boundary_noise", 1.0)))
    if not 0 <= job.shard < len(specs):
        raise ValueError(f"shard {job.shard} out of range: the dataset has {len(specs)} shards")
    out = Path(job.data_root) / job.system / job.family
    written = run_shard(specs[job.shard], out, lab.sample_obstacles if lab.n_geom else None,
                        lab.label_grid, lab.label_points, lab.lower, lab.upper)
    return {"shard": job.shard, "path": str(shard_path(out, job.shard)), "written": written}


@hydra.main(version_base="1.3", config_name="shard_job")
def main(job: ShardJob) -> dict:
    return run_job(job)


if __name__ == "__main__":
    main()
