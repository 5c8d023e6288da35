"""Keep numba's on-disk cache honest.

numba's ``cache=True`` keys a compiled function on its own source file only: when a
function it calls (an inlined block kernel in another module) changes, the cached loop
keeps running the old code. At import this module hashes the package's sources and, when
they changed since the cache was written, removes the package's cached kernels so they
are compiled afresh. Installed (unchanging) packages pay one hash of ~40 small files.
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

_PKG = Path(__file__).resolve().parent
_STAMP = "teleadapt-sources.sha256"


def source_hash() -> str:
    """Hash of every package module that defines compiled kernels (``@njit``)."""
    h = hashlib.sha256()
    for p in sorted(_PKG.rglob("*.py")):
        data = p.read_bytes()
        if b"@njit" not in data:
            continue
        h.update(str(p.relative_to(_PKG)).encode())
        h.update(data)
    return h.hexdigest()


def _cache_dirs() -> list[Path]:
    dirs = [d for d in _PKG.rglob("__pycache__") if d.is_dir()]
    env = os.environ.get("NUMBA_CACHE_DIR")
    if env and Path(env).is_dir():
        dirs.append(Path(env))
    return dirs


def clear() -> int:
    """Delete every numba cache file of the package; returns how many were removed."""
    n = 0
    for d in _cache_dirs():
        for f in list(d.rglob("*.nbi")) + list(d.rglob("*.nbc")):
            if d == _PKG or _PKG in f.parents or "teleadapt" in f.name or "teleadapt" in str(f.parent):
                try:
                    f.unlink()
                    n += 1
                except OSError:
                    pass
    return n


def ensure_fresh() -> None:
    """Clear stale compiled kernels if the sources changed since they were cached."""
    try:
        stamp_dir = _PKG / "__pycache__"
        stamp = stamp_dir / _STAMP
        now = source_hash()
        if stamp.is_file() and stamp.read_text().strip() == now:
            return
        clear()
        stamp_dir.mkdir(exist_ok=True)
        tmp = stamp.with_suffix(".tmp")
        tmp.write_text(now)
        os.replace(tmp, stamp)
    except OSError:
        # read-only install: sources cannot change under us, nothing to do
        pass
