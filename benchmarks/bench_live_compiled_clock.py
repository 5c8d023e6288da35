"""How fast can a 1 kHz tick be on this machine with no Python at all between ticks?

    .venv/bin/python benchmarks/bench_live_compiled_clock.py [--seconds S]

An experiment beside the real-time runner, not a second runner: one compiled function
sleeps to each deadline with ``clock_nanosleep(TIMER_ABSTIME)`` and spins the last 0.3 ms on
``clock_gettime`` (libc through ctypes, inside numba; numba cannot cache a function holding ctypes pointers, so it compiles each run, 1.5-4 min), copies the scripted intent and runs one
tick (``loop.advance``), with and without the runner's warming tick
(:class:`teleadapt.devices._rt.Shadow`); then the same with no wait at all, and the batch
loop's CPU time per tick at that moment. If the tick after a sleep is far slower than the
batch tick here too, the cost of the real-time tick is the machine's (caches and a virtual
CPU that is descheduled while asleep), not the Python driver's. Writes
``benchmarks/results/live_compiled_clock.json``.
"""

from __future__ import annotations

import ctypes
import gc
import os
import sys
import time

import numpy as np
from numba import njit

sys.path.insert(0, os.path.dirname(__file__))
from _util import write_results  # noqa: E402

from teleadapt.blocks.operator import S_XH  # noqa: E402
from teleadapt.devices import _rt  # noqa: E402
from teleadapt.devices.runner import prepare_device_params, raise_priority  # noqa: E402
from teleadapt.devices.scripted import ScriptedDevice  # noqa: E402
from teleadapt.loop import N_REC, advance  # noqa: E402
from teleadapt.scenario import load_scenario  # noqa: E402
from teleadapt.sim import build  # noqa: E402

_libc = ctypes.CDLL("libc.so.6")
_gettime = _libc.clock_gettime
_gettime.argtypes = [ctypes.c_int, ctypes.c_void_p]
_gettime.restype = ctypes.c_int
_sleep_abs = _libc.clock_nanosleep
_sleep_abs.argtypes = [ctypes.c_int, ctypes.c_int, ctypes.c_void_p, ctypes.c_void_p]
_sleep_abs.restype = ctypes.c_int
_MONOTONIC, _ABSTIME = 1, 1


@njit
def _now(ts):
    _gettime(_MONOTONIC, ts.ctypes)
    return ts[0] + 1e-9 * ts[1]


@njit(nogil=True)
def _run(P, S, rec, n, period, spin, late, work, ts, ts2, warm, sh):
    one = np.int64(1)
    d = _now(ts) + period
    pos = 0
    for k in range(n):
        w = d - spin
        if w > _now(ts):
            ts2[0] = np.int64(np.floor(w))
            ts2[1] = np.int64((w - np.floor(w)) * 1e9)
            _sleep_abs(_MONOTONIC, _ABSTIME, ts2.ctypes, 0)
        if warm:
            for i in range(len(sh.src)):
                sh.dst[i][:] = sh.src[i]
            advance(P, sh.S2, sh.rec0, one, 10, 0)
        t = _now(ts)
        while t < d:
            t = _now(ts)
        late[k] = t - d
        if t - d > period:
            d += np.floor((t - d) / period) * period
        for i in range(3):
            S.ext_xh[i] = S.op[S_XH + i]
        pos = advance(P, S, rec, one, 10, pos)
        work[k] = _now(ts) - t
        d += period
    return pos


def main() -> None:
    opts = dict(zip(sys.argv[1::1], sys.argv[2::1]))
    secs = float(opts.get("--seconds", 20))
    prio = raise_priority()
    sc = load_scenario("paper-ideal-object1").override({"duration": max(13.0, secs)})
    n = int(round(secs / sc.dt))
    rec = np.full((n // 10 + 1, N_REC), np.nan)
    late, work = np.zeros(n), np.zeros(n)
    ts, ts2 = np.zeros(2, np.int64), np.zeros(2, np.int64)

    def state():
        b = build(sc)
        return prepare_device_params(b.params, ScriptedDevice()), b.state

    P, S = state()
    t = time.perf_counter()
    _run(P, S, rec, 0, 1e-3, 3e-4, late, work, ts, ts2, True, _rt.make_shadow(S))
    compile_s = time.perf_counter() - t
    runs = {}
    gc.disable()
    for label, period, warm in (("1 kHz, warming tick", 1e-3, True), ("1 kHz, no warming tick", 1e-3, False),
                                ("1 kHz, warming tick (again)", 1e-3, True),
                                ("1 kHz, no warming tick (again)", 1e-3, False), ("no wait", 1e-6, False)):
        P, S = state()
        la = os.getloadavg()[0]
        _run(P, S, rec, n, period, min(3e-4, period), late, work, ts, ts2, warm, _rt.make_shadow(S))
        w = 1e6 * work
        runs[label] = {"mean_tick_us": float(w.mean()), "p50_tick_us": float(np.median(w)),
                       "p99_tick_us": float(np.percentile(w, 99)), "p999_tick_us": float(np.percentile(w, 99.9)),
                       "max_tick_us": float(w.max()), "late_fraction": float(np.mean(late > period)),
                       "loadavg": la}
        print(f"{label}: tick mean {w.mean():.0f} us, p99.9 {np.percentile(w, 99.9):.0f} us", flush=True)
    gc.enable()
    P, S = state()
    c = time.thread_time()
    advance(P, S, rec, n, 10, 0)
    batch = 1e6 * (time.thread_time() - c) / n
    print(f"batch loop: {batch:.1f} us of CPU per tick")
    write_results("live_compiled_clock", {"seconds": secs, "priority": prio,
                                          "compile_s": compile_s, "runs": runs, "batch_cpu_us_per_tick": batch})


if __name__ == "__main__":
    main()
