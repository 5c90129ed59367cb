"""nscdf: learned signed configuration distance functions and the PBRM planner."""

from pathlib import Path as _Path

from nscdf import _numba_cache

_numba_cache.make_caches_process_safe()  # before anything is compiled or loaded
try:  # before any cached numba function of the package is compiled or loaded
    _numba_cache.invalidate_stale_caches(_Path(__file__).parent)
except OSError:  # housekeeping only: numba recompiles what it cannot load
    pass

from nscdf.world import Obstacle, World

__version__ = "0.1.0"
__all__ = ["Obstacle", "World", "__version__"]
