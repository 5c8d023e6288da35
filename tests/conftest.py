"""Session-wide settings of the test suite.

* One BLAS thread in this process and in every process it starts (set before numpy loads,
  then enforced through threadpoolctl on what is already loaded): every matrix the tests
  hand to BLAS is tiny, and OpenBLAS's thread pool hung in ``scipy.linalg.expm`` on the
  2-core CI machine (``teleadapt._threads``). A hang in native code holds the GIL, where
  pytest-timeout's timer cannot run: ``faulthandler_timeout`` (pyproject) dumps every
  thread's stack from C and ends the run instead.
* The loop's kernels compile once per session, in the background (``tests/_warm_kernels.py``),
  while the tests that do not need them run first (``LOOP_FREE``, then the longest files,
  so that two workers finish together); a test of any other file waits for the compile.
* Progress that survives a killed run: a test (or its setup) that takes more than
  ``SLOW_S`` seconds writes its time and the session's elapsed time next to its dot, so a CI
  log cut off by the job's time limit still says where the time went.
"""

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import fcntl  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
import pytest  # noqa: E402

from teleadapt._threads import single_thread_blas  # noqa: E402

single_thread_blas()

SLOW_S = 20.0
_T0 = time.monotonic()


_config = None

#: test files that never run the compiled loop: they go first, beside the background compile
LOOP_FREE = ("tests/blocks/", "tests/robots/", "tests/test_kernel_cache.py", "tests/test_ci_guards.py",
             "tests/test_scenario.py", "tests/test_metrics_steady.py")
#: the longest of the others (measured), started first so that the workers end together
LONGEST = ("tests/test_loop.py", "tests/viz/test_live_browser.py", "tests/test_reproduce.py", "tests/test_sweep.py",
           "tests/devices/test_live_rt.py", "tests/test_fuzz.py")
_WARM_ENV = "TELEADAPT_TEST_KERNEL_LOCK"
_warm_proc = None
_kernels_ready = False


def _relpath(item) -> str:
    try:
        return Path(item.path).resolve().relative_to(Path(__file__).resolve().parents[1]).as_posix()
    except ValueError:
        return str(item.path)


def _loop_free(rel: str) -> bool:
    return rel.startswith(LOOP_FREE)


@pytest.hookimpl(tryfirst=True)
def pytest_sessionstart(session):
    """Start compiling the loop's kernels in the background (once: the xdist controller or the
    only process), holding an exclusive lock on a file its children inherit the path of."""
    global _warm_proc
    if hasattr(session.config, "workerinput") or os.environ.get(_WARM_ENV) or session.config.option.collectonly:
        return
    fd, path = tempfile.mkstemp(prefix="teleadapt-kernels-", suffix=".lock")
    fcntl.flock(fd, fcntl.LOCK_EX)
    log = open(path + ".log", "w")
    _warm_proc = subprocess.Popen([sys.executable, str(Path(__file__).with_name("_warm_kernels.py"))],
                                  pass_fds=(fd,), stdout=log, stderr=subprocess.STDOUT)
    os.close(fd)  # the child holds the lock until it exits
    log.close()
    os.environ[_WARM_ENV] = path


def pytest_collection_modifyitems(session, config, items):
    def key(item):
        rel = _relpath(item)
        if _loop_free(rel):
            return 0
        return 1 + (LONGEST.index(rel) if rel in LONGEST else len(LONGEST))

    items.sort(key=key)  # stable: the order within a file is kept


@pytest.hookimpl(tryfirst=True)
def pytest_runtest_setup(item):
    """A test of a file that runs the loop waits (before any of its fixtures) until the
    background compile is done; counted in that test's setup time."""
    global _kernels_ready
    path = os.environ.get(_WARM_ENV)
    if not _kernels_ready and path and not _loop_free(_relpath(item)):
        try:
            with open(path) as f:
                fcntl.flock(f, fcntl.LOCK_SH)  # blocks while the compile holds it
        except OSError:
            pass
        _kernels_ready = True


def pytest_configure(config):
    global _config
    _config = config


def pytest_runtest_logreport(report):
    if report.duration < SLOW_S or report.when not in ("setup", "call") or _config is None:
        return
    reporter = _config.pluginmanager.get_plugin("terminalreporter")
    if reporter is not None:
        reporter.write(f" [{report.when} {report.duration:.0f} s, at {(time.monotonic() - _T0) / 60:.1f} min] ")


@pytest.fixture
def rng():
    return np.random.default_rng(12345)


def pytest_sessionfinish(session, exitstatus):
    """Fail loudly when nothing ran (everything skipped or deselected counts as a failure)."""
    if _warm_proc is not None:
        if _warm_proc.poll() is None:
            _warm_proc.kill()
        _warm_proc.wait()
        path = os.environ.pop(_WARM_ENV, None)
        if path:
            for p in (path, path + ".log"):
                try:
                    if p.endswith(".log") and _warm_proc.returncode not in (0, -9):
                        sys.stderr.write("background kernel compile failed:\n" + Path(p).read_text()[-3000:])
                    os.unlink(p)
                except OSError:
                    pass
    if hasattr(session.config, "workerinput"):  # a pytest-xdist worker: the controller counts for all
        return
    reporter = session.config.pluginmanager.get_plugin("terminalreporter")
    if reporter is None:
        return
    passed = len(reporter.stats.get("passed", []))
    if exitstatus == 0 and passed == 0:
        reporter.write_line("ERROR: no test passed (all skipped or none collected)", red=True)
        session.exitstatus = 1


@pytest.fixture(autouse=True)
def _no_runaway_realtime_loop():
    """A test leaves no real-time loop running and the interpreter as it found it.

    ``RealtimeRunner`` sets the switch interval to 0.1 ms and turns the garbage collector off
    while it runs, and its thread may run at SCHED_FIFO: one left running by a failed test
    would slow every later test in the session (a CI run that never ends). Stop it, restore,
    and fail the test that left it.
    """
    import gc
    import sys
    import threading

    switch, gc_on = sys.getswitchinterval(), gc.isenabled()
    yield
    left = [t for t in threading.enumerate() if t.name == "teleadapt-rt" and t.is_alive()]
    if left:
        from teleadapt.devices import _rt

        for drv in list(_rt.DRIVERS.values()):
            try:
                drv.stop()
            except Exception:
                pass
        for t in left:
            t.join(5.0)
    changed = (sys.getswitchinterval(), gc.isenabled()) != (switch, gc_on)
    sys.setswitchinterval(switch)
    (gc.enable if gc_on else gc.disable)()
    assert not left, f"a real-time loop was still running after the test: {left}"
    assert not changed, "the test left the interpreter's switch interval or garbage collector changed"
