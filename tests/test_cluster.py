"""Shards spread with Hydra's submitit launcher (local executor) equal the stage's shards."""

from __future__ import annotations

import hashlib
import subprocess
import sys
from pathlib import Path

import pytest

from nscdf.scdf.generation import generate_family

PARAMS = """
seed: 3
scale: quick
systems:
  obstacles:
    sc3: {rho: [0.15, 0.55], z: [0.0, 0.6], r: [0.03, 0.10]}
scales:
  quick:
    generate:
      per_system:
        sc3: {n_obstacles: 6, n_samples: 32, grid: 8}
generate: {shard_size: 3, n_workers: 1, refine: true, n_iter: 6}
"""


def _digest(p: Path) -> str:
    return hashlib.sha256(p.read_bytes()).hexdigest()


@pytest.mark.timeout(300)
def test_submitit_local_shards_equal_stage_shards(tmp_path):
    params = tmp_path / "params.yaml"
    params.write_text(PARAMS)
    cmd = [
        sys.executable, "-m", "nscdf.scdf.cluster", "--multirun", "hydra/launcher=submitit_local",
        f"hydra.sweep.dir={tmp_path / 'multirun'}", "hydra.launcher.timeout_min=5",
        f"params={params}", f"data_root={tmp_path / 'cluster'}", "system=sc3", "family=sphere",
        "shard=0,1",
    ]
    out = subprocess.run(cmd, check=False, capture_output=True, text=True, timeout=280, cwd=tmp_path)
    assert out.returncode == 0, out.stderr[-2000:]
    cl = tmp_path / "cluster" / "sc3" / "sphere"
    assert sorted(p.name for p in cl.glob("shard-*.parquet")) == ["shard-00000.parquet", "shard-00001.parquet"]
    # the stage with the same params produces byte-identical shards
    ref = tmp_path / "stage"
    generate_family("sc3", "sphere", ref, n_obstacles=6, n_samples=32, grid=8, shard_size=3, seed=3,
                    obstacle_ranges={"rho": [0.15, 0.55], "z": [0.0, 0.6], "r": [0.03, 0.10]},
                    n_workers=1, refine=True, n_iter=6)
    for name in ("shard-00000.parquet", "shard-00001.parquet"):
        assert _digest(cl / name) == _digest(ref / name)
    # and, given the cluster's shards, the stage skips them and only writes the card
    card = generate_family("sc3", "sphere", cl, n_obstacles=6, n_samples=32, grid=8, shard_size=3, seed=3,
                           obstacle_ranges={"rho": [0.15, 0.55], "z": [0.0, 0.6], "r": [0.03, 0.10]},
                           n_workers=1, refine=True, n_iter=6)
    assert card["n_shards_generated"] == 0 and (cl / "card.json").is_file()


def test_shard_out_of_range_is_a_clear_error(tmp_path):
    from nscdf.scdf.cluster import ShardJob, run_job

    params = tmp_path / "params.yaml"
    params.write_text(PARAMS)
    with pytest.raises(ValueError, match="shard 7 out of range: the dataset has 2 shards"):
        run_job(ShardJob(system="sc3", family="sphere", shard=7, params=str(params), data_root=str(tmp_path)))
