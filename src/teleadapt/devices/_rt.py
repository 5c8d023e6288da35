"""Compiled part of the real-time loop: one call runs many ticks, one per period.

:func:`rt_run` keeps the loop's parameters and state inside compiled code for the whole
session (a call of :func:`teleadapt.loop.advance` from Python costs ~0.1-0.5 ms just to
unbox its ~300 arrays, more than a tick). Between ticks it enters Python once through an
``objmode`` block (a few microseconds): the driver (:mod:`teleadapt.devices.runner`)
writes the previous tick's output to the device, waits for the next absolute deadline,
reads the device into the state and decides whether to go on. The compiled parts run
without the GIL, so the page's threads run beside the ticks.

:func:`leader_measure` is the measurement side of a real leader device, also compiled:
joint velocity and acceleration by filtered differences of the measured joint angles, and
the operator's force, which no Omni measures, from the leader's dynamics (eq. 2 solved for
the hand force):

    J_l^T F_h = M^(q) qdd + C^(q, qd) qd + G^(q) - tau_l(previous tick)

with ``qdd`` the filtered acceleration (``docs/live.md`` gives its error on the simulated
Omni).
"""

from __future__ import annotations

import warnings
from typing import NamedTuple

import numpy as np
from numba import njit, objmode
from numba.core.errors import NumbaWarning

from teleadapt.blocks.controller import solve3_damped
from teleadapt.loop import advance
from teleadapt.robots import dh

warnings.filterwarnings("ignore", category=NumbaWarning, module=__name__)

#: drivers by slot: the objmode hook looks its driver up here (``teleadapt.devices.runner``)
DRIVERS: dict = {}


def _between(slot, rec_pos, phase):
    return DRIVERS[slot].between(rec_pos, phase)


class EstParams(NamedTuple):
    """Leader measurement and operator-force estimate (see the module docstring)."""

    on: bool  # run the estimate at all
    derive_qd: bool  # joint velocity from differences of q (a device giving angles only)
    write_meas: bool  # write the filtered qd (if derived), qdd into the leader's state
    dt: float  # s
    alpha_v: float  # first-order low-pass factor of the velocity, per tick
    alpha_a: float  # ... of the acceleration
    alpha_f: float  # ... of the force estimate
    chain: dh.Chain  # the leader's nominal model
    det_min: float  # m^3, damped J^T solve below this |det J|
    lam_max: float


class EstState(NamedTuple):
    n: np.ndarray  # (1,) ticks seen
    q_prev: np.ndarray  # (3,)
    qd_f: np.ndarray  # (3,) filtered velocity
    qd_prev: np.ndarray  # (3,)
    a_f: np.ndarray  # (3,) filtered acceleration
    f_f: np.ndarray  # (3,) filtered force estimate
    r: np.ndarray  # (3,) residual torque
    X: np.ndarray  # (3,)
    J: np.ndarray  # (3, 3)
    JT: np.ndarray  # (3, 3)
    M: np.ndarray  # (3, 3)
    h: np.ndarray  # (3,)
    wk: dh.Work


def make_shadow(S) -> Shadow:
    """A :class:`Shadow` of the loop state ``S`` (same numba type, its own memory)."""
    import numba
    from numba.typed import List

    from teleadapt.loop import N_REC

    roots: dict = {}

    def root_of(a):
        while isinstance(a.base, np.ndarray):
            a = a.base
        return a

    def clone(x):
        if isinstance(x, np.ndarray):
            r = root_of(x)
            if id(r) not in roots:
                roots[id(r)] = (r, np.ascontiguousarray(r).copy())
            r, r2 = roots[id(r)]
            if not r.flags.c_contiguous:
                return x.copy()
            y = np.ndarray(x.shape, x.dtype, buffer=r2, offset=x.ctypes.data - r.ctypes.data, strides=x.strides)
            y.flags.writeable = x.flags.writeable
            return y
        if isinstance(x, tuple) and hasattr(x, "_fields"):
            return type(x)(*(clone(f) for f in x))
        return x

    S2 = clone(S)
    if numba.typeof(S2) != numba.typeof(S):  # would compile a second tick: never expected
        raise TypeError("the shadow state's numba type differs from the state's")
    src, dst = List.empty_list(numba.types.uint8[::1]), List.empty_list(numba.types.uint8[::1])
    for r, r2 in roots.values():
        if r.size and r.flags.c_contiguous:
            src.append(r.reshape(-1).view(np.uint8))
            dst.append(r2.reshape(-1).view(np.uint8))
    return Shadow(S2=S2, src=src, dst=dst, rec0=np.zeros((0, N_REC)))


def lowpass_alpha(cutoff_hz: float, dt: float) -> float:
    """Per-tick factor of a first-order low-pass (``1 - exp(-2 pi f dt)``; 1 = no filter)."""
    if not cutoff_hz > 0:
        return 1.0
    return float(1.0 - np.exp(-2.0 * np.pi * cutoff_hz * dt))


def est_params(chain, dt, *, on=True, derive_qd=False, write_meas=False, velocity_hz=0.0, accel_hz=30.0,
               force_hz=0.0, det_min=1e-4, lam_max=0.05) -> EstParams:
    return EstParams(on=bool(on), derive_qd=bool(derive_qd), write_meas=bool(write_meas), dt=float(dt),
                     alpha_v=lowpass_alpha(velocity_hz, dt), alpha_a=lowpass_alpha(accel_hz, dt),
                     alpha_f=lowpass_alpha(force_hz, dt), chain=chain, det_min=float(det_min),
                     lam_max=float(lam_max))


def est_state() -> EstState:
    z = lambda *s: np.zeros(s)  # noqa: E731
    return EstState(n=np.zeros(1, np.int64), q_prev=z(3), qd_f=z(3), qd_prev=z(3), a_f=z(3), f_f=z(3), r=z(3),
                    X=z(3), J=z(3, 3), JT=z(3, 3), M=z(3, 3), h=z(3), wk=dh.make_work(3))


@njit(cache=True)
def leader_measure(ep, es, q, qd, qdd, tau, out):
    """Filtered ``qd`` (optional), ``qdd`` and the hand force estimate ``out`` (N, leader frame)."""
    first = es.n[0] == 0
    dt = ep.dt
    qdm = es.qd_f
    for i in range(3):
        if ep.derive_qd:
            raw = 0.0 if first else (q[i] - es.q_prev[i]) / dt
            qdm[i] += ep.alpha_v * (raw - qdm[i])
        else:
            qdm[i] = qd[i]
        araw = 0.0 if first else (qdm[i] - es.qd_prev[i]) / dt
        es.a_f[i] += ep.alpha_a * (araw - es.a_f[i])
        es.q_prev[i] = q[i]
        es.qd_prev[i] = qdm[i]
    if ep.write_meas:
        for i in range(3):
            if ep.derive_qd:
                qd[i] = qdm[i]
            qdd[i] = es.a_f[i]
    dh.kinematics_pass(ep.chain, q, es.wk)
    dh.jacob0_after_kin(ep.chain, es.wk, es.X, es.J)
    dh.dynamics_after_kin(ep.chain, qdm, es.wk, es.M, es.h)
    for i in range(3):
        s = es.h[i] - tau[i]
        for j in range(3):
            s += es.M[i, j] * es.a_f[j]
            es.JT[i, j] = es.J[j, i]
        es.r[i] = s
    solve3_damped(es.JT, es.r, ep.det_min, ep.lam_max, es.X)  # X as scratch: the unfiltered force
    for i in range(3):
        es.f_f[i] += ep.alpha_f * (es.X[i] - es.f_f[i])
        out[i] = es.f_f[i]
    es.n[0] += 1


class Shadow(NamedTuple):
    """A copy of the loop's state that a *warming tick* advances just before each deadline.

    ``S2`` has the state's structure (every view of the bus a view of its own bus); ``src`` and
    ``dst`` are the raw bytes of the state's memory blocks and of their copies, so one copy
    loop brings ``S2`` to the state of the moment. The warming tick runs the tick's code on it:
    after a sleep (or the driver's Python) the tick's instructions and the parameters' data are
    back in the core's caches when the real tick starts. The state itself is only read.
    """

    S2: object
    src: object  # numba.typed.List of uint8 arrays: the state's memory blocks
    dst: object  # ... the shadow's
    rec0: np.ndarray  # (0, N_REC): the warming tick records nothing


@njit(cache=True, nogil=True)
def rt_run(P, S, rec, rec_every, rec_pos, slot, ep, es, log, sh):
    """Ticks, one per call of the driver's ``between``, until it returns 0 or the run diverges.

    Before each tick: ``DRIVERS[slot].between(rec_pos, 0)`` (Python: output, wait, input).
    Where it returns 2 the driver wants a warming tick: the shadow ``sh`` (:class:`Shadow`) is
    set to the state and advanced one tick, then ``between(rec_pos, 1)`` finishes the wait and
    reads the device. Then, with ``ep.on``, the leader measurement and force estimate into
    ``S.ext_fh`` (logged into ``log[tick]`` while it has rows); then one tick of the batch loop.
    Returns the next free record row.
    """
    S2 = sh.S2
    src = sh.src
    dst = sh.dst
    rec0 = sh.rec0
    L = S.leader
    # a typed 1, not the literal: ``advance(..., 1, ...)`` made numba compile a second
    # specialisation of the whole tick for ``Literal[int](1)``; with the typed 1 this reuses the
    # batch loop's compiled ``advance`` (the live loop's first compile: 137 s before, 57 s now)
    one = np.int64(1)
    while True:
        with objmode(go="int64"):
            go = _between(slot, rec_pos, 0)
        if go <= 0:
            break
        if go == 2:
            for i in range(len(src)):
                dst[i][:] = src[i]
            advance(P, S2, rec0, one, rec_every, 0)
            with objmode(go="int64"):
                go = _between(slot, rec_pos, 1)
            if go <= 0:
                break
        if ep.on:
            leader_measure(ep, es, L.q, L.qd, L.qdd, L.tau, S.ext_fh)
        k = S.tick[0]
        if k < log.shape[0]:
            for i in range(3):
                log[k, i] = S.ext_fh[i]
        rec_pos = advance(P, S, rec, one, rec_every, rec_pos)
        if S.flags[0] != 0.0:
            break
    return rec_pos
