"""Compiled kernels are never stale, wherever numba caches them (issue 10).

Each test copies the package into a temporary folder, compiles a small cross-module kernel
there (``robots/ik.py``'s damped least squares, which calls ``robots/dh.py``'s forward
kinematics), changes ``dh.py``'s flange position by 0.1 m, and runs again in a fresh
process: ``|fkine(ikine(p)) - p|`` must be ~0 with the new kinematics. Before issue 10 the
guard missed ``NUMBA_CACHE_DIR/robots_<sha>`` and ``~/.cache/numba`` and reported 0.1 m.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest

import teleadapt
from teleadapt import _cache

SRC = Path(teleadapt.__file__).resolve().parent

PROBE = r"""
import json, sys
import numpy as np
import teleadapt
from teleadapt.robots import ik, puma560
arm = puma560().locked(3)
q = np.array([0.3, -0.6, 2.0])
p = arm.fkine(q)
qlim, coupled, clim = arm.limits
q2 = np.empty(3); s = np.zeros((8, 3))
ik._ik_numeric(arm.chain, arm._work, p, q + 0.05, qlim, coupled, clim, q2, s[0:3], s[3], s[4])
print(json.dumps({"gap": float(np.linalg.norm(arm.fkine(q2) - p)), "x": float(p[0])}))
"""

OLD = "        out[r] = T[n, r, 0] * tool[0, 3] + T[n, r, 1] * tool[1, 3] + T[n, r, 2] * tool[2, 3] + T[n, r, 3]\n"
NEW = OLD.rstrip("\n") + " + (0.1 if r == 0 else 0.0)\n"

_NOBODY = 65534
_can_drop = hasattr(os, "geteuid") and os.geteuid() == 0 and shutil.which("setpriv") is not None


def _copy_pkg(tmp: Path) -> Path:
    root = tmp / "site"
    shutil.copytree(SRC, root / "teleadapt", ignore=shutil.ignore_patterns("__pycache__", "*.nb?"))
    return root


def _change_flange(root: Path) -> None:
    f = root / "teleadapt" / "robots" / "dh.py"
    text = f.read_text()
    assert OLD in text, "the probe's source change no longer applies to dh.py"
    f.write_text(text.replace(OLD, NEW))


def _run(root: Path, env_extra: dict, *, user: int | None = None, pre: str = "") -> tuple[dict, str]:
    import json

    env = {k: v for k, v in os.environ.items() if not k.startswith("NUMBA_")}
    env.update(PYTHONPATH=str(root), PYTHONDONTWRITEBYTECODE="1", **env_extra)
    cmd = [sys.executable, "-c", pre + PROBE]
    if user is not None:
        cmd = ["setpriv", f"--reuid={user}", f"--regid={user}", "--clear-groups", *cmd]
    r = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=300, cwd=root)
    assert r.returncode == 0, r.stderr[-3000:]
    return json.loads(r.stdout.strip().splitlines()[-1]), r.stderr


def _nb_files(d: Path) -> list[Path]:
    return sorted(p for p in d.rglob("*") if p.suffix in (".nbi", ".nbc")) if d.exists() else []


def _roundtrip(root: Path, env: dict, cache_root: Path, *, user: int | None = None) -> None:
    before, _ = _run(root, env, user=user)
    assert before["gap"] < 1e-9
    assert any("robots_" in str(p) or "robots" in p.parts for p in _nb_files(cache_root)), \
        f"the probe did not cache into {cache_root}"
    _change_flange(root)
    after, _ = _run(root, env, user=user)
    assert after["x"] == pytest.approx(before["x"] + 0.1, abs=1e-12)  # dh.py itself was recompiled
    assert after["gap"] < 1e-9, f"stale ik kernel: |fkine(ikine(p)) - p| = {after['gap']:.3g} m"
    stamps = list(cache_root.rglob(_cache.STAMP))
    assert stamps and all(s.read_text().strip() for s in stamps)


def test_locations_match_numbas_locators(tmp_path, monkeypatch):
    """Our folder names are numba's (its locator classes, asked directly)."""
    from numba.core import caching, config

    monkeypatch.setattr(config, "CACHE_DIR", str(tmp_path / "nc"))
    d = SRC / "robots"
    py = str(d / "dh.py")
    from teleadapt.robots import dh

    fn = dh.fkine_into.py_func
    ours = dict(_cache.cache_locations(d))
    assert str(ours["NUMBA_CACHE_DIR"]) == caching.UserProvidedCacheLocator(fn, py).get_cache_path()
    assert str(ours["in-tree"]) == caching.InTreeCacheLocator(fn, py).get_cache_path()
    assert str(ours["user-wide"]) == caching.UserWideCacheLocator(fn, py).get_cache_path()
    assert caching.CacheImpl._locator_classes[:3] == [caching.UserProvidedCacheLocator,
                                                       caching.InTreeCacheLocator, caching.UserWideCacheLocator]
    assert ours["user-wide"].name == "robots_" + hashlib.sha1(str(d).encode()).hexdigest()


def test_hash_covers_every_kernel_module_and_their_imports():
    names = {str(p.relative_to(_cache._PKG)) for p in _cache.kernel_sources()}
    for must in ("loop.py", "blocks/environment.py", "robots/dh.py", "robots/ik.py", "workspace.py", "_checks.py"):
        assert must in names
    assert "cli.py" not in names and "scenario.py" not in names


@pytest.mark.slow
def test_in_tree_pycache(tmp_path):
    root = _copy_pkg(tmp_path)
    _roundtrip(root, {"HOME": str(tmp_path / "home")}, root / "teleadapt")


@pytest.mark.slow
def test_numba_cache_dir(tmp_path):
    root = _copy_pkg(tmp_path)
    nc = tmp_path / "nc"
    _roundtrip(root, {"NUMBA_CACHE_DIR": str(nc), "HOME": str(tmp_path / "home")}, nc)
    assert not _nb_files(root / "teleadapt")  # numba used NUMBA_CACHE_DIR, not the tree


@pytest.mark.slow
def test_user_wide_cache(tmp_path):
    """A non-root user with a read-only install: numba falls back to ~/.cache/numba."""
    if _can_drop:  # root: run the probe as nobody, from a folder nobody can read but not write
        r = subprocess.run(["setpriv", f"--reuid={_NOBODY}", f"--regid={_NOBODY}", "--clear-groups",
                            sys.executable, "-c", "import numpy, numba"], capture_output=True, text=True,
                           timeout=120, cwd="/")
        if r.returncode != 0:
            # (a checkout under a folder only root may enter, e.g. mktemp -d: nobody cannot run
            # this interpreter's environment at all, so the read-only install cannot be probed)
            pytest.skip(f"user nobody cannot import numpy/numba from {sys.executable}: {r.stderr.strip()[-200:]}")
        base = Path(tempfile.mkdtemp(prefix="teleadapt-uw-"))
        os.chmod(base, 0o755)
    else:
        base = tmp_path
    try:
        root = _copy_pkg(base)
        home = base / "home"
        home.mkdir()
        if _can_drop:
            os.chown(home, _NOBODY, _NOBODY)
        env = {"HOME": str(home), "XDG_CACHE_HOME": str(home / ".cache")}
        user = _NOBODY if _can_drop else None
        cache_root = home / ".cache" / "numba"

        def lock(mode):
            if not _can_drop:
                for d, _, _ in os.walk(root):
                    os.chmod(d, mode)

        lock(0o555)
        before, _ = _run(root, env, user=user)
        assert before["gap"] < 1e-9
        assert _nb_files(cache_root), f"the probe did not cache into {cache_root}"
        lock(0o755)
        _change_flange(root)  # the install's owner changes it
        lock(0o555)
        after, _ = _run(root, env, user=user)
        lock(0o755)
        assert after["x"] == pytest.approx(before["x"] + 0.1, abs=1e-12)
        assert after["gap"] < 1e-9, f"stale ik kernel: |fkine(ikine(p)) - p| = {after['gap']:.3g} m"
        assert list(cache_root.rglob(_cache.STAMP))
        assert not _nb_files(root / "teleadapt")
    finally:
        if _can_drop:
            shutil.rmtree(base, ignore_errors=True)


_NO_TMP = (
    "import tempfile\n"
    "def _no(*a, **k):\n    raise OSError('no temporary folder')\n"
    "tempfile.gettempdir = lambda: '/nonexistent/tmp'\n"
    "tempfile.mkdtemp = _no\n"
)


@pytest.mark.slow
def test_no_writable_location(tmp_path):
    """No writable __pycache__, no NUMBA_CACHE_DIR, no writable home: runs, warns once, stays fresh."""
    root = _copy_pkg(tmp_path)
    for d in {p.parent for p in (root / "teleadapt").rglob("*.py")}:
        (d / "__pycache__").write_text("not a folder")  # blocks the in-tree cache even for root
    (tmp_path / "nocache").write_text("not a folder")
    tmpdir = tmp_path / "tmp"
    tmpdir.mkdir()
    env = {"HOME": str(tmp_path / "nocache"), "XDG_CACHE_HOME": str(tmp_path / "nocache"), "TMPDIR": str(tmpdir)}
    before, err = _run(root, env)
    assert before["gap"] < 1e-9
    warn = [ln for ln in err.splitlines() if "warning" in ln]
    assert len(warn) == 1 and "no writable numba cache location" in warn[0], err
    assert _nb_files(tmpdir)
    _change_flange(root)
    after, _ = _run(root, env)
    assert after["gap"] < 1e-9, f"stale ik kernel: |fkine(ikine(p)) - p| = {after['gap']:.3g} m"
    # not even a temporary folder: the kernels compile in memory
    r, err = _run(root, env, pre=_NO_TMP)
    assert r["gap"] < 1e-9
    warn = [ln for ln in err.splitlines() if "warning" in ln]
    assert len(warn) == 1 and "compiled in memory" in warn[0], err
