"""Microseconds per call of the follower-side block kernels after compilation.

Blocks: Butterworth of eq. 27 (ZOH and bilinear), limiter (sec. 4.2.2), WRLS estimator
(eq. 42-48; an excited update, a frozen step and the output read-out), admittance of
eq. 26 and the environment of eq. 4 / 49-51 (the three paper objects).

Each kernel is called N times inside a compiled loop (Python dispatch not timed), after a
warm-up call that compiles it; inputs change every call (rows of a fixed random table) so
nothing is hoisted. A loop that only reads the table is the baseline, subtracted. The
cost of one call from the Python interpreter is reported separately. The loops are not
cached (numba's cache does not notice changes in the kernels they call).
Run: ``python benchmarks/bench_blocks.py``. Writes ``benchmarks/results/blocks.json``.
"""

from __future__ import annotations

import os
import sys
import time

import numba
import numpy as np
from numba import njit

from teleadapt.blocks.admittance import admittance, admittance_state, admittance_step
from teleadapt.blocks.environment import environment_force, paper_environment
from teleadapt.blocks.estimator import (
    N_OUT,
    estimator_outputs,
    estimator_state,
    estimator_step,
    wrls,
)
from teleadapt.blocks.filters import (
    butterworth,
    butterworth_state,
    butterworth_step,
    limiter,
    limiter_step,
)

sys.path.insert(0, os.path.dirname(__file__))
from _util import best_of, write_results  # noqa: E402

N = 1_000_000


# Bounded, varying inputs: rows of a fixed table (row k & 1023), read in every loop.
U = np.random.default_rng(0).uniform(-1.0, 1.0, (1024, 4))


@njit
def _baseline(U, n):
    """The table reads alone."""
    acc = 0.0
    for k in range(n):
        r = k & 1023
        acc += U[r, 0] + U[r, 1]
    return acc


@njit
def _loop_butterworth(p, s, U, out3, n):
    acc = 0.0
    for k in range(n):
        r = k & 1023
        acc += butterworth_step(p, s, k % 3, 0.01 * U[r, 0] + U[r, 1], out3)
    return acc


@njit
def _loop_limiter(p, U, pva, n):
    acc = 0.0
    for k in range(n):
        r = k & 1023
        pva[0] = 0.06 * U[r, 0]
        pva[1] = 0.4 * U[r, 1]
        pva[2] = 1.0
        acc += limiter_step(p, k % 3, pva)
    return acc


@njit
def _loop_estimator(p, s, U, n, excited):
    """Excited: a contact with object 1; not: free space (the freeze returns at once)."""
    acc = 0.0
    for k in range(n):
        r = k & 1023
        d = 0.01 + 0.01 * U[r, 0]
        v = 0.1 * U[r, 1]
        f = 500.0 * d + 10.0 * v if excited else 0.0
        acc += estimator_step(p, s, 0, 0.6 + d, v, f)
    return acc


@njit
def _loop_estimator_with_outputs(p, s, U, out, n):
    """The loop's use: an excited update, then the read-out of the estimate."""
    acc = 0.0
    for k in range(n):
        r = k & 1023
        d = 0.01 + 0.01 * U[r, 0]
        v = 0.1 * U[r, 1]
        estimator_step(p, s, 0, 0.6 + d, v, 500.0 * d + 10.0 * v)
        estimator_outputs(p, s, 0, out)
        acc += out[0]
    return acc


@njit
def _loop_admittance(p, s, U, out3, n):
    acc = 0.0
    for k in range(n):
        r = k & 1023
        acc += admittance_step(p, s, k % 3, 5.0 + U[r, 0], 500.0 + U[r, 1], 10.0, False, out3)
    return acc


@njit
def _loop_environment(p, U, x, xd, f, c, n):
    acc = 0.0
    for k in range(n):
        r = k & 1023
        x[0] = 0.6 + 0.01 * U[r, 0]
        x[1] = 0.23 + 0.01 * U[r, 1]
        x[2] = -0.284 - 0.01 * U[r, 2]
        xd[0] = 0.1 * U[r, 3]
        environment_force(p, x, xd, f, c)
        acc += f[0]
    return acc


def _per_call_us(fn, n):
    return best_of(fn) / n * 1e6


def _python_call_us(fn, n=20_000):
    fn()
    t = time.perf_counter()
    for _ in range(n):
        fn()
    return (time.perf_counter() - t) / n * 1e6


def main():
    zoh = butterworth()
    bil = butterworth(method="bilinear")
    lim = limiter()
    est = wrls()
    adm = admittance()
    env = paper_environment()
    out3 = np.zeros(3)
    outn = np.zeros(N_OUT)
    pva = np.zeros(3)
    x = np.zeros(3)
    xd = np.zeros(3)
    f = np.zeros(3)
    c = np.zeros(3)

    cases = {
        "butterworth_step (zoh)": lambda: _loop_butterworth(zoh, butterworth_state(zoh), U, out3,
                                                            N),
        "butterworth_step (bilinear)": lambda: _loop_butterworth(bil, butterworth_state(bil), U,
                                                                 out3, N),
        "limiter_step": lambda: _loop_limiter(lim, U, pva, N),
        "estimator_step (excited update)": lambda: _loop_estimator(
            est, estimator_state(est, 0.6), U, N, True),
        "estimator_step (frozen, no contact)": lambda: _loop_estimator(
            est, estimator_state(est, 0.6), U, N, False),
        "estimator_step + estimator_outputs": lambda: _loop_estimator_with_outputs(
            est, estimator_state(est, 0.6), U, outn, N),
        "admittance_step": lambda: _loop_admittance(adm, admittance_state(), U, out3, N),
        "environment_force (3 paper objects)": lambda: _loop_environment(env, U, x, xd, f, c, N),
    }
    for fn in cases.values():  # compile
        fn()
    _baseline(U, 10)
    base = _per_call_us(lambda: _baseline(U, N), N)
    results = {"unit": f"microseconds per call, compiled loop of {N} calls, best of 5, "
                       "input table reads (baseline) subtracted",
               "numba": numba.__version__, "numpy": np.__version__,
               "baseline_input_reads": base}
    for name, fn in cases.items():
        results[name] = max(_per_call_us(fn, N) - base, 0.0)

    s_bw = butterworth_state(zoh)
    s_est = estimator_state(est, 0.6)
    s_adm = admittance_state()
    py = {
        "python_call butterworth_step": lambda: butterworth_step(zoh, s_bw, 0, 0.01, out3),
        "python_call estimator_step": lambda: estimator_step(est, s_est, 0, 0.61, 0.05, 5.5),
        "python_call admittance_step": lambda: admittance_step(adm, s_adm, 0, 5.0, 500.0, 10.0,
                                                               False, out3),
        "python_call environment_force": lambda: environment_force(env, x, xd, f, c),
    }
    for name, fn in py.items():
        results[name] = _python_call_us(fn)
    results["notes"] = ("python_call_* is dominated by numba's dispatch of the NamedTuple "
                        "arguments from the interpreter; inside the compiled loop a tick of "
                        "all four blocks on three axes costs well under a microsecond.")
    path = write_results("blocks", results)
    w = max(len(k) for k in results)
    for k, v in results.items():
        if isinstance(v, float):
            print(f"{k:<{w}}  {v:8.4f}")
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
