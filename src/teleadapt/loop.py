"""The closed loop of fig. 5: one compiled tick as a short list of named stages.

A stage is a block function with its own parameters, state and scratch
(``teleadapt.blocks``); the signal bus ``LoopState.v`` carries only the blocks' outputs (one
row per 3-vector signal of :data:`VECTORS`, recorded as the trace). One tick, in the
diagram's order (docs/architecture.md draws it):

1. measure both arms (side model, :mod:`teleadapt.blocks.side`);
2. operator (eq. 1): ``F_h`` from the intent and the device's motion (with a real device,
   ``external_force``: the driver's estimate ``LoopState.ext_fh``);
3. forward channel: eq. 9 on the leader's motion and force, then the channel block;
4. environment (eq. 4, 49-51) and force sensor (seeded noise from the run's generator);
5. the follower's reference: estimator (eq. 42-48), selection matrix, admittance (eq. 26),
   Butterworth (eq. 27), limiter (:mod:`teleadapt.blocks.reference`);
6. follower joint target (IK with rates) and torque (eq. 28-30) with its compensator;
7. backward channel: the channel block, then the inverse of eq. 9;
8. leader joint target and torque (eq. 10-12) with its compensator;
9. both plants over the tick with the control held (semi-implicit Euler, ``substeps``
   sub-steps; the operator's arm, the objects and the stops are physics, re-evaluated at
   every sub-step);
10. the operator's intent advances with the force the hand felt;
11. record, and stop on a diverging state.

Everything the tick writes is preallocated; :func:`advance` is compiled once (numba, cached
on disk) and runs any number of ticks, so the same kernel serves batch runs, sweeps and the
live session.
"""

from __future__ import annotations

import copy
from collections import namedtuple
from typing import NamedTuple

import numpy as np
from numba import njit

from teleadapt.blocks.channel import ChannelParams, ChannelState, channel_kernel
from teleadapt.blocks.controller import solve3_damped
from teleadapt.blocks.environment import EnvironmentParams, environment_force
from teleadapt.blocks.mapping import MappingParams, map_follower_packet, map_leader_packet
from teleadapt.blocks.passivity import (
    PC_ALPHA_F,
    PC_ALPHA_L,
    PC_D_F,
    PC_D_L,
    PC_EIN_F,
    PC_EIN_L,
    PC_EOUT_F,
    PC_EOUT_L,
    PC_END_F,
    PC_END_L,
    PC_OFF_F,
    PC_OFF_L,
    PC_PREV_F,
    PC_PREV_L,
    PC_R_F,
    PC_R_L,
    N_PC,
    PassivityParams,
    apply_target_offset,
    port_guard,
    side_pc,
)
from teleadapt.blocks.operator import S_FSTAR, S_XH, OperatorParams, operator_force, operator_intent_step
from teleadapt.blocks.reference import OUTPUTS as REFERENCE_OUTPUTS
from teleadapt.blocks.reference import (ReferenceParams, ReferenceState, force_limit_torque, reference_kernel,
                                        torque_limit_on)
from teleadapt.blocks.sensor import SensorParams, SensorState, sensor_read
from teleadapt.blocks.side import (
    SideParams,
    SideState,
    error_kernel,
    kinematics_kernel,
    measure_kernel,
    plant_kernel,
    target_kernel,
    torque_kernel,
)
from teleadapt.robots.dh import friction_into

__all__ = ["LoopParams", "LoopState", "GuardParams", "CHANNELS", "VECTORS", "SCALARS", "V", "N_VEC", "N_REC",
           "advance", "channel_index", "make_state", "record_step"]


# --------------------------------------------------------------------------------------
# The signal bus: every 3-vector output of a block lives in one row of ``LoopState.v``; the
# recorder copies the rows and the scalars. Names, units and meaning are part of the trace.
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
    ("F_limit", "N", "push-back of the torque-level force limit along each object's inward normal (0: not acting)"),
)

#: scalar signals, in the order of ``LoopState.sc``
SCALARS = (
    ("t", "s", "time"),
    ("F_star", "N", "operator's target force in the active push (NaN outside pushes)"),
    ("ik_l", "-", "Omni IK status of the leader target (0 ok, 1 projected, 2 clipped)"),
    ("ik_f", "-", "PUMA IK status of the follower target"),
    ("action", "-", "index of the operator's active action (-1 none)"),
    ("detJ_f", "m^3", "|det J| of the follower at its target (singularity distance)"),
    # the channel and its passivity layer (blocks/channel.py, blocks/passivity.py, docs/channel.md)
    ("E_l", "J", "passivity observer, leader port: energy into the channel network, sum of -(tau_l - h_l) . qd_l dt"),
    ("E_f", "J", "passivity observer, follower port: energy into the channel network, sum of -(tau_f - h_f) . qd_f dt"),
    ("D_l", "J", "energy dissipated by the leader's passivity controller so far"),
    ("D_f", "J", "energy dissipated by the follower's passivity controller so far"),
    ("alpha_l", "N m s/rad", "joint damping added by the leader's passivity controller this tick (0: none)"),
    ("alpha_f", "N m s/rad", "joint damping added by the follower's passivity controller this tick (0: none)"),
    ("lost_fwd", "-", "forward packets lost or dropped out of order so far"),
    ("lost_bwd", "-", "backward packets lost or dropped out of order so far"),
    ("delay_fwd", "s", "age of the forward packet in use (delay seen this tick)"),
    ("delay_bwd", "s", "age of the backward packet in use (delay seen this tick)"),
    ("E_end_l", "J", "passivity observer, leader end port (the hand): energy into the network, the sum over ticks "
                "of the held operator force's work along the leader's step, counted as forwarded against the mapped "
                "motion, (J_l^T k S F_h) . (q_l' - q_l)"),
    ("E_end_f", "J", "passivity observer, follower end port (the object): energy into the network, the sum over "
     "ticks of the held -F_e,measured's work along the follower's step, over the axes in contact"),
    ("heat_l", "N^2", "the Omni's motors' heat state: |J^-T tau_l|^2 low-passed with safety.leader_heat_tau_s; as it "
     "reaches safety.leader_force_continuous^2 the tip force limit derates to that rating (0 while it is off)"),
)


#: row index of every vector signal in ``LoopState.v`` (a namedtuple: numba sees constants)
V = namedtuple("Rows", [n for n, _, _ in VECTORS])(*range(len(VECTORS)))
N_VEC = len(VECTORS)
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



#: indices of the scalars in ``LoopState.sc``
SC = namedtuple("Scalars", [n for n, _, _ in SCALARS])(*range(len(SCALARS)))

#: forward packet rows (bus rows X_m, Xd_m, Xdd_m, F_hf, which must be adjacent)
FORWARD_ROWS = ("X_m", "Xd_m", "Xdd_m", "F_hf")
#: backward packet rows (the follower's X_f, Xd_f, Xdd_f as sent)
BACKWARD_ROWS = ("X_f", "Xd_f", "Xdd_f")


class GuardParams(NamedTuple):
    """When a run counts as diverged and stops (scenario ``guard``)."""

    max_joint_angle: float  # rad
    max_joint_speed: float  # rad/s


class LoopParams(NamedTuple):
    """Everything a run needs, packed once from a validated scenario (SI units)."""

    dt: float  # s, control period
    substeps: int  # plant sub-steps per tick
    leader: SideParams  # PHANTOM Omni
    follower: SideParams  # PUMA560
    op: OperatorParams  # eq. 1 and the session script
    external_intent: bool  # the intent comes from ``LoopState.ext_xh`` (live session)
    mapping: MappingParams  # eq. 9 and the forwarded force's factor
    fwd: ChannelParams  # leader -> follower
    bwd: ChannelParams  # follower -> leader
    env: EnvironmentParams  # eq. 4, 49-51
    sensor: SensorParams  # eq. 30, 34
    ref: ReferenceParams  # fig. 5 b: estimator, selection, admittance, filter, limiter
    guard: GuardParams
    # a real device as the leader: F_h is the driver's estimate ``LoopState.ext_fh``, not eq. 1
    external_force: bool = False
    # actuator limits (issue 12): |tau_i| of each arm's joint torque command, N m (inf: none)
    tau_max_l: np.ndarray = np.full(3, np.inf)
    tau_max_f: np.ndarray = np.full(3, np.inf)
    # the leader's tip force limit (issue 12): |J^-T tau_l|, N (inf: none); its continuous
    # rating (inf: none) on a first-order heat state with the factor dt / tau_heat
    force_max_l: float = np.inf
    force_cont_l: float = np.inf
    heat_c_l: float = 0.0
    # the channel's time-domain passivity layer (blocks/passivity.py; off: observers only)
    pc: PassivityParams = PassivityParams(False, 0.5, 0.5, True, 1.0, True)


class LoopState(NamedTuple):
    """The whole mutable state of a run (preallocated arrays, updated in place)."""

    tick: np.ndarray  # (1,) int64
    v: np.ndarray  # (N_VEC, 3) the signal bus
    sc: np.ndarray  # (len(SCALARS),) scalar signals
    leader: SideState
    follower: SideState
    op: np.ndarray  # operator state (teleadapt.blocks.operator)
    fwd: ChannelState
    bwd: ChannelState
    bwd_rates: np.ndarray  # (2, 3) received follower velocity and acceleration, leader frame
    env_contact: np.ndarray  # (3,) axes with an object penetrated
    sensor: SensorState
    ref: ReferenceState
    phys: np.ndarray  # (3, 3) at a plant sub-step: hand force, reaction of the objects, contact
    ext_xh: np.ndarray  # (3,) intent written by a live driver when external_intent
    flags: np.ndarray  # (1,) 1.0 once the run diverged
    ext_fh: np.ndarray  # (3,) operator force estimated by a device driver when external_force, N
    pc: np.ndarray  # (N_PC,) passivity observers and controllers (blocks/passivity.py)

    # the blocks' outputs are views of the bus ``v``: a copy or a pickle must keep them so
    def __deepcopy__(self, memo):
        return _decode(copy.deepcopy(_encode(self, self.v), memo))

    def __reduce__(self):
        return _decode, (_encode(self, self.v),)


class _View(NamedTuple):
    offset: int  # bytes from the start of the bus
    shape: tuple
    strides: tuple


class _Node(NamedTuple):
    cls: type
    items: tuple


def _encode(x, v):
    """``x`` with every view of the bus ``v`` replaced by its place in ``v``."""
    if isinstance(x, np.ndarray) and x is not v and x.base is not None and np.shares_memory(x, v):
        return _View(x.ctypes.data - v.ctypes.data, x.shape, x.strides)
    if isinstance(x, tuple) and hasattr(x, "_fields"):
        return _Node(type(x), tuple(_encode(f, v) for f in x))
    return x


def _decode(node, v=None):
    if isinstance(node, _Node):
        if v is None:  # the top level: the bus is its field ``v``
            v = node.items[node.cls._fields.index("v")]
        return node.cls(*(_decode(f, v) for f in node.items))
    if isinstance(node, _View):
        return np.ndarray(node.shape, v.dtype, buffer=v, offset=node.offset, strides=node.strides)
    return node


# --------------------------------------------------------------------------------------
# stages owned by the loop: the coupled physics, the recorder, the guard
#
# A compiled function receives a NamedTuple as one argument per array field: a function that
# is not inlined takes arrays or small NamedTuples, never a side's or the loop's whole state
# (a three-line guard taking both SideStates compiled for 20 s).
# --------------------------------------------------------------------------------------


@njit(cache=True)
def record_step(v, sc, rec, rec_pos):
    """Copy the bus and the scalars into record row ``rec_pos``."""
    row = rec[rec_pos]
    c = 0
    for r in range(v.shape[0]):
        row[c] = v[r, 0]
        row[c + 1] = v[r, 1]
        row[c + 2] = v[r, 2]
        c += 3
    for r in range(sc.shape[0]):
        row[c + r] = sc[r]


@njit(cache=True)
def _saturate(tau, tmax):
    """Actuator limits: each joint torque command clipped to ``[-tmax_i, tmax_i]`` (the plant gets
    it); returns whether it clipped."""
    clipped = False
    for i in range(3):
        if tau[i] > tmax[i]:
            tau[i] = tmax[i]
            clipped = True
        elif tau[i] < -tmax[i]:
            tau[i] = -tmax[i]
            clipped = True
    return clipped


@njit(cache=True)
def _limit_tip_force(tau, J, JT, fmax, fcont, heat_c, sc, i_heat, det_min, lam_max, F):
    """The force a joint torque command renders at the tip, ``F = J^-T tau``, kept within
    ``|F| <= fmax`` by scaling the whole command (its direction stays); ``JT``, ``F`` scratch.
    Returns whether it scaled.

    A haptic device's force rating is at its tip (the Omni: 3.3 N peak, 0.88 N continuous), and
    its motors' torque includes the gravity compensation, so the whole command counts. The
    continuous rating acts on a heat state ``H`` (``sc[i_heat]``, N^2), the rendered ``|F|^2``
    low-passed, ``H += (|F|^2 - H) heat_c`` with ``heat_c = dt / tau_heat``. The limit derates
    with it, ``lim^2 = fmax^2 - (fmax^2 - fcont^2) min(H / fcont^2, 1)`` (without a peak rating:
    ``fcont`` once ``H >= fcont^2``): a burst up to ``fmax`` while the motors are cold, a held
    force settles at the continuous rating, and the rendered force has no step."""
    if not (fmax < np.inf or fcont < np.inf):
        return False
    for i in range(3):
        for j in range(3):
            JT[i, j] = J[j, i]
    solve3_damped(JT, tau, det_min, lam_max, F)
    n = np.sqrt(F[0] * F[0] + F[1] * F[1] + F[2] * F[2])
    lim = fmax
    H = sc[i_heat]
    if fcont < lim:
        # the peak derates with the heat, down to the continuous rating once H reaches its
        # square: no step in the rendered force (a step at the rating let the hand jump forward)
        c2 = fcont * fcont
        u = H / c2 if H < c2 else 1.0
        if fmax < np.inf:
            lim = np.sqrt(fmax * fmax - (fmax * fmax - c2) * u)
        elif u >= 1.0:
            lim = fcont
    scaled = False
    if n > lim:
        k = lim / n
        for i in range(3):
            tau[i] *= k
        n = lim
        scaled = True
    if fcont < np.inf:
        sc[i_heat] = H + (n * n - H) * heat_c
    return scaled


@njit(cache=True)
def _diverged(g, ql, qdl, qf, qdf):
    """A non-finite joint state, or one so far out that it can only be a diverging loop."""
    for i in range(3):
        if not (abs(ql[i]) < g.max_joint_angle and abs(qf[i]) < g.max_joint_angle
                and abs(qdl[i]) < g.max_joint_speed and abs(qdf[i]) < g.max_joint_speed):
            return True  # also catches NaN (comparisons are False)
    return False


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
        The next free record row. ``S.flags[0]`` is set (and the run stops) when the state
        diverged (scenario ``guard``).
    """
    # Bind every array once: a read of a NamedTuple's array field costs a reference count,
    # and the tick below reads none (docs/architecture.md: reading them per tick made the
    # loop 1.75 times slower). Names: l_ leader, f_ follower, r_ reference.
    v = S.v
    sc = S.sc
    op = S.op
    ext_xh = S.ext_xh
    ext_fh = S.ext_fh
    tick_a = S.tick
    flags = S.flags
    env_contact = S.env_contact
    phys = S.phys
    fh_s = phys[0]
    fe_s = phys[1]
    ct_s = phys[2]
    X_h = v[V.X_h]
    F_h = v[V.F_h]
    F_e = v[V.F_e]
    F_em = v[V.F_em]
    X_fl = v[V.X_fl]
    fwd = S.fwd
    bwd = S.bwd
    f_in = fwd.inp
    X_m = fwd.out[0]
    Xd_m = fwd.out[1]
    Xdd_m = fwd.out[2]
    F_hf = fwd.out[3]
    b_in = bwd.inp
    b_out = bwd.out
    f_ein, f_eout, f_buf, f_ebuf, f_arr, f_info, f_rng = fwd.einp, fwd.eout, fwd.buf, fwd.ebuf, fwd.arr, fwd.info, fwd.rng
    b_ein, b_eout, b_buf, b_ebuf, b_arr, b_info, b_rng = bwd.einp, bwd.eout, bwd.buf, bwd.ebuf, bwd.arr, bwd.info, bwd.rng
    f_out = fwd.out
    pcs = S.pc
    rates = S.bwd_rates
    Xd_b = rates[0]
    Xdd_b = rates[1]
    sen = S.sensor
    sen_rng, sen_spare, sen_tare = sen.rng, sen.spare, sen.tare
    tmax_l, tmax_f, fmax_l, fcont_l, heat_c_l = P.tau_max_l, P.tau_max_f, P.force_max_l, P.force_cont_l, P.heat_c_l
    # leader (l_) and follower (f_): parameters, then state
    lp = P.leader
    l_nom, l_pl, l_same, l_ext = lp.nominal, lp.plant, lp.plant_is_nominal, lp.external
    l_ikk, l_ikp, l_qlim, l_cp, l_cl = lp.ik_kind, lp.ik_params, lp.qlim, lp.coupled, lp.coupled_lim
    l_dmin, l_lmax, l_kp, l_kv, l_ki = lp.det_min, lp.lam_max, lp.kp, lp.kv, lp.ki
    l_phi, l_ff, l_tin, l_sk, l_sb, l_nnp = lp.phi_edd, lp.accel_ff, lp.nn_target_in, lp.stop_k, lp.stop_b, lp.nn
    L = S.leader
    l_q, l_qd, l_qdd, l_X, l_Xd, l_Xdd = L.q, L.qd, L.qdd, L.X, L.Xd, L.Xdd
    l_qt, l_qdt, l_qddt, l_e, l_tau, l_uN, l_Phi = L.q_t, L.qd_t, L.qdd_t, L.e, L.tau, L.uN, L.Phi
    l_ei, l_nns, l_J, l_Jt, l_M, l_h, l_Mp, l_hp = L.ei, L.nn, L.J, L.J_t, L.M, L.h, L.Mp, L.hp
    l_acc, l_ed, l_edd, l_ffv, l_qn, l_tmp, l_tmp2 = L.acc, L.ed, L.edd, L.ff, L.q_new, L.tmp, L.tmp2
    l_rhs, l_Xs, l_Xds, l_nnin, l_iks, l_wk, l_wkt = L.rhs, L.Xs, L.Xds, L.nn_in, L.ik_scr, L.wk, L.wk_t
    l_third = l_qt if l_tin == 1 else l_qdd  # the compensator's third input (eq. 15: qdd)
    fp = P.follower
    f_nom, f_pl, f_same, f_ext = fp.nominal, fp.plant, fp.plant_is_nominal, fp.external
    f_ikk, f_ikp, f_qlim, f_cp, f_cl = fp.ik_kind, fp.ik_params, fp.qlim, fp.coupled, fp.coupled_lim
    f_dmin, f_lmax, f_kp, f_kv, f_ki = fp.det_min, fp.lam_max, fp.kp, fp.kv, fp.ki
    f_phi, f_ff, f_tin, f_sk, f_sb, f_nnp = fp.phi_edd, fp.accel_ff, fp.nn_target_in, fp.stop_k, fp.stop_b, fp.nn
    Fo = S.follower
    f_q, f_qd, f_qdd, f_X, f_Xd, f_Xdd = Fo.q, Fo.qd, Fo.qdd, Fo.X, Fo.Xd, Fo.Xdd
    f_qt, f_qdt, f_qddt, f_e, f_tau, f_uN, f_Phi = Fo.q_t, Fo.qd_t, Fo.qdd_t, Fo.e, Fo.tau, Fo.uN, Fo.Phi
    f_ei, f_nns, f_J, f_Jt, f_M, f_h, f_Mp, f_hp = Fo.ei, Fo.nn, Fo.J, Fo.J_t, Fo.M, Fo.h, Fo.Mp, Fo.hp
    f_acc, f_ed, f_edd, f_ffv, f_qn, f_tmp, f_tmp2 = Fo.acc, Fo.ed, Fo.edd, Fo.ff, Fo.q_new, Fo.tmp, Fo.tmp2
    f_rhs, f_Xs, f_Xds, f_nnin, f_iks, f_wk, f_wkt = Fo.rhs, Fo.Xs, Fo.Xds, Fo.nn_in, Fo.ik_scr, Fo.wk, Fo.wk_t
    f_third = f_qt if f_tin == 1 else f_qdd  # the compensator's third input (eq. 33: the target)
    # the reference (r_)
    rp = P.ref
    r_est_p, r_adm_p, r_bw_p, r_lim_p, r_sel_p = rp.est, rp.adm, rp.bw, rp.lim, rp.sel
    r_normal, r_has, r_tmin = rp.normal, rp.has_object, rp.transfer_min_time
    R = S.ref
    r_est, r_eo, r_adm, r_bw, r_mode, r_surf, r_tr, r_pen = R.est, R.est_out, R.adm, R.bw, R.mode, R.surf, R.trusted, R.pen
    r_bon, r_bx, r_bt0, r_bT, r_pva = R.blend_active, R.blend_anchor, R.blend_t0, R.blend_T, R.pva
    r_rob, r_accf = R.rob, R.acc_f
    F_lim = v[V.F_limit]
    flim_on = torque_limit_on(r_sel_p)
    fl_gain, fl_rate, fl_damp = r_sel_p.force_gain, r_sel_p.force_rate, r_sel_p.force_damping
    fl_max, fl_margin = r_sel_p.max_force, r_sel_p.exit_margin
    X_r, Xd_r, Xdd_r, X_adm, r_sel = R.X_r, R.Xd_r, R.Xdd_r, R.X_adm, R.sel
    r_K, r_B, r_xe, r_gate, r_Ptr, r_Ku, r_Bu = R.K_hat, R.B_hat, R.xe_hat, R.gate, R.P_trace, R.K_used, R.B_used
    # the rest
    opp = P.op
    env = P.env
    mp = P.mapping
    fwd_p = P.fwd
    bwd_p = P.bwd
    fd, fj, fl, fgb, fbg, fC = fwd_p.delay_ticks, fwd_p.jitter_ticks, fwd_p.loss, fwd_p.p_gb, fwd_p.p_bg, fwd_p.capacity
    bd, bj, bl, bgb, bbg, bC = bwd_p.delay_ticks, bwd_p.jitter_ticks, bwd_p.loss, bwd_p.p_gb, bwd_p.p_bg, bwd_p.capacity
    pp = P.pc
    pc_l = PC_END_L if pp.ends else PC_EIN_L
    pc_f = PC_END_F if pp.ends else PC_EIN_F
    # the torque-level force limit acts after the follower's passivity controller with the end
    # ports on (so that no controller scales its push-back away), before it otherwise (the
    # actuator ports' observer needs the final torque)
    flim_last = flim_on and pp.on and pp.ends
    flim_first = flim_on and not flim_last
    sen_p = P.sensor
    guard = P.guard
    ext_intent = P.external_intent
    ext_force = P.external_force
    dt = P.dt
    substeps = P.substeps
    h = dt / substeps
    kappa = (substeps + 1.0) / (2.0 * substeps)  # the share of a held acceleration's step, semi-implicit Euler
    for _k in range(n_ticks):
        tick = tick_a[0]
        t = tick * dt
        # 1. measure both arms (blocks/side)
        measure_kernel(l_nom, l_wk, l_q, l_qd, l_qdd, l_X, l_Xd, l_Xdd, l_J, l_tmp)
        measure_kernel(f_nom, f_wk, f_q, f_qd, f_qdd, f_X, f_Xd, f_Xdd, f_J, f_tmp)
        # 2. operator, eq. 1 (blocks/operator); a device driver may give F_h instead
        for i in range(3):
            X_h[i] = ext_xh[i] if ext_intent else op[S_XH + i]
        if ext_force:
            for i in range(3):
                F_h[i] = ext_fh[i]
        else:
            operator_force(opp, X_h, l_X, l_Xd, F_h)
        # 3. forward channel: eq. 9, then the channel (blocks/mapping, blocks/channel)
        map_leader_packet(mp, l_X, l_Xd, l_Xdd, F_h, f_in)
        f_ein[0] = pcs[pc_l]  # the leader's E_in of the ports the layer uses
        f_ein[1] = pcs[pc_l + 1]
        channel_kernel(fd, fj, fl, fgb, fbg, fC, f_in, f_ein, f_out, f_eout, f_buf, f_ebuf, f_arr, f_info, f_rng, tick)
        # 4. environment, eq. 4, and force sensor (blocks/environment, blocks/sensor)
        environment_force(env, f_X, f_Xd, F_e, env_contact)
        sensor_read(sen_p, sen_rng, sen_spare, sen_tare, F_e, F_em, t, r_sel, f_Xd, r_normal)
        # 5. the follower's reference, fig. 5 b (blocks/reference)
        reference_kernel(r_est_p, r_adm_p, r_bw_p, r_lim_p, r_sel_p, r_normal, r_has, r_tmin, r_est, r_eo, r_adm,
                         r_bw, r_mode, r_surf, r_tr, r_pen, r_bon, r_bx, r_bt0, r_bT, r_pva, X_r, Xd_r, Xdd_r,
                         X_adm, r_sel, r_K, r_B, r_xe, r_gate, r_Ptr, r_Ku, r_Bu, tick, t, dt, X_m, Xd_m, Xdd_m,
                         F_hf, f_X, f_Xd, F_em, r_rob, r_accf, sen_tare)
        # 6. follower joint target and torque, eq. 28-30
        st_f, det_f = target_kernel(f_ikk, f_ikp, f_nom, f_wkt, f_qlim, f_cp, f_cl, f_dmin, f_lmax, X_r, Xd_r,
                                    Xdd_r, f_qt, f_qn, f_qdt, f_qddt, f_Jt, f_iks, f_tmp, f_tmp2)
        apply_target_offset(pp, pcs, PC_OFF_F, f_qt, f_q, tick == 0)  # the position-modifying passivity controller's slip
        error_kernel(f_q, f_qd, f_qdd, f_qt, f_qdt, f_qddt, f_third, F_em, f_phi, f_ff, dt, f_kp, f_kv, f_ki,
                     f_e, f_ed, f_edd, f_ei, f_ffv, f_Phi, f_nnin)
        torque_kernel(f_nom, f_nnp, f_nns, f_nnin, f_Phi, f_uN, f_ffv, f_e, f_ed, f_ei, f_kp, f_kv, f_ki,
                      f_acc, f_qd, f_wk, f_M, f_h, f_J, F_em, f_tau)
        # the follower port's passivity observer and controller (blocks/passivity) and the force
        # safety layer at the torque (issue 12, blocks/reference; its order: flim_first/last),
        # then the actuator's limit (issue 12; off by default)
        held = False  # the PID integral of eq. 29 held this tick (a limit acts on the command)
        if flim_first:
            held = force_limit_torque(fl_gain, fl_rate, fl_damp, fl_max, fl_margin, r_normal, r_has, F_em, f_X, f_Xd,
                                      r_rob, f_J, f_tau, f_ei, f_e, dt, F_lim)
        # the object port: the measured force on the axes in contact (a noisy reading in free
        # space is no flow: 0.3 N of noise at the follower's speed read as 70 mJ in 13 s)
        for i in range(3):
            f_tmp2[i] = F_em[i] if r_mode[i] != 0.0 else 0.0
        sc[SC.alpha_f] = side_pc(pp, pcs, PC_EIN_F, PC_END_F, PC_D_F, PC_OFF_F, PC_R_F, PC_PREV_F, f_eout[0], f_tau,
                                 f_h, f_q, f_qd, f_M, f_e, f_ei, f_kp, f_kv, f_ki, f_uN, -1.0, dt)
        if flim_last:
            held = force_limit_torque(fl_gain, fl_rate, fl_damp, fl_max, fl_margin, r_normal, r_has, F_em, f_X, f_Xd,
                                      r_rob, f_J, f_tau, f_ei, f_e, dt, F_lim)
        if pp.on and pp.ends:
            friction_into(f_nom, f_qd, f_tmp)
        if port_guard(pp, pcs, PC_END_F, PC_D_F, PC_R_F, PC_PREV_F, PC_OFF_F, f_eout[0], f_tau, f_h, f_tmp, f_q, f_qd,
                      f_M, f_J, f_tmp2, F_em, f_e, f_ei, f_kp, f_ki, mp.S, mp.force_scale, -1.0, dt, kappa) > 0.0 and not held:
            held = True  # the servo does not wind up against the guard
            for i in range(3):
                f_ei[i] -= f_e[i] * dt
        if _saturate(f_tau, tmax_f) and not held:
            for i in range(3):  # the controller respects the actuator: no wind-up against its limit
                f_ei[i] -= f_e[i] * dt
        # 7. backward channel, then the inverse of eq. 9
        for i in range(3):
            b_in[0, i] = f_X[i]
            b_in[1, i] = f_Xd[i]
            b_in[2, i] = f_Xdd[i]
        b_ein[0] = pcs[pc_f]
        b_ein[1] = pcs[pc_f + 1]
        channel_kernel(bd, bj, bl, bgb, bbg, bC, b_in, b_ein, b_out, b_eout, b_buf, b_ebuf, b_arr, b_info, b_rng, tick)
        map_follower_packet(mp, b_out, X_fl, Xd_b, Xdd_b)
        # 8. leader joint target and torque, eq. 10-12
        st_l, det_l = target_kernel(l_ikk, l_ikp, l_nom, l_wkt, l_qlim, l_cp, l_cl, l_dmin, l_lmax, X_fl, Xd_b,
                                    Xdd_b, l_qt, l_qn, l_qdt, l_qddt, l_Jt, l_iks, l_tmp, l_tmp2)
        apply_target_offset(pp, pcs, PC_OFF_L, l_qt, l_q, tick == 0)
        error_kernel(l_q, l_qd, l_qdd, l_qt, l_qdt, l_qddt, l_third, F_h, l_phi, l_ff, dt, l_kp, l_kv, l_ki,
                     l_e, l_ed, l_edd, l_ei, l_ffv, l_Phi, l_nnin)
        torque_kernel(l_nom, l_nnp, l_nns, l_nnin, l_Phi, l_uN, l_ffv, l_e, l_ed, l_ei, l_kp, l_kv, l_ki,
                      l_acc, l_qd, l_wk, l_M, l_h, l_J, F_h, l_tau)
        sc[SC.alpha_l] = side_pc(pp, pcs, PC_EIN_L, PC_END_L, PC_D_L, PC_OFF_L, PC_R_L, PC_PREV_L, b_eout[0], l_tau,
                                 l_h, l_q, l_qd, l_M, l_e, l_ei, l_kp, l_kv, l_ki, l_uN, 1.0, dt)
        if pp.on and pp.ends:
            friction_into(l_nom, l_qd, l_tmp)
        guard_l = port_guard(pp, pcs, PC_END_L, PC_D_L, PC_R_L, PC_PREV_L, PC_OFF_L, b_eout[0], l_tau, l_h, l_tmp, l_q,
                             l_qd, l_M, l_J, F_h, F_h, l_e, l_ei, l_kp, l_ki, mp.S, mp.force_scale, 1.0, dt, kappa) > 0.0
        lim_l = _limit_tip_force(l_tau, l_J, l_Jt, fmax_l, fcont_l, heat_c_l, sc, SC.heat_l, l_dmin, l_lmax,
                                 l_tmp)  # the Omni's force ratings
        if _saturate(l_tau, tmax_l) or lim_l or guard_l:
            for i in range(3):  # no wind-up against the actuator's limit
                l_ei[i] -= l_e[i] * dt
        # 9. both plants over the tick with the control held, semi-implicit Euler sub-steps:
        # the hand, the objects and the stops are physics, re-evaluated at every sub-step
        # (the recorded signals stay the sampled ones)
        for i in range(3):
            fh_s[i] = F_h[i]
            fe_s[i] = -F_e[i]
        for sub in range(substeps):
            if sub > 0:
                kinematics_kernel(l_nom, l_wk, l_q, l_qd, l_Xs, l_Xds, l_J)
                kinematics_kernel(f_nom, f_wk, f_q, f_qd, f_Xs, f_Xds, f_J)
                operator_force(opp, X_h, l_Xs, l_Xds, fh_s)
                environment_force(env, f_Xs, f_Xds, fe_s, ct_s)
                for i in range(3):
                    fe_s[i] = -fe_s[i]
            if not l_ext:  # tau_l + J^T F_h (eq. 2)
                ls = sub == 0 and l_same
                plant_kernel(l_pl, l_wk, l_q, l_qd, l_qdd, l_tau, l_J, fh_s, l_qlim, l_cp, l_cl, l_sk, l_sb,
                             l_M if ls else l_Mp, l_h if ls else l_hp, ls, l_rhs, h)
            if not f_ext:  # tau_f - J^T F_e (eq. 3)
                fs = sub == 0 and f_same
                plant_kernel(f_pl, f_wk, f_q, f_qd, f_qdd, f_tau, f_J, fe_s, f_qlim, f_cp, f_cl, f_sk, f_sb,
                             f_M if fs else f_Mp, f_h if fs else f_hp, fs, f_rhs, h)
        # 10. the operator's intent advances with the force the hand felt
        act = operator_intent_step(opp, op, t + dt, dt, F_h)
        # 11. record; stop on a diverging state
        sc[SC.t] = t
        sc[SC.F_star] = op[S_FSTAR]
        sc[SC.ik_l] = st_l
        sc[SC.ik_f] = st_f
        sc[SC.action] = act
        sc[SC.detJ_f] = det_f
        sc[SC.E_l] = pcs[PC_EIN_L] - pcs[PC_EOUT_L]
        sc[SC.E_f] = pcs[PC_EIN_F] - pcs[PC_EOUT_F]
        sc[SC.D_l] = pcs[PC_D_L]
        sc[SC.D_f] = pcs[PC_D_F]
        sc[SC.E_end_l] = pcs[PC_END_L] - pcs[PC_END_L + 1]
        sc[SC.E_end_f] = pcs[PC_END_F] - pcs[PC_END_F + 1]
        sc[SC.lost_fwd] = f_info[1]
        sc[SC.lost_bwd] = b_info[1]
        sc[SC.delay_fwd] = f_info[2] * dt
        sc[SC.delay_bwd] = b_info[2] * dt
        if tick % rec_every == 0 and rec_pos < rec.shape[0]:
            record_step(v, sc, rec, rec_pos)
            rec_pos += 1
        tick_a[0] = tick + 1
        if _diverged(guard, l_q, l_qd, f_q, f_qd):
            flags[0] = 1.0
            break
    return rec_pos


# --------------------------------------------------------------------------------------
# allocation (Python side, once per run): the blocks' outputs are views of the bus
# --------------------------------------------------------------------------------------

_SIDE_OUTPUTS = ("q", "qd", "qdd", "X", "Xd", "Xdd", "q_t", "qd_t", "qdd_t", "e", "tau", "uN", "Phi")
_SIDE_ROWS = {
    "leader": ("q_l", "qd_l", "qdd_l", "X_l", "Xd_l", "Xdd_l", "q_lt", "qd_lt", "qdd_lt", "e_l", "tau_l", "uN_l", "Phi_l"),
    "follower": ("q_f", "qd_f", "qdd_f", "X_f", "Xd_f", "Xdd_f", "q_ft", "qd_ft", "qdd_ft", "e_f", "tau_f", "uN_f",
                 "Phi_f"),
}


def make_state(P: LoopParams, *, ql0, qf0, op_state, est_state, bw_state, adm_state, nn_l, nn_f,
               sensor_state: SensorState, X_r0, seed: int = 0) -> LoopState:
    """Allocate a state at rest at the given postures, wiring every block's outputs to the bus."""
    from teleadapt.blocks.channel import channel_state
    from teleadapt.blocks.estimator import N_OUT as EST_N_OUT
    from teleadapt.blocks.reference import reference_state
    from teleadapt.blocks.side import side_state

    v = np.zeros((N_VEC, 3))
    row = {name: v[i] for i, name in enumerate(V._fields)}
    sides = {}
    for side, nn in (("leader", nn_l), ("follower", nn_f)):
        sides[side] = side_state(dict(zip(_SIDE_OUTPUTS, (row[r] for r in _SIDE_ROWS[side]))), nn)
    f0 = V._fields.index(FORWARD_ROWS[0])
    assert V._fields[f0:f0 + len(FORWARD_ROWS)] == FORWARD_ROWS, "forward packet rows must be adjacent on the bus"
    from teleadapt.blocks.channel import STREAM_BACKWARD, STREAM_FORWARD

    fwd = channel_state(P.fwd, len(FORWARD_ROWS), out=v[f0:f0 + len(FORWARD_ROWS)], seed=seed, stream=STREAM_FORWARD)
    bwd = channel_state(P.bwd, len(BACKWARD_ROWS), seed=seed, stream=STREAM_BACKWARD)
    ref = reference_state({k: row[k] for k in REFERENCE_OUTPUTS}, est=est_state, est_out=np.zeros((3, EST_N_OUT)),
                          adm=adm_state, bw=bw_state)
    sides["leader"].q[:] = ql0
    sides["leader"].q_t[:] = ql0
    sides["follower"].q[:] = qf0
    sides["follower"].q_t[:] = qf0
    ref.X_r[:] = X_r0  # the reference starts at the follower
    ref.X_adm[:] = np.nan
    return LoopState(
        tick=np.zeros(1, np.int64),
        v=v,
        sc=np.zeros(len(SCALARS)),
        leader=sides["leader"],
        follower=sides["follower"],
        op=op_state,
        fwd=fwd,
        bwd=bwd,
        bwd_rates=np.zeros((2, 3)),
        env_contact=np.zeros(3),
        sensor=sensor_state,
        ref=ref,
        phys=np.zeros((3, 3)),
        ext_xh=np.array(op_state[S_XH:S_XH + 3]),
        flags=np.zeros(1),
        ext_fh=np.zeros(3),
        pc=np.zeros(N_PC),
    )
