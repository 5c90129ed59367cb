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

:func:`make_caches_process_safe` (also run on import) closes a race of numba's cache between
processes (numba issue #4807, open): an index file maps each overload's key (signature,
target, bytecode) to a data file numbered in order of creation, and two processes that
compile different overloads of one function at once (test workers, the generation stage's
workers, two scripts) can both take number 1, so that the index names one overload's key and
the data file holds the other's code. A later process then runs the wrong machine code for
its arguments, silently: on a fresh cache, the mr obstacle dataset of a ``dvc repro`` came
out with no colliding configuration at all (2026-12-24, its stage's workers compiling beside
a session script that compiled the same checker kernels for other robots). Patched, a data
file is named by a digest of its key, so a name never holds another overload's code, and the
index is read, updated and written under an exclusive file lock, so no process drops
another's entry; an entry whose name is not its key's digest (made before the patch) is not
loaded.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
from pathlib import Path

__all__ = ["STAMP_NAME", "invalidate_stale_caches", "make_caches_process_safe",
           "numba_sources_digest"]

#: the digest of the sources the caches were made from, in ``<package>/__pycache__``
STAMP_NAME = "numba-sources.sha256"
_CACHE_SUFFIXES = (".nbi", ".nbc")
#: part of the digest: caches written before :func:`make_caches_process_safe` are dropped once
_CACHE_FORMAT = b"nscdf numba caches: data files named by key digest\0"


def numba_sources_digest(package_dir: Path) -> str:
    """SHA-256 over the relative path and contents of every ``.py`` file under
    ``package_dir`` that imports numba, in sorted path order."""
    h = hashlib.sha256(_CACHE_FORMAT)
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


def _data_name(cache_file, key) -> str:
    """The data file of ``key``: the index name's stem and a digest of the key's ``repr``
    (numba types print their unique names, so the same key gives the same name in every
    process)."""
    stem = os.path.basename(cache_file._index_path)[: -len(".nbi")]
    return f"{stem}.{hashlib.sha256(repr(key).encode()).hexdigest()[:24]}.nbc"


@contextlib.contextmanager
def _index_lock(index_path: str):
    """An exclusive lock on ``<index>.lock`` (``fcntl``; without it, no lock: entries may
    then be dropped, which costs a recompilation, never a wrong load)."""
    try:
        import fcntl
    except ImportError:  # not POSIX
        yield
        return
    with open(index_path + ".lock", "a+b") as f:
        fcntl.flock(f, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)


def _save(self, key, data) -> None:
    name = _data_name(self, key)
    self._save_data(name, data)  # numba writes a temporary file and renames it
    with _index_lock(self._index_path):
        overloads = self._load_index()
        if overloads.get(key) != name:
            overloads[key] = name
            self._save_index(overloads)


def _load(self, key):
    name = self._load_index().get(key)
    if name is None or name != _data_name(self, key):
        return None  # not cached, or an entry of numba's own numbering: compile afresh
    try:
        return self._load_data(name)
    except OSError:  # removed while the index still names it
        return None


def make_caches_process_safe() -> bool:
    """Make numba's cache files safe for concurrent processes (see the module docstring) by
    replacing ``numba.core.caching.IndexDataCacheFile.save`` and ``load``; idempotent.
    Returns False (nothing replaced) for a numba whose cache class lacks the methods the
    replacements use."""
    from numba.core import caching

    cls = caching.IndexDataCacheFile
    if getattr(cls, "_nscdf_process_safe", False):
        return True
    needed = ("save", "load", "_load_index", "_save_index", "_load_data", "_save_data")
    if not all(callable(getattr(cls, name, None)) for name in needed):
        return False
    cls.save, cls.load = _save, _load
    cls._nscdf_process_safe = True
    return True
