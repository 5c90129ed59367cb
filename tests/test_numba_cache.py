"""The guard that keeps numba's on-disk caches consistent with the package's sources."""

from __future__ import annotations

import os
from pathlib import Path


def test_numba_caches_are_dropped_when_any_numba_source_changes(tmp_path):
    """``nscdf._numba_cache.invalidate_stale_caches``: numba reuses a cached function while
    its own file is unchanged, even if a jitted function it calls from another file changed;
    the guard deletes every cache file of the package when any source that uses numba
    changed (not when the caches are current, nor for a file without numba), and records
    the new digest atomically. The package itself is guarded on import."""
    import nscdf
    from nscdf._numba_cache import STAMP_NAME, invalidate_stale_caches

    pkg = tmp_path / "pkg"
    (pkg / "sub" / "__pycache__").mkdir(parents=True)
    (pkg / "__pycache__").mkdir()
    (pkg / "kernels.py").write_text("from numba import njit\n")
    (pkg / "sub" / "fused.py").write_text("import numba\n")
    (pkg / "plain.py").write_text("x = 1\n")

    def caches():
        for d in (pkg / "__pycache__", pkg / "sub" / "__pycache__"):
            (d / "m.f-1.py311.nbi").write_bytes(b"i")
            (d / "m.f-1.py311.1.nbc").write_bytes(b"c")
        (pkg / "sub" / "__pycache__" / "fused.cpython-311.pyc").write_bytes(b"p")

    def left():
        return sorted(p.name for p in pkg.rglob("*.nb?"))

    caches()
    assert invalidate_stale_caches(pkg) == 4  # no stamp: caches of unknown origin
    assert left() == [] and (pkg / "sub" / "__pycache__" / "fused.cpython-311.pyc").exists()
    stamp = (pkg / "__pycache__" / STAMP_NAME).read_text()
    caches()
    assert invalidate_stale_caches(pkg) == 0 and len(left()) == 4  # current: kept
    (pkg / "plain.py").write_text("x = 2\n")  # no numba in it
    assert invalidate_stale_caches(pkg) == 0 and len(left()) == 4
    (pkg / "kernels.py").write_text("from numba import njit  # changed\n")
    assert invalidate_stale_caches(pkg) == 4 and left() == []
    assert (pkg / "__pycache__" / STAMP_NAME).read_text() != stamp
    assert not list(pkg.rglob("*.tmp"))
    # the installed package was checked on import: its stamp is the digest of its sources
    from nscdf._numba_cache import numba_sources_digest

    root = Path(nscdf.__file__).parent
    if os.access(root, os.W_OK):
        assert (root / "__pycache__" / STAMP_NAME).read_text().strip() == numba_sources_digest(root)
