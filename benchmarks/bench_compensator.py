"""Microseconds per call of the compiled neural-compensator kernels (paper sizes 12-9-3).

Each kernel is called N times inside a compiled loop (Python dispatch not timed), after a
warm-up call that compiles it; inputs change every call so nothing is hoisted. The Python
dispatch cost of one call from the interpreter is reported separately.
The loops are not cached: numba's cache does not notice changes in the kernels they call.
Run: ``python benchmarks/bench_compensator.py``. Writes ``benchmarks/results/compensator.json``.
"""

from __future__ import annotations

import sys
import time

import numba
import numpy as np
from numba import njit

from teleadapt.blocks.compensator import (
    compensator_forward,
    compensator_state,
    compensator_step,
    follower_defaults,
    leader_defaults,
)

sys.path.insert(0, __import__("os").path.dirname(__file__))
from _util import best_of, write_results  # noqa: E402

N = 100_000


# Bounded, varying inputs: rows of fixed random tables, copied into the input buffers
# (15 stores per tick, included in the time).
U = np.random.default_rng(0).uniform(-1.0, 1.0, (1024, 12))
PHI = np.random.default_rng(1).normal(0.0, 1.0, (1024, 3))


@njit(inline="always")
def _load(U, PHI, k, u_raw, phi):
    r = k & 1023
    for i in range(12):
        u_raw[i] = U[r, i]
    for i in range(3):
        phi[i] = PHI[r, i]


@njit
def _loop_step(p, s, U, PHI, u_raw, phi, out, n):
    for k in range(n):
        _load(U, PHI, k, u_raw, phi)
        compensator_step(p, s, u_raw, phi, out)


@njit
def _loop_two(pl, sl, pf, sf, U, PHI, u_raw, phi, outl, outf, n):
    """The loop's use: a leader and a follower compensator per tick."""
    for k in range(n):
        _load(U, PHI, k, u_raw, phi)
        compensator_step(pl, sl, u_raw, phi, outl)
        compensator_step(pf, sf, u_raw, phi, outf)


@njit
def _loop_forward(p, s, U, PHI, u_raw, phi, out, n):
    for k in range(n):
        _load(U, PHI, k, u_raw, phi)
        compensator_forward(p, s, u_raw, out)


@njit
def _loop_load(U, PHI, u_raw, phi, n):
    """Baseline: the input copies alone."""
    for k in range(n):
        _load(U, PHI, k, u_raw, phi)


def main():
    results = {"unit": f"microseconds per call, compiled loop of {N} calls, best of 5",
               "sizes": [12, 9, 3], "numba": numba.__version__, "numpy": np.__version__}

    def timed(loop, make_args):
        args = make_args()
        loop(*args, 1)  # compile (or load from cache)
        return 1e6 * best_of(lambda: loop(*make_args(), N)) / N

    def step_args(p):
        return lambda: (p, compensator_state(p, 0), U, PHI, np.zeros(12), np.zeros(3), np.zeros(3))

    variants = {
        "step_printed_sum (paper default)": leader_defaults(),
        "step_classic_time": leader_defaults(error="classic", integral="time"),
        "step_momentum_0.5": leader_defaults(mu=0.5),
        "step_disabled": leader_defaults(enabled=False),
    }
    for name, p in variants.items():
        results[name] = timed(_loop_step, step_args(p))
    p = leader_defaults()
    results["forward"] = timed(_loop_forward, step_args(p))
    results["baseline_input_copy"] = timed(_loop_load, lambda: (U, PHI, np.zeros(12), np.zeros(3)))
    pl, pf = leader_defaults(), follower_defaults()
    results["two_steps_per_tick (leader + follower)"] = timed(
        _loop_two,
        lambda: (pl, compensator_state(pl, 1), pf, compensator_state(pf, 2), U, PHI,
                 np.zeros(12), np.zeros(3), np.zeros(3), np.zeros(3)),
    )

    # one call from the Python interpreter (dispatch and unboxing of two NamedTuples)
    s = compensator_state(p, 0)
    u, phi, out = U[0].copy(), PHI[0].copy(), np.zeros(3)
    compensator_step(p, s, u, phi, out)
    m = 20_000
    best = float("inf")
    for _ in range(5):
        t = time.perf_counter()
        for _ in range(m):
            compensator_step(p, s, u, phi, out)
        best = min(best, time.perf_counter() - t)
    results["python_call_step"] = 1e6 * best / m

    s = compensator_state(p, 0)
    _loop_step(p, s, U, PHI, np.zeros(12), np.zeros(3), np.zeros(3), 10 * N)
    results["finite_after_1e6_steps"] = bool(all(np.all(np.isfinite(a)) for a in s))

    results["notes"] = (
        "step_disabled is the call overhead alone. The kernels are laid out so that numba "
        "reference-counts none of the ~20 arrays in the params and state (see 'Kernel "
        "layout' in blocks/compensator.py): a plain layout measured 0.69 us per step and 0.22 us "
        "disabled on the same machine."
    )
    path = write_results("compensator", results)
    for k, v in results.items():
        print(f"{k:42s} {v}")
    print("written", path)


if __name__ == "__main__":
    main()
