"""Session-wide settings of the test suite.

* One BLAS thread in this process and in every process it starts (set before numpy loads,
  then enforced through threadpoolctl on what is already loaded): every matrix the tests
  hand to BLAS is tiny, and OpenBLAS's thread pool hung in ``scipy.linalg.expm`` on the
  2-core CI machine (``teleadapt._threads``). A hang in native code holds the GIL, where
  pytest-timeout's timer cannot run: ``faulthandler_timeout`` (pyproject) dumps every
  thread's stack from C and ends the run instead.
* Two pytest-xdist workers, one test file on one worker (``pyproject.toml``).
* Progress that survives a killed run: a test (or its setup) that takes more than
  ``SLOW_S`` seconds writes its time and the session's elapsed time next to its dot, so a CI
  log cut off by the job's time limit still says where the time went.
"""

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import time  # noqa: E402

import numpy as np  # noqa: E402
import pytest  # noqa: E402

from teleadapt._threads import single_thread_blas  # noqa: E402

single_thread_blas()

SLOW_S = 20.0
_T0 = time.monotonic()


_config = None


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
    if hasattr(session.config, "workerinput") or session.config.option.collectonly:
        return  # a pytest-xdist worker (the controller counts for all), or nothing was to run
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
