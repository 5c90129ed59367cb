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


_MODULE = '''
from numba import njit


@njit(cache=True)
def f(x):
    s = x[0] * 0
    for i in range(x.shape[0]):
        s += x[i] * x[i] + 1
    return s
'''

_WORKER = '''
import os, sys, time
import nscdf  # replaces numba's cache save and load (nscdf._numba_cache)
import numpy as np
sys.path.insert(0, sys.argv[1])
import mod
ready = os.path.join(sys.argv[1], "ready-" + sys.argv[2])
open(ready, "w").close()
t0 = time.time()  # all workers compile at once
while (len([n for n in os.listdir(sys.argv[1]) if n.startswith("ready-")]) < int(sys.argv[3])
       and time.time() - t0 < 60):
    time.sleep(0.001)
print(mod.f(np.arange(5).astype(sys.argv[2])))
'''

_TYPES = ("float64", "int64", "float32", "int32", "complex128", "int16")


def test_processes_compiling_overloads_at_once_keep_the_cache_consistent(tmp_path):
    """numba issue #4807: processes saving different overloads of one cached function at
    the same moment could drop each other's index entries and leave an index naming one
    overload's key for a data file holding another's code (seen in this project: a dataset
    labelled by the wrong checker code). With ``nscdf`` imported, six processes compiling
    six overloads at once leave an index with all six in distinct data files, and a fresh
    process loads each from the cache (nothing compiled) with the right result."""
    import pickle
    import subprocess
    import sys

    (tmp_path / "mod.py").write_text(_MODULE)
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "cache")}
    for rnd in range(2):
        for p in tmp_path.glob("ready-*"):
            p.unlink()
        procs = [subprocess.Popen([sys.executable, "-c", _WORKER, str(tmp_path), t,
                                   str(len(_TYPES))], env=env, stdout=subprocess.PIPE,
                                  stderr=subprocess.PIPE, text=True)
                 for t in _TYPES]
        runs = [p.communicate(timeout=240) for p in procs]
        assert all(p.returncode == 0 for p in procs), [err for _, err in runs]
        want = [out.strip() for out, _ in runs]
        (index,) = (tmp_path / "cache").rglob("*.nbi")
        with open(index, "rb") as fh:
            pickle.load(fh)  # numba's version
            _stamp, overloads = pickle.loads(fh.read())
        assert len(overloads) == len(_TYPES)
        assert len(set(overloads.values())) == len(_TYPES)
        check = ("import nscdf, sys, numpy as np; sys.path.insert(0, sys.argv[1]); import mod; "
                 f"print([str(mod.f(np.arange(5).astype(t))) for t in {_TYPES!r}]); "
                 "s = mod.f.stats; "
                 "print(sum(s.cache_misses.values()), sum(s.cache_hits.values()))")
        done = subprocess.run([sys.executable, "-c", check, str(tmp_path)], env=env, text=True,
                              capture_output=True, timeout=240, check=False)
        assert done.returncode == 0, done.stderr
        out = done.stdout.splitlines()
        assert out[0] == str(want) and want[0] == "35.0"
        assert out[1] == f"0 {len(_TYPES)}"  # every overload loaded, none compiled
        if rnd == 0:  # a second race, from an empty cache again
            for p in (tmp_path / "cache").rglob("*.nb?"):
                p.unlink()


def test_cache_entries_are_named_by_their_key(tmp_path):
    """A data file's name is a digest of its key, so no name can hold another overload's
    code, and an index entry of numba's own numbering (what the race left) is not loaded."""
    from numba.core.caching import IndexDataCacheFile

    from nscdf._numba_cache import _data_name, make_caches_process_safe

    assert make_caches_process_safe() and make_caches_process_safe()  # idempotent
    assert IndexDataCacheFile._nscdf_process_safe

    cf = IndexDataCacheFile(str(tmp_path), "mod.f-3.py311", source_stamp=(1.0, 10))
    ka, kb = ("(int64,)", "magic", ("a", "")), ("(float64,)", "magic", ("a", ""))
    assert _data_name(cf, ka) != _data_name(cf, kb)
    assert _data_name(cf, ka) == _data_name(cf, ka)
    assert _data_name(cf, ka).startswith("mod.f-3.py311.") and _data_name(cf, ka).endswith(".nbc")
    cf.save(ka, ("code of", ka))
    cf.save(kb, ("code of", kb))
    assert cf.load(ka) == ("code of", ka) and cf.load(kb) == ("code of", kb)
    # the race's result under numba's numbering: kb's entry names a file holding ka's code
    cf._save_data("mod.f-3.py311.1.nbc", ("code of", ka))
    cf._save_index({ka: _data_name(cf, ka), kb: "mod.f-3.py311.1.nbc"})
    assert cf.load(kb) is None  # compiled afresh, not run as ka's code
    assert cf.load(ka) == ("code of", ka)
