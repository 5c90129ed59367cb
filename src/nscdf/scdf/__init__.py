"""nscdf.scdf: numerical signed configuration distances (paper App. A) and datasets.

Main entry points: :func:`nscdf.scdf.numerical.signed_distances` (one obstacle) and
:func:`nscdf.scdf.dataset.generate_dataset` (a resumable, sharded dataset).
"""

from nscdf.scdf.dataset import generate_dataset, generate_shard, load_dataset
from nscdf.scdf.numerical import brute_force_reference, signed_distances

__all__ = [
    "brute_force_reference",
    "generate_dataset",
    "generate_shard",
    "load_dataset",
    "signed_distances",
]
