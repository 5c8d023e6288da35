"""The closed loop of fig. 5: one compiled tick, wired in the diagram's order.

Data flow per tick (SYSTEM.md section 2; ``k`` is the tick, all blocks sample together):

1. measure both arms (joint states, Cartesian positions, velocities, accelerations);
2. operator (eq. 1): ``F_h`` from the intent and the device's motion;
3. forward channel: mapped leader trajectory (eq. 9) and forwarded force, optional delay;
4. environment (eq. 4, 49-51) and force sensor (optional seeded noise);
5. estimator (WRLS, eq. 42-48) on every object axis;
6. selection matrix with hysteresis, admittance (eq. 26), Butterworth (eq. 27), limiter:
   the follower's Cartesian reference;
7. follower inverse kinematics, ``qd = J^-1 xd``, ``qdd = J^-1 (xdd - Jdot qd)``;
8. follower torque (eq. 28-30) with its compensator;
9. backward channel: follower position -> inverse of eq. 9 -> Omni IK -> leader target;
10. leader torque (eq. 10-12) with its compensator;
11. both plants integrate over the tick with the control held (semi-implicit Euler,
    ``substeps`` sub-steps; the operator's arm, the objects and the mechanical stops are
    physics and are re-evaluated at every sub-step);
12. the operator's intent advances with the force the hand felt.

Everything the tick writes is in preallocated arrays; :func:`advance` is compiled once
(numba, cached on disk) and runs any number of ticks, so the same kernel serves batch
runs, sweeps and the live session.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit

from teleadapt.blocks import compensator as nnc
from teleadapt.blocks.admittance import admittance_reset, admittance_step
from teleadapt.blocks.controller import (
    id_torque,
    limit_stops,
    pid_acceleration,
    solve3_damped,
    training_signal,
)
from teleadapt.blocks.environment import environment_force
from teleadapt.blocks.estimator import (
    OUT_B,
    OUT_GATE,
    OUT_K,
    OUT_TRACE,
    OUT_XE,
    estimator_outputs,
    estimator_reset,
    estimator_step,
)
from teleadapt.blocks.filters import butterworth_reset, butterworth_step, limiter_step
from teleadapt.blocks.operator import S_FSTAR, S_XH, operator_force, operator_intent_step
from teleadapt.blocks.selection import ADMIT, EV_ENTER, EV_EXIT, EV_TRUST, LEARN, selection_update
from teleadapt.robots import dh
from teleadapt.robots.ik import ik_solve
from teleadapt.workspace import (
    map_forward_into,
    map_inverse_into,
    map_rate_forward_into,
    map_rate_inverse_into,
)

__all__ = ["LoopParams", "LoopState", "CHANNELS", "V", "advance", "make_state", "channel_index"]


# --------------------------------------------------------------------------------------
# Signals: every 3-vector of the diagram lives in one row of ``S.v``; the recorder copies
# the rows named in CHANNELS. Units and meaning are part of the trace.
# --------------------------------------------------------------------------------------

#: (name, unit, description) of every 3-vector signal, in row order of ``LoopState.v``
VECTORS = (
    ("X_l", "m", "leader (Omni) stylus position, corrected frame (eq. 5)"),
    ("Xd_l", "m/s", "leader velocity"),
    ("Xdd_l", "m/s^2", "leader acceleration"),
    ("X_h", "m", "operator intent, leader frame"),
    ("F_h", "N", "operator force on the leader, leader frame (eq. 1)"),
    ("q_l", "rad", "leader joints (q3 absolute)"),
    ("qd_l", "rad/s", "leader joint velocities"),
    ("qdd_l", "rad/s^2", "leader joint accelerations"),
    ("q_lt", "rad", "leader joint target (follower position through the inverse map and Omni IK)"),
    ("qd_lt", "rad/s", "leader joint target velocity"),
    ("qdd_lt", "rad/s^2", "leader joint target acceleration"),
    ("tau_l", "N m", "leader joint torque command (eq. 12)"),
    ("uN_l", "rad/s^2", "leader compensator output K_p tau_N + K_i int tau_N"),
    ("Phi_l", "rad/s^2", "leader training signal (eq. 14)"),
    ("e_l", "rad", "leader joint error q_lt - q_l (eq. 10)"),
    ("X_m", "m", "mapped leader position, follower frame (eq. 9)"),
    ("Xd_m", "m/s", "mapped leader velocity"),
    ("Xdd_m", "m/s^2", "mapped leader acceleration"),
    ("F_hf", "N", "operator force forwarded to the follower, follower frame"),
    ("X_fl", "m", "follower position mapped back to the leader frame"),
    ("X_f", "m", "follower (PUMA560) wrist-centre position, base frame"),
    ("Xd_f", "m/s", "follower velocity"),
    ("Xdd_f", "m/s^2", "follower acceleration"),
    ("q_f", "rad", "follower joints"),
    ("qd_f", "rad/s", "follower joint velocities"),
    ("qdd_f", "rad/s^2", "follower joint accelerations"),
    ("q_ft", "rad", "follower joint target (IK of the reference)"),
    ("qd_ft", "rad/s", "follower joint target velocity"),
    ("qdd_ft", "rad/s^2", "follower joint target acceleration"),
    ("tau_f", "N m", "follower joint torque command (eq. 30)"),
    ("uN_f", "rad/s^2", "follower compensator output"),
    ("Phi_f", "rad/s^2", "follower training signal (eq. 32)"),
    ("e_f", "rad", "follower joint error (eq. 28)"),
    ("X_r", "m", "follower reference after the selection matrix"),
    ("Xd_r", "m/s", "follower reference velocity"),
    ("Xdd_r", "m/s^2", "follower reference acceleration"),
    ("X_adm", "m", "admittance ('modified') trajectory on constrained axes, NaN elsewhere"),
    ("F_e", "N", "force the follower exerts on the objects (eq. 4)"),
    ("F_em", "N", "measured environment force (sensor, eq. 30)"),
    ("sel", "-", "selection state per axis: 0 free, 1 learning, 2 admittance"),
    ("K_hat", "N/m", "estimated stiffness per axis (WRLS)"),
    ("B_hat", "N s/m", "estimated damping per axis"),
    ("xe_hat", "m", "estimated rest position per axis"),
    ("gate", "-", "estimator confidence gate per axis (1 open)"),
    ("P_trace", "-", "trace of the WRLS covariance per axis (normalised coordinates)"),
    ("K_used", "N/m", "stiffness handed to the admittance model (NaN when not in admittance)"),
    ("B_used", "N s/m", "damping handed to the admittance model (NaN when not in admittance)"),
)
#: scratch rows after the recorded ones
_SCRATCH = ("t0", "t1", "t2", "t3", "t4", "t5", "h_l", "h_f", "hp_l", "hp_f", "a_l", "a_f", "fric",
            "sx_l", "sxd_l", "sx_f", "sxd_f", "sfh", "sfe", "sct")

#: scalar channels recorded after the vectors
SCALARS = (
    ("t", "s", "time"),
    ("F_star", "N", "operator's target force in the active push (NaN outside pushes)"),
    ("ik_l", "-", "Omni IK status of the leader target (0 ok, 1 projected, 2 clipped)"),
    ("ik_f", "-", "PUMA IK status of the follower target"),
    ("action", "-", "index of the operator's active action (-1 none)"),
    ("detJ_f", "m^3", "|det J| of the follower at its target (singularity distance)"),
)


_ROW_NAMES = tuple(n for n, _, _ in VECTORS) + _SCRATCH
#: row index of every vector signal in ``LoopState.v`` (a namedtuple: numba sees constants)
V = __import__("collections").namedtuple("Rows", _ROW_NAMES)(*range(len(_ROW_NAMES)))
N_VEC = len(VECTORS)
N_V = N_VEC + len(_SCRATCH)
N_REC = 3 * len(VECTORS) + len(SCALARS)

#: full list of recorded columns: (name, width, unit, description)
CHANNELS = tuple((n, 3, u, d) for n, u, d in VECTORS) + tuple((n, 1, u, d) for n, u, d in SCALARS)


def channel_index() -> dict[str, slice]:
    """Column slices of each recorded signal in the record array."""
    out, c = {}, 0
    for name, w, _, _ in CHANNELS:
        out[name] = slice(c, c + w)
        c += w
    return out


# matrix rows of S.m
M_JL, M_JF, M_JLT, M_JFT, M_ML, M_MF, M_MLP, M_MFP = range(8)
N_M = 8


class LoopParams(NamedTuple):
    """Everything a run needs, packed once from a validated scenario (SI units)."""

    dt: float
    substeps: int
    delay: int
    # leader: PHANTOM Omni
    l_plant: dh.Chain
    l_nom: dh.Chain
    l_same: bool
    l_ik_kind: int
    l_ik_params: np.ndarray
    l_qlim: np.ndarray
    l_coupled: np.ndarray
    l_clim: np.ndarray
    l_kp: np.ndarray
    l_kv: np.ndarray
    l_ki: np.ndarray
    l_accel_ff: bool
    l_stop_k: float
    l_stop_b: float
    l_det_min: float
    l_lam_max: float
    l_nn: nnc.CompensatorParams
    l_phi_edd: float  # 1: training signal of eq. 14 with e''; 0: the feedback command only
    # follower: PUMA560
    f_plant: dh.Chain
    f_nom: dh.Chain
    f_same: bool
    f_ik_kind: int
    f_ik_params: np.ndarray
    f_qlim: np.ndarray
    f_coupled: np.ndarray
    f_clim: np.ndarray
    f_kp: np.ndarray
    f_kv: np.ndarray
    f_ki: np.ndarray
    f_stop_k: float
    f_stop_b: float
    f_det_min: float
    f_lam_max: float
    f_nn: nnc.CompensatorParams
    f_phi_edd: float
    # channel (eq. 9)
    map_R: np.ndarray
    map_S: np.ndarray
    map_T: np.ndarray
    force_scale: float
    # operator
    op: object
    external_intent: bool
    # environment and sensor
    env: object
    noise_std: float
    seed: int
    # follower reference generation
    est: object
    adm: object
    bw: object
    lim: object
    sel: object


class LoopState(NamedTuple):
    """The whole mutable state of a run (preallocated arrays, updated in place)."""

    tick: np.ndarray  # (1,) int64
    v: np.ndarray  # (N_V, 3) every 3-vector of the diagram
    m: np.ndarray  # (N_M, 3, 3) Jacobians and inertia matrices
    sc: np.ndarray  # (len(SCALARS),) scalar signals
    l_ei: np.ndarray  # (3,) integral of the leader joint error
    f_ei: np.ndarray  # (3,)
    op: np.ndarray  # operator state
    est: np.ndarray  # (3, N) estimator state
    adm: np.ndarray  # (3, 3) admittance state
    bw: np.ndarray  # (3, k) filter state
    obj_sel: np.ndarray  # (3,) selection state per axis (float)
    obj_surf: np.ndarray  # (3,) surface the reference uses on a constrained axis, m
    obj_trusted: np.ndarray  # (3, 2) last trusted [K^, B^] per axis
    obj_pen: np.ndarray  # (3,) commanded penetration while learning, m
    blend: np.ndarray  # (3, 4) per axis [active, anchor (m), start (s), duration (s)] of a transfer
    est_out: np.ndarray  # (3, N_OUT) estimator outputs
    nn_l: object
    nn_f: object
    nn_in: np.ndarray  # (12,) compensator input scratch
    fwd: np.ndarray  # (delay + 1, 12) forward channel ring buffer: X_m, Xd_m, Xdd_m, F_hf
    bwd: np.ndarray  # (delay + 1, 9) backward channel: X_f, Xd_f, Xdd_f
    ext_xh: np.ndarray  # (3,) intent written by a live driver when external_intent
    wk_ln: dh.Work  # leader at q_l (nominal and plant share the kinematic pass)
    wk_lt: dh.Work  # leader at its joint target
    wk_fn: dh.Work
    wk_ft: dh.Work
    ik_scr: np.ndarray  # (8, 3)
    obj_axis_of: np.ndarray  # (3,) index of the object on each axis (-1 none)
    flags: np.ndarray  # (4,) [non-finite detected, events...]


def make_state(P: LoopParams, *, ql0, qdl0, qf0, qdf0, op_state, est_state, adm_state, bw_state,
               nn_l, nn_f) -> LoopState:
    """Allocate a state at rest at the given postures (Python side, once per run)."""
    v = np.zeros((N_V, 3))
    wk = dh.make_work(3)
    dh.fkine_into(P.f_nom, np.asarray(qf0, float), wk, v[V.X_r])  # the reference starts at the follower
    v[V.q_l] = ql0
    v[V.qd_l] = qdl0
    v[V.q_f] = qf0
    v[V.qd_f] = qdf0
    v[V.q_lt] = ql0
    v[V.q_ft] = qf0
    v[V.X_adm] = np.nan
    obj_axis_of = np.full(3, -1, np.int64)
    for j in range(P.env.axis.shape[0]):
        a = int(P.env.axis[j])
        if obj_axis_of[a] >= 0:
            raise ValueError(f"objects: two objects act on axis {'xyz'[a]}; the selection matrix needs one per axis")
        obj_axis_of[a] = j
    return LoopState(
        tick=np.zeros(1, np.int64),
        v=v,
        m=np.zeros((N_M, 3, 3)),
        sc=np.zeros(len(SCALARS)),
        l_ei=np.zeros(3),
        f_ei=np.zeros(3),
        op=op_state,
        est=est_state,
        adm=adm_state,
        bw=bw_state,
        obj_sel=np.zeros(3),
        obj_surf=np.zeros(3),
        obj_trusted=np.zeros((3, 2)),
        obj_pen=np.zeros(3),
        blend=np.zeros((3, 4)),
        est_out=np.zeros((3, 6)),
        nn_l=nn_l,
        nn_f=nn_f,
        nn_in=np.zeros(12),
        fwd=np.zeros((P.delay + 1, 12)),
        bwd=np.zeros((P.delay + 1, 9)),
        ext_xh=np.array(op_state[S_XH : S_XH + 3]),
        wk_ln=dh.make_work(3),
        wk_lt=dh.make_work(3),
        wk_fn=dh.make_work(3),
        wk_ft=dh.make_work(3),
        ik_scr=np.zeros((8, 3)),
        obj_axis_of=obj_axis_of,
        flags=np.zeros(4),
    )


# --------------------------------------------------------------------------------------
# helpers
# --------------------------------------------------------------------------------------


@njit(cache=True, inline="always")
def _matvec(A, x, out):
    for i in range(3):
        out[i] = A[i, 0] * x[0] + A[i, 1] * x[1] + A[i, 2] * x[2]


@njit(cache=True)
def _measure(ch, wk, q, qd, qdd, X, Xd, Xdd, J, tmp):
    """Cartesian position, velocity, acceleration and Jacobian of one arm.

    Leaves the kinematic pass at ``q`` in ``wk`` for the dynamics of the same tick.
    """
    dh.kinematics_pass(ch, q, wk)
    dh.jacob0_after_kin(ch, wk, X, J)
    _matvec(J, qd, Xd)
    dh.tool_accel_after_kin(ch, qd, qdd, wk, tmp, Xdd)


@njit(cache=True, inline="always")
def _kin(ch, wk, q, qd, X, Xd, J):
    """Position, velocity and Jacobian only (for the plant's sub-steps); keeps the pass in ``wk``."""
    dh.kinematics_pass(ch, q, wk)
    dh.jacob0_after_kin(ch, wk, X, J)
    _matvec(J, qd, Xd)


@njit(cache=True)
def _joint_target(P_kind, P_params, ch, wk, qlim, cp, cl, X, Xd, Xdd, q_prev, q, qd, qdd, J, scr, tmp,
                  tmp2, det_min, lam_max):
    """IK of a Cartesian target with its rates: ``qd = J^-1 xd``, ``qdd = J^-1 (xdd - Jdot qd)``.

    Returns (IK status, |det J|).
    """
    status = ik_solve(P_kind, P_params, ch, wk, X, q_prev, qlim, cp, cl, q, scr)
    dh.jacob0_into(ch, q, wk, tmp, J)
    det = solve3_damped(J, Xd, det_min, lam_max, qd)
    for i in range(3):
        tmp2[i] = 0.0
    dh.tool_accel_into(ch, q, qd, tmp2, wk, tmp, tmp2)  # tmp2 = Jdot qd
    for i in range(3):
        tmp[i] = Xdd[i] - tmp2[i]
    solve3_damped(J, tmp, det_min, lam_max, qdd)
    return status, det


@njit(cache=True, inline="always")
def _start_blend(v, a, blend, vmax, t):
    """Begin a bumpless transfer of axis ``a`` from its previous reference to the mapped leader."""
    d0 = v[V.X_m, a] - v[V.X_r, a]
    if abs(d0) < 1e-9:
        blend[a, 0] = 0.0
        return
    blend[a, 0] = 1.0
    blend[a, 1] = v[V.X_r, a]  # anchor
    blend[a, 2] = t
    T = 1.875 * abs(d0) / vmax  # a minimum-jerk blend peaks at 1.875 d0 / T
    blend[a, 3] = T if T > 0.2 else 0.2


@njit(cache=True, inline="always")
def _free_reference(v, a, blend, t):
    """Free axis: the mapped leader, after a bumpless transfer where one is under way.

    A transfer (at the start, the robots being apart, and when a contact ends) moves the
    reference from its anchor ``X_a`` (the previous reference) to the mapped leader along a
    minimum-jerk blend, ``X_r = X_a + (X_m - X_a) s(tau)``, so that position, velocity and
    acceleration stay continuous even while the mapped leader moves.
    """
    xm = v[V.X_m, a]
    if blend[a, 0] > 0.0:
        T = blend[a, 3]
        tau = (t - blend[a, 2]) / T
        if tau < 1.0:
            xa = blend[a, 1]
            t2 = tau * tau
            sv = t2 * tau * (10.0 + tau * (-15.0 + 6.0 * tau))
            sd = t2 * (30.0 + tau * (-60.0 + 30.0 * tau)) / T
            sdd = tau * (60.0 + tau * (-180.0 + 120.0 * tau)) / (T * T)
            d = xm - xa
            v[V.X_r, a] = xa + d * sv
            v[V.Xd_r, a] = v[V.Xd_m, a] * sv + d * sd
            v[V.Xdd_r, a] = v[V.Xdd_m, a] * sv + 2.0 * v[V.Xd_m, a] * sd + d * sdd
            return
        blend[a, 0] = 0.0
    v[V.X_r, a] = xm
    v[V.Xd_r, a] = v[V.Xd_m, a]
    v[V.Xdd_r, a] = v[V.Xdd_m, a]


@njit(cache=True)
def _plant_accel(ch, wk, q, qd, tau, J, F_ext, qlim, cp, cl, stop_k, stop_b, M, h, fric, out, have_dyn):
    """``qdd = M^-1 (tau + J^T F_ext + tau_friction + tau_stops - C qd - G)``.

    ``wk`` holds the kinematic pass at ``q`` (plant and nominal share their kinematics);
    with ``have_dyn`` the ``M`` and ``h`` given are already the plant's at ``(q, qd)``.
    """
    if not have_dyn:
        dh.dynamics_after_kin(ch, qd, wk, M, h)
    dh.friction_into(ch, qd, fric)
    for i in range(3):
        fric[i] += tau[i] - h[i] + J[0, i] * F_ext[0] + J[1, i] * F_ext[1] + J[2, i] * F_ext[2]
    limit_stops(q, qd, qlim, cp, cl, stop_k, stop_b, fric)
    ok = dh.solve_spd_into(M, fric, wk.L, out)
    if not ok:
        for i in range(3):
            out[i] = np.nan


# --------------------------------------------------------------------------------------
# the tick
# --------------------------------------------------------------------------------------


@njit(cache=True)
def advance(P, S, rec, n_ticks, rec_every, rec_pos):
    """Run ``n_ticks`` ticks in place; record every ``rec_every``-th tick into ``rec``.

    Parameters
    ----------
    P : LoopParams
    S : LoopState
        Updated in place.
    rec : (R, N_REC) float64 array
        Record rows; writing starts at row ``rec_pos`` and stops when ``rec`` is full.
    n_ticks, rec_every, rec_pos : int

    Returns
    -------
    int
        The next free record row. ``S.flags[0]`` is set (and the run stops) if a state
        turned non-finite or diverged (a joint beyond 1000 rad or 1e5 rad/s).
    """
    # bind every field once: reading a NamedTuple's array field inside a loop re-creates
    # the array struct (with reference counting) each time and costs up to a microsecond
    s_adm = S.adm
    s_blend = S.blend
    s_bw = S.bw
    s_bwd = S.bwd
    s_est = S.est
    s_est_out = S.est_out
    s_ext_xh = S.ext_xh
    s_f_ei = S.f_ei
    s_flags = S.flags
    s_fwd = S.fwd
    s_ik_scr = S.ik_scr
    s_l_ei = S.l_ei
    s_m = S.m
    s_nn_f = S.nn_f
    s_nn_in = S.nn_in
    s_nn_l = S.nn_l
    s_obj_axis_of = S.obj_axis_of
    s_obj_pen = S.obj_pen
    s_obj_sel = S.obj_sel
    s_obj_surf = S.obj_surf
    s_obj_trusted = S.obj_trusted
    s_op = S.op
    s_sc = S.sc
    s_tick = S.tick
    s_v = S.v
    s_wk_fn = S.wk_fn
    s_wk_ft = S.wk_ft
    s_wk_ln = S.wk_ln
    s_wk_lt = S.wk_lt
    p_map_R = P.map_R
    p_map_S = P.map_S
    p_map_T = P.map_T
    p_env_normal = P.env.normal
    p_transfer = P.sel.transfer_speed
    v = s_v
    dt = P.dt
    if s_tick[0] == 0:
        np.random.seed(P.seed)
    D = P.delay
    for _k in range(n_ticks):
        tick = s_tick[0]
        t = tick * dt
        # ---- 1. measure both arms ------------------------------------------------------
        JL = s_m[M_JL]
        JF = s_m[M_JF]
        _measure(P.l_nom, s_wk_ln, v[V.q_l], v[V.qd_l], v[V.qdd_l], v[V.X_l], v[V.Xd_l], v[V.Xdd_l], JL, v[V.t0])
        _measure(P.f_nom, s_wk_fn, v[V.q_f], v[V.qd_f], v[V.qdd_f], v[V.X_f], v[V.Xd_f], v[V.Xdd_f], JF, v[V.t0])
        # ---- 2. operator, eq. 1 -----------------------------------------------------------
        if P.external_intent:
            for i in range(3):
                v[V.X_h, i] = s_ext_xh[i]
        else:
            for i in range(3):
                v[V.X_h, i] = s_op[S_XH + i]
        operator_force(P.op, v[V.X_h], v[V.X_l], v[V.Xd_l], v[V.F_h])
        # ---- 3. forward channel, eq. 9 (optional delay) ------------------------------------
        w = tick % (D + 1)
        buf = s_fwd[w]
        map_forward_into(p_map_R, p_map_S, p_map_T, v[V.X_l], v[V.t1])
        map_rate_forward_into(p_map_R, p_map_S, v[V.Xd_l], v[V.t2])
        map_rate_forward_into(p_map_R, p_map_S, v[V.Xdd_l], v[V.t3])
        for i in range(3):
            buf[i] = v[V.t1, i]
            buf[3 + i] = v[V.t2, i]
            buf[6 + i] = v[V.t3, i]
            buf[9 + i] = P.force_scale * (p_map_R[i, 0] * v[V.F_h, 0] + p_map_R[i, 1] * v[V.F_h, 1]
                                          + p_map_R[i, 2] * v[V.F_h, 2])
        rbuf = s_fwd[(tick - D) % (D + 1)] if tick >= D else s_fwd[0]
        for i in range(3):
            v[V.X_m, i] = rbuf[i]
            v[V.Xd_m, i] = rbuf[3 + i]
            v[V.Xdd_m, i] = rbuf[6 + i]
            v[V.F_hf, i] = rbuf[9 + i]
        # ---- 4. environment and sensor, eq. 4 -----------------------------------------------
        environment_force(P.env, v[V.X_f], v[V.Xd_f], v[V.F_e], v[V.t4])
        for i in range(3):
            noise = np.random.normal(0.0, P.noise_std) if P.noise_std > 0.0 else 0.0
            v[V.F_em, i] = v[V.F_e, i] + noise
        # ---- 5.-6. estimator, selection, admittance, filter, limiter -----------------------
        for a in range(3):
            j = s_obj_axis_of[a]
            if j < 0:
                # no object on this axis: always free
                if tick == 0:
                    _start_blend(v, a, s_blend, p_transfer, t)
                _free_reference(v, a, s_blend, t)
                v[V.X_adm, a] = np.nan
                v[V.sel, a] = 0.0
                v[V.K_hat, a] = np.nan
                v[V.B_hat, a] = np.nan
                v[V.xe_hat, a] = np.nan
                v[V.gate, a] = 0.0
                v[V.P_trace, a] = np.nan
                v[V.K_used, a] = np.nan
                v[V.B_used, a] = np.nan
                continue
            n = p_env_normal[j]
            estimator_step(P.est, s_est, a, v[V.X_f, a], v[V.Xd_f, a], v[V.F_em, a])
            estimator_outputs(P.est, s_est, a, s_est_out[a])
            gate = s_est_out[a, OUT_GATE] > 0.5
            state = int(s_obj_sel[a])
            fh_n = n * v[V.F_hf, a]
            leader_pen = n * (v[V.X_m, a] - s_obj_surf[a])
            leader_lead = n * (v[V.X_m, a] - v[V.X_f, a])
            new, ev = selection_update(P.sel, state, n * v[V.F_em, a], fh_n, leader_pen, leader_lead, gate)
            if ev == EV_ENTER:
                estimator_reset(P.est, s_est, a, v[V.X_f, a])
                estimator_outputs(P.est, s_est, a, s_est_out[a])
                s_obj_surf[a] = v[V.X_f, a]  # contact point until an estimate is trusted
                s_obj_pen[a] = 0.0
            elif ev == EV_TRUST:
                s_obj_surf[a] = s_est_out[a, OUT_XE]
                s_obj_trusted[a, 0] = s_est_out[a, OUT_K]
                s_obj_trusted[a, 1] = s_est_out[a, OUT_B]
                # bumpless: admittance at the current reference's penetration, filter there
                pen0 = n * (v[V.X_r, a] - s_obj_surf[a])
                if pen0 < 0.0:
                    pen0 = 0.0
                admittance_reset(P.adm, s_adm, a, pen0)
                butterworth_reset(P.bw, s_bw, a, v[V.X_r, a])
            s_obj_sel[a] = new
            if new == ADMIT and gate:
                # the estimate keeps adapting while trusted (eq. 26 is adaptive)
                s_obj_surf[a] = s_est_out[a, OUT_XE]
                s_obj_trusted[a, 0] = s_est_out[a, OUT_K]
                s_obj_trusted[a, 1] = s_est_out[a, OUT_B]
            if new == ADMIT:
                admittance_step(P.adm, s_adm, a, fh_n, s_obj_trusted[a, 0], s_obj_trusted[a, 1], False, v[V.t5])
                u = s_obj_surf[a] + n * v[V.t5, 0]
                v[V.X_adm, a] = u
                butterworth_step(P.bw, s_bw, a, u, v[V.t5])
                # limiter on the penetration relative to the surface (sec. 4.2.2)
                v[V.t5, 0] = n * (v[V.t5, 0] - s_obj_surf[a])
                v[V.t5, 1] = n * v[V.t5, 1]
                v[V.t5, 2] = n * v[V.t5, 2]
                limiter_step(P.lim, a, v[V.t5])
                v[V.X_r, a] = s_obj_surf[a] + n * v[V.t5, 0]
                v[V.Xd_r, a] = n * v[V.t5, 1]
                v[V.Xdd_r, a] = n * v[V.t5, 2]
            else:
                v[V.X_adm, a] = np.nan
                if ev == EV_EXIT or tick == 0:
                    _start_blend(v, a, s_blend, p_transfer, t)  # no jump to a distant mapped leader
                _free_reference(v, a, s_blend, t)
                if new == LEARN:
                    # before the estimate is trusted the follower neither follows the (soft,
                    # deeper) mapped leader nor jumps back: its penetration integrates the
                    # force error, keeping at least a light touch so the estimator is excited
                    f_goal = fh_n if fh_n > P.sel.enter_force else P.sel.enter_force
                    rate = P.sel.learn_rate * (f_goal - n * v[V.F_em, a])
                    s_obj_pen[a] += rate * dt
                    v[V.t5, 0] = s_obj_pen[a]
                    v[V.t5, 1] = rate
                    v[V.t5, 2] = 0.0
                    limiter_step(P.lim, a, v[V.t5])
                    s_obj_pen[a] = v[V.t5, 0]
                    v[V.X_r, a] = s_obj_surf[a] + n * v[V.t5, 0]
                    v[V.Xd_r, a] = n * v[V.t5, 1]
                    v[V.Xdd_r, a] = 0.0
            v[V.sel, a] = s_obj_sel[a]
            v[V.K_hat, a] = s_est_out[a, OUT_K]
            v[V.B_hat, a] = s_est_out[a, OUT_B]
            v[V.xe_hat, a] = s_est_out[a, OUT_XE]
            v[V.gate, a] = s_est_out[a, OUT_GATE]
            v[V.P_trace, a] = s_est_out[a, OUT_TRACE]
            v[V.K_used, a] = s_obj_trusted[a, 0] if new == ADMIT else np.nan
            v[V.B_used, a] = s_obj_trusted[a, 1] if new == ADMIT else np.nan
        # ---- 7. follower joint target ---------------------------------------------------------
        st_f, det_f = _joint_target(P.f_ik_kind, P.f_ik_params, P.f_nom, s_wk_ft, P.f_qlim, P.f_coupled, P.f_clim,
                                    v[V.X_r], v[V.Xd_r], v[V.Xdd_r], v[V.q_ft], v[V.t1], v[V.qd_ft], v[V.qdd_ft],
                                    s_m[M_JFT], s_ik_scr, v[V.t0], v[V.t2], P.f_det_min, P.f_lam_max)
        for i in range(3):
            v[V.q_ft, i] = v[V.t1, i]
        # ---- 8. follower torque, eq. 28-30 ------------------------------------------------------
        for i in range(3):
            v[V.e_f, i] = v[V.q_ft, i] - v[V.q_f, i]
            v[V.t3, i] = v[V.qd_ft, i] - v[V.qd_f, i]  # e'
            v[V.t4, i] = P.f_phi_edd * (v[V.qdd_ft, i] - v[V.qdd_f, i])  # e''
            s_f_ei[i] += v[V.e_f, i] * dt
        training_signal(v[V.t4], v[V.e_f], v[V.t3], s_f_ei, P.f_kp, P.f_kv, P.f_ki, v[V.Phi_f])
        for i in range(3):
            s_nn_in[i] = v[V.q_f, i]
            s_nn_in[3 + i] = v[V.qd_f, i]
            s_nn_in[6 + i] = v[V.q_ft, i]
            s_nn_in[9 + i] = v[V.F_em, i]
        nnc.compensator_step(P.f_nn, s_nn_f, s_nn_in, v[V.Phi_f], v[V.uN_f])
        pid_acceleration(v[V.qdd_ft], v[V.e_f], v[V.t3], s_f_ei, P.f_kp, P.f_kv, P.f_ki, v[V.uN_f], v[V.a_f])
        MF = s_m[M_MF]
        dh.dynamics_after_kin(P.f_nom, v[V.qd_f], s_wk_fn, MF, v[V.h_f])
        id_torque(MF, v[V.h_f], v[V.a_f], JF, v[V.F_em], v[V.tau_f])
        # ---- 9. backward channel: leader target ------------------------------------------------
        wb = s_bwd[w]
        for i in range(3):
            wb[i] = v[V.X_f, i]
            wb[3 + i] = v[V.Xd_f, i]
            wb[6 + i] = v[V.Xdd_f, i]
        rb = s_bwd[(tick - D) % (D + 1)] if tick >= D else s_bwd[0]
        for i in range(3):
            v[V.t1, i] = rb[i]
            v[V.t2, i] = rb[3 + i]
            v[V.t3, i] = rb[6 + i]
        map_inverse_into(p_map_R, p_map_S, p_map_T, v[V.t1], v[V.X_fl])
        map_rate_inverse_into(p_map_R, p_map_S, v[V.t2], v[V.t2])
        map_rate_inverse_into(p_map_R, p_map_S, v[V.t3], v[V.t3])
        st_l, det_l = _joint_target(P.l_ik_kind, P.l_ik_params, P.l_nom, s_wk_lt, P.l_qlim, P.l_coupled, P.l_clim,
                                    v[V.X_fl], v[V.t2], v[V.t3], v[V.q_lt], v[V.t1], v[V.qd_lt], v[V.qdd_lt],
                                    s_m[M_JLT], s_ik_scr, v[V.t0], v[V.t4], P.l_det_min, P.l_lam_max)
        for i in range(3):
            v[V.q_lt, i] = v[V.t1, i]
        # ---- 10. leader torque, eq. 10-12 ------------------------------------------------------
        for i in range(3):
            v[V.e_l, i] = v[V.q_lt, i] - v[V.q_l, i]
            v[V.t3, i] = v[V.qd_lt, i] - v[V.qd_l, i]
            v[V.t4, i] = P.l_phi_edd * (v[V.qdd_lt, i] - v[V.qdd_l, i])
            s_l_ei[i] += v[V.e_l, i] * dt
            v[V.t5, i] = v[V.qdd_lt, i] if P.l_accel_ff else 0.0
        training_signal(v[V.t4], v[V.e_l], v[V.t3], s_l_ei, P.l_kp, P.l_kv, P.l_ki, v[V.Phi_l])
        for i in range(3):
            s_nn_in[i] = v[V.q_l, i]
            s_nn_in[3 + i] = v[V.qd_l, i]
            s_nn_in[6 + i] = v[V.qdd_l, i]
            s_nn_in[9 + i] = v[V.F_h, i]
        nnc.compensator_step(P.l_nn, s_nn_l, s_nn_in, v[V.Phi_l], v[V.uN_l])
        pid_acceleration(v[V.t5], v[V.e_l], v[V.t3], s_l_ei, P.l_kp, P.l_kv, P.l_ki, v[V.uN_l], v[V.a_l])
        ML = s_m[M_ML]
        dh.dynamics_after_kin(P.l_nom, v[V.qd_l], s_wk_ln, ML, v[V.h_l])
        id_torque(ML, v[V.h_l], v[V.a_l], JL, v[V.F_h], v[V.tau_l])
        # ---- 11. plants ------------------------------------------------------------------------
        # the control is held over the tick; the hand, the objects and the stops are physics
        # and are re-evaluated at every sub-step (the recorded signals stay the sampled ones)
        h = dt / P.substeps
        for i in range(3):
            v[V.sfh, i] = v[V.F_h, i]
            v[V.sfe, i] = -v[V.F_e, i]
        for sub in range(P.substeps):
            if sub > 0:
                _kin(P.l_nom, s_wk_ln, v[V.q_l], v[V.qd_l], v[V.sx_l], v[V.sxd_l], JL)
                _kin(P.f_nom, s_wk_fn, v[V.q_f], v[V.qd_f], v[V.sx_f], v[V.sxd_f], JF)
                operator_force(P.op, v[V.X_h], v[V.sx_l], v[V.sxd_l], v[V.sfh])
                environment_force(P.env, v[V.sx_f], v[V.sxd_f], v[V.sfe], v[V.sct])
                for i in range(3):
                    v[V.sfe, i] = -v[V.sfe, i]
            # leader: tau_l + J^T F_h + stops (+ friction of the plant model); at the first
            # sub-step an exact nominal model's M and h are those the controller just used
            same_l = sub == 0 and P.l_same
            same_f = sub == 0 and P.f_same
            _plant_accel(P.l_plant, s_wk_ln, v[V.q_l], v[V.qd_l], v[V.tau_l], JL, v[V.sfh], P.l_qlim, P.l_coupled,
                         P.l_clim, P.l_stop_k, P.l_stop_b, ML if same_l else s_m[M_MLP],
                         v[V.h_l] if same_l else v[V.hp_l], v[V.fric], v[V.qdd_l], same_l)
            # follower: tau_f - J^T F_e (reaction of the objects)
            _plant_accel(P.f_plant, s_wk_fn, v[V.q_f], v[V.qd_f], v[V.tau_f], JF, v[V.sfe], P.f_qlim, P.f_coupled,
                         P.f_clim, P.f_stop_k, P.f_stop_b, MF if same_f else s_m[M_MFP],
                         v[V.h_f] if same_f else v[V.hp_f], v[V.fric], v[V.qdd_f], same_f)
            for i in range(3):
                v[V.qd_l, i] += h * v[V.qdd_l, i]
                v[V.q_l, i] += h * v[V.qd_l, i]
                v[V.qd_f, i] += h * v[V.qdd_f, i]
                v[V.q_f, i] += h * v[V.qd_f, i]
        # ---- 12. the operator's intent advances ---------------------------------------------------
        act = operator_intent_step(P.op, s_op, t + dt, dt, v[V.F_h])
        # ---- record -----------------------------------------------------------------------------------
        s_sc[0] = t
        s_sc[1] = s_op[S_FSTAR]
        s_sc[2] = st_l
        s_sc[3] = st_f
        s_sc[4] = act
        s_sc[5] = det_f
        if tick % rec_every == 0 and rec_pos < rec.shape[0]:
            row = rec[rec_pos]
            c = 0
            for r in range(N_VEC):
                row[c] = v[r, 0]
                row[c + 1] = v[r, 1]
                row[c + 2] = v[r, 2]
                c += 3
            for r in range(s_sc.shape[0]):
                row[c + r] = s_sc[r]
            rec_pos += 1
        s_tick[0] = tick + 1
        # stop on a non-finite state, or one so far out that it can only be a diverging loop
        finite = True
        for i in range(3):
            ql = v[V.q_l, i]
            qf = v[V.q_f, i]
            wl = v[V.qd_l, i]
            wf = v[V.qd_f, i]
            if not (abs(ql) < 1e3 and abs(qf) < 1e3 and abs(wl) < 1e5 and abs(wf) < 1e5):
                finite = False  # also catches NaN (comparisons are False)
        if not finite:
            s_flags[0] = 1.0
            break
    return rec_pos
