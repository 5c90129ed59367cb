"""Keep numba's on-disk caches of this package consistent with its sources.

numba (``@njit(cache=True)``) stores a compiled function next to its source file
(``__pycache__/*.nbi`` index, ``*.nbc`` code) and reuses it while *that file* is unchanged
(its modification time and size). The compiled code also contains every jitted function it
calls, from any module, but changes to those other files are not detected (numba issues
#1833 and #9483): after an edit of, say, ``nscdf/collision/compiled.py`` alone, the cached
one-call query of ``nscdf/plan/_fused.py`` would keep running the old checker kernels,
silently. This happens with an editable install after ``git pull`` or a local change.

:func:`invalidate_stale_caches` (run once when ``nscdf`` is imported, before anything is
compiled or loaded) hashes the sources of the package's modules that use numba; when the
digest differs from the one recorded with the caches, it deletes the package's numba cache
files, so every jitted function is compiled afresh (and cached again) on first use. It
covers numba's default cache location (the package's own ``__pycache__`` directories);
where those are not writable numba keeps its caches elsewhere and this guard does nothing.
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

__all__ = ["STAMP_NAME", "invalidate_stale_caches", "numba_sources_digest"]

#: the digest of the sources the caches were made from, in ``<package>/__pycache__``
STAMP_NAME = "numba-sources.sha256"
_CACHE_SUFFIXES = (".nbi", ".nbc")


def numba_sources_digest(package_dir: Path) -> str:
    """SHA-256 over the relative path and contents of every ``.py`` file under
    ``package_dir`` that imports numba, in sorted path order."""
    h = hashlib.sha256()
    for path in sorted(package_dir.rglob("*.py")):
        data = path.read_bytes()
        if b"numba" not in data:
            continue
        h.update(path.relative_to(package_dir).as_posix().encode())
        h.update(b"\0")
        h.update(data)
        h.update(b"\0")
    return h.hexdigest()


def invalidate_stale_caches(package_dir: str | os.PathLike) -> int:
    """Delete the numba cache files under ``package_dir`` unless they were made from the
    current sources (see the module docstring); record the current digest.

    Returns:
        The number of cache files deleted (0 when the caches are current, or when the
        package directory is not writable).
    """
    package_dir = Path(package_dir)
    stamp = package_dir / "__pycache__" / STAMP_NAME
    digest = numba_sources_digest(package_dir)
    try:
        if stamp.read_text().strip() == digest:
            return 0
    except OSError:
        pass  # no stamp yet: caches of unknown origin
    if not os.access(package_dir, os.W_OK):
        return 0
    removed = 0
    for cache_dir in package_dir.rglob("__pycache__"):
        for f in cache_dir.iterdir():
            if f.suffix in _CACHE_SUFFIXES:
                try:
                    f.unlink()
                    removed += 1
                except FileNotFoundError:  # another process cleaned it first
                    pass
    stamp.parent.mkdir(exist_ok=True)
    tmp = stamp.with_name(f"{STAMP_NAME}.{os.getpid()}.tmp")
    tmp.write_text(digest + "\n")
    os.replace(tmp, stamp)  # atomic: a concurrent import reads the old or the new stamp
    return removed
