"""Microseconds per call of the compiled kinematics and dynamics kernels.

Each kernel is called N times inside a compiled loop (so Python dispatch is not timed),
after a warm-up call that compiles it. Run: ``python benchmarks/bench_robots.py``.
Writes ``benchmarks/results/robots.json``.
"""

from __future__ import annotations

import sys

import numpy as np
from numba import njit

from teleadapt.robots import dh, omni, puma560
from teleadapt.robots.ik import ik_solve

sys.path.insert(0, __import__("os").path.dirname(__file__))
from _util import best_of, write_results  # noqa: E402

N = 100_000


@njit  # not cached: numba would not notice changes in the kernels it calls
def _loop_fkine(ch, q, wk, out, n):
    for k in range(n):
        q[0] += 1e-9
        dh.fkine_into(ch, q, wk, out)


@njit  # not cached: numba would not notice changes in the kernels it calls
def _loop_jacob(ch, q, wk, p, J, n):
    for k in range(n):
        q[0] += 1e-9
        dh.jacob0_into(ch, q, wk, p, J)


@njit  # not cached: numba would not notice changes in the kernels it calls
def _loop_inertia(ch, q, wk, M, n):
    for k in range(n):
        q[0] += 1e-9
        dh.inertia_into(ch, q, wk, M)


@njit  # not cached: numba would not notice changes in the kernels it calls
def _loop_bias(ch, q, qd, wk, h, n):
    for k in range(n):
        q[0] += 1e-9
        dh.bias_into(ch, q, qd, 1.0, wk, h)


@njit  # not cached: numba would not notice changes in the kernels it calls
def _loop_dyn(ch, q, qd, wk, M, h, n):
    for k in range(n):
        q[0] += 1e-9
        dh.dynamics_into(ch, q, qd, wk, M, h)


@njit  # not cached: numba would not notice changes in the kernels it calls
def _loop_rne(ch, q, qd, qdd, wk, tau, n):
    for k in range(n):
        q[0] += 1e-9
        dh.rne_into(ch, q, qd, qdd, 1.0, wk, tau)


@njit  # not cached: numba would not notice changes in the kernels it calls
def _loop_fd(ch, q, qd, tau, wk, M, h, qdd, n):
    """Forward dynamics: M, h, then a Cholesky solve."""
    for k in range(n):
        q[0] += 1e-9
        dh.dynamics_into(ch, q, qd, wk, M, h)
        for i in range(h.shape[0]):
            h[i] = tau[i] - h[i]
        dh.solve_spd_into(M, h, wk.L, qdd)


@njit  # not cached: numba would not notice changes in the kernels it calls
def _loop_ik(kind, params, ch, wk, p, qn, qlim, cp, cl, qo, scr, n):
    for k in range(n):
        p[0] += 1e-9
        ik_solve(kind, params, ch, wk, p, qn, qlim, cp, cl, qo, scr)


def bench_arm(arm, q):
    ch, wk = arm.chain, dh.make_work(arm.n)
    n = arm.n
    q = np.asarray(q, float).copy()
    qd = np.linspace(0.3, -0.2, n)
    qdd = np.linspace(-0.5, 0.4, n)
    out = {}

    def run(name, f, *args):
        f(*args, 1)  # compile
        out[name] = 1e6 * best_of(lambda: f(*args, N)) / N

    run("fkine", _loop_fkine, ch, q, wk, np.empty(3))
    run("jacob0", _loop_jacob, ch, q, wk, np.empty(3), np.empty((3, n)))
    run("inertia", _loop_inertia, ch, q, wk, np.empty((n, n)))
    run("coriolis_plus_gravity", _loop_bias, ch, q, qd, wk, np.empty(n))
    run("inertia_and_bias", _loop_dyn, ch, q, qd, wk, np.empty((n, n)), np.empty(n))
    run("rne", _loop_rne, ch, q, qd, qdd, wk, np.empty(n))
    run("forward_dynamics", _loop_fd, ch, q, qd, qdd, wk, np.empty((n, n)), np.empty(n), np.empty(n))
    if n == 3:
        qlim, cp, cl = arm.limits
        p = arm.fkine(q)
        run("ikine", _loop_ik, arm.ik_kind, arm.ik_params, ch, wk, p, q.copy(), qlim, cp, cl, np.empty(3),
            np.zeros((8, 3)))
    return out


def main():
    results = {
        "unit": "microseconds per call, compiled loop of %d calls, best of 5" % N,
        "puma560_6dof": bench_arm(puma560(), [0.1, -0.7, 1.8, 0.2, 0.3, 0.1]),
        "puma560_3dof": bench_arm(puma560().locked(3), [0.1, -0.7, 1.8]),
        "omni": bench_arm(omni(), [0.1, 0.5, 0.9]),
    }
    path = write_results("robots", results)
    for k, v in results.items():
        print(k, v)
    print("written", path)


if __name__ == "__main__":
    main()
