"""The follower's Cartesian reference (fig. 5 b): selection matrix, WRLS estimator, adaptive
admittance, Butterworth filter and limiter, per axis (sec. 4.2, eq. 26-27, 42-48).

On each axis that carries an object the stage runs, every tick:

1. the WRLS estimator (eq. 42-48, :mod:`teleadapt.blocks.estimator`) on the follower's
   position and velocity and the measured force;
2. the selection state machine (:mod:`teleadapt.blocks.selection`): free, learning,
   admittance; at contact onset the estimator restarts at the contact point, when its gate
   opens the admittance and the filter start bumplessly at the current reference;
3. on a free axis the mapped leader, reached through a minimum-jerk transfer after the
   start and after every contact (position, velocity and acceleration stay continuous);
   while learning a penetration that integrates the force error; in admittance the
   trajectory of eq. 26 with the trusted estimate, through the Butterworth filter (eq. 27)
   and the limiter (sec. 4.2.2).

Axes without an object are always free.

Inputs, outputs, state and parameters

=====================  =======  ======  ==================================================
name                   unit     kind    meaning
=====================  =======  ======  ==================================================
``X_m, Xd_m, Xdd_m``   m...     input   mapped leader trajectory (forward channel)
``F_hf``               N        input   operator force, follower frame (forward channel)
``X_f, Xd_f``          m, m/s   input   follower position and velocity (measured)
``F_em``               N        input   measured environment force (sensor)
``X_r, Xd_r, Xdd_r``   m...     output  the follower's reference after the selection
``X_adm``              m        output  admittance trajectory (NaN on free axes)
``sel``                -        output  0 free, 1 learning, 2 admittance
``K_hat, B_hat,``      N/m...   output  estimator outputs (NaN on axes without object)
``xe_hat, gate,``
``P_trace``
``K_used, B_used``     N/m...   output  estimate handed to the admittance (NaN otherwise)
``est, est_out``       -        state   WRLS state and outputs per axis
``adm, bw``            -        state   admittance and filter states per axis
``mode``               -        state   selection state per axis
``surf``               m        state   surface the reference uses on a constrained axis
``trusted``            N/m...   state   last trusted ``[K^, B^]`` per axis
``pen``                m        state   commanded penetration while learning
``blend_*``            m, s     state   transfer: active, anchor, start time, duration
``normal``             -        param   inward normal of the object on each axis (0: none)
``transfer_min_time``  s        param   shortest transfer (scenario ``selection``)
=====================  =======  ======  ==================================================
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit

from teleadapt.blocks.admittance import AdmittanceParams, admittance_reset, admittance_step
from teleadapt.blocks.estimator import (
    OUT_B,
    OUT_GATE,
    OUT_K,
    OUT_TRACE,
    OUT_XE,
    DRIFT_P0 as EST_DRIFT_P0,
    N_UPD as EST_N_UPD,
    P as EST_P,
    PRIOR_BAND as EST_PRIOR_BAND,
    RESID_MS as EST_RESID_MS,
    X0 as EST_X0,
    WRLSParams,
    estimator_drift,
    estimator_hold,
    estimator_k_rel_std,
    estimator_outputs,
    estimator_predict,
    estimator_predict_contact,
    estimator_reset,
    estimator_reset_prior,
    estimator_step,
)
from teleadapt.blocks.filters import ButterworthParams, LimiterParams, butterworth_reset, butterworth_step, limiter_step
from teleadapt.blocks.profiles import MIN_JERK_PEAK, min_jerk_rates
from teleadapt.blocks.selection import ADMIT, EV_DISTRUST, EV_ENTER, EV_EXIT, EV_NONE, EV_TRUST, LEARN, SelectionParams, selection_update

__all__ = ["ReferenceParams", "ReferenceState", "reference_state", "reference_step", "reference_kernel", "OUTPUTS",
           "force_limit_torque"]

#: the noise variance below which guard (f)'s prior on the drift rate is not widened, N^2
_DRIFT_VAR_FLOOR = 1e-4

#: largest reading that a release by withdrawal or advance re-tares as drift, N
_RETARE_MAX = 2.0

#: time constant with which the torque-level limit's integral lets go once the follower no
#: longer presses (the force below half the limit), s
_FORCE_LIMIT_HOLD = 1.0
#: ... and with which it lets go once the follower is exit_margin outside where the touch
#: began (the hold is for a follower hovering at the surface its error pushes it into; in
#: fig. 9 B's case it otherwise pushed the withdrawn follower 1.3 mm off its free path), s
_FORCE_LIMIT_RELEASE = 0.02
#: below this the integral is zero (the exponential decay would never end it), N
_FORCE_LIMIT_ZERO = 1e-3

#: the torque-level limit holds the force at this share of the reference layer's limit, so
#: that its regulation error stays under that limit. Measured on the envelope's 10 kg tool
#: without the follower's compensator: the limit lags a push that rises and turns by
#: 0.25-0.45 N over 100 ms (the servo holds the arm against the push-back); at 0.97 the
#: 100 ms mean reached 1.006 of twice the peak push plus 1 N (variant 61), at 0.90 at most
#: 0.98 (docs/robustness.md)
_FORCE_LIMIT_SHARE = 0.90

#: while learning, the withdrawal that ends a released contact counts from the surface the
#: untrusted estimate puts F_onset / K^ outside the onset point once the relative standard
#: error of K^ is under this (a trusted estimate always counts)
_WITHDRAW_K_REL = 0.25

#: the learning phase's probe: it starts once the relative standard error of K^ is under this
#: (its amplitude is set from K^; guard (e)'s predicted-push test waits for the same), its
#: amplitude rises with this time constant (s), and its crest stays under this share of the
#: force limit
_PROBE_K_REL = 0.5
_PROBE_RISE = 0.2
_PROBE_LIMIT_SHARE = 0.8

#: a released trusted contact ends once the follower is this share of exit_margin (plus what the
#: reading could press it in) outside the trusted surface
_SURFACE_MARGIN = 0.05

#: a follower withdrawing faster than this does not enter a contact, m/s
_ENTRY_WITHDRAW_SPEED = 0.005

#: the release's least back-off speed while the operator pulls away, m/s
_RELEASE_SPEED_MIN = 0.01
#: ... and while learning, m/s
_RELEASE_SPEED_MIN_LEARN = 0.02
#: a learning release that has backed the follower this share of exit_margin behind the onset
#: point goes on while the hand stays under _RELEASE_LATCH_HAND times the leave force
_RELEASE_LATCH_BEHIND = 0.4
_RELEASE_LATCH_HAND = 2.0

#: under the robust rule a sample updates the estimate only where it predicts at least this share
#: of the entry threshold (guard e; 0.5 kept a pure spring's B^ over 0.5 N s/m for 3.8 s under
#: 0.05 N of noise, 0.25 let a hover on a residual bias take K^ 52 % off, docs/robustness.md)
_UPDATE_PUSH_SHARE = 0.35

#: columns of the reference block's robust-rule state ``rob`` (ReferenceState)
N_ROB = 32

#: output ports, in the order of the signal bus
OUTPUTS = ("X_r", "Xd_r", "Xdd_r", "X_adm", "sel", "K_hat", "B_hat", "xe_hat", "gate", "P_trace", "K_used", "B_used")


class ReferenceParams(NamedTuple):
    est: WRLSParams
    adm: AdmittanceParams
    bw: ButterworthParams
    lim: LimiterParams
    sel: SelectionParams
    normal: np.ndarray  # (3,) inward normal of the object on each axis, 0.0 where none
    has_object: np.ndarray  # (3,) bool
    transfer_min_time: float  # s


class ReferenceState(NamedTuple):
    # outputs (views of the signal bus)
    X_r: np.ndarray
    Xd_r: np.ndarray
    Xdd_r: np.ndarray
    X_adm: np.ndarray
    sel: np.ndarray
    K_hat: np.ndarray
    B_hat: np.ndarray
    xe_hat: np.ndarray
    gate: np.ndarray
    P_trace: np.ndarray
    K_used: np.ndarray
    B_used: np.ndarray
    # state
    est: np.ndarray  # (3, N_STATE)
    est_out: np.ndarray  # (3, N_OUT)
    adm: np.ndarray  # (3, 3)
    bw: np.ndarray  # (3, k)
    mode: np.ndarray  # (3,) FREE, LEARN, ADMIT (float)
    surf: np.ndarray  # (3,) m
    trusted: np.ndarray  # (3, 2) [K^, B^]
    pen: np.ndarray  # (3,) m
    blend_active: np.ndarray  # (3,) 1.0 while a transfer runs
    blend_anchor: np.ndarray  # (3,) m, the reference the transfer starts from
    blend_t0: np.ndarray  # (3,) s
    blend_T: np.ndarray  # (3,) s
    # scratch
    pva: np.ndarray  # (3,) [penetration, velocity, acceleration] along the normal
    # issue 12 (selection module docstring): per axis [force average, its noise variance,
    # entry count, exit count, release back-off (m), safety back-off (m), last free reference
    # (m), variance samples, surface known, force at the onset (N, slow average), follower at the
    # onset (m), slow force average (10 x noise_window samples, N), this tick's force limit (N),
    # the torque-level limit's integral (N), the follower's last position that did not read as a touch (m),
    # 1.0 while the approach limit holds the reference back because the follower ran ahead of it,
    # the probe's time since it started (s), time learning with the gate shut (s), its amplitude (m),
    # the re-touch prior (estimator.retouch_prior): 1.0 when held, K^ (N/m), B^ (N s/m), x^_e (m),
    # the estimator's P_KK, P_KB, P_BB (normalised) and averaged squared residual (N^2) when last trusted,
    # the sensor tare's lag per unit drift rate at the estimator's reset (s), the reset's time (s),
    # time pushed without an estimator update (s), 1.0 once that starved the estimate this contact,
    # 1.0 while a learning release runs (2.0 once its latch has held it on)]
    rob: np.ndarray = np.zeros((3, N_ROB))
    acc_f: np.ndarray = np.zeros(3)  # rate-limited mapped leader acceleration, m/s^2
    tare: np.ndarray = np.zeros((5, 3))  # the sensor's tare (the loop passes the sensor's own)


def reference_state(rows: dict, *, est, est_out, adm, bw) -> ReferenceState:
    """A fresh reference state; ``rows`` maps each name of :data:`OUTPUTS` to its bus row."""
    z = np.zeros
    return ReferenceState(**{k: rows[k] for k in OUTPUTS}, est=est, est_out=est_out, adm=adm, bw=bw, mode=z(3),
                          surf=z(3), trusted=z((3, 2)), pen=z(3), blend_active=z(3), blend_anchor=z(3), blend_t0=z(3),
                          blend_T=z(3), pva=z(3), rob=z((3, N_ROB)), acc_f=z(3), tare=z((5, 3)))


@njit(cache=True, inline="always")
def torque_limit_on(sp):
    """Whether :func:`force_limit_torque` acts: a finite ``max_force`` and any of its gains."""
    return sp.max_force < np.inf and sp.force_gain + sp.force_rate + sp.force_damping > 0.0


@njit(cache=True, inline="always")
def _mark_reset(rob, a, tare, t):
    """What the robust rule keeps of an estimator reset on axis ``a``: the tare's lag per unit
    drift rate and the time (``_untared_drift``), and no update missed yet (``_probe_goal``)."""
    rob[a, 27] = tare[4, a]
    rob[a, 28] = t
    rob[a, 29] = 0.0
    rob[a, 30] = 0.0


@njit(cache=True, inline="always")
def _untared_drift(est_p, est, rob, a, n, t):
    """The drift (N along the normal, >= 0) that the reading already held when the estimator
    was reset: the rate at which its offset walked since (the sensor's drift, guard d) times the
    tare's lag per unit drift rate then (seconds; it grows while the tare pauses, as it does while
    the follower moves into its object, sensor module), at most what the slow average reads
    beyond the walk.
    The estimate takes it for the surface (``x^_e = x0 - c0 / K^``): ``d / K^`` outside it."""
    walk = n * estimator_drift(est_p, est, a)
    tc = t - rob[a, 28]
    if not (walk > 0.0 and tc > 0.0 and rob[a, 27] > 0.0):
        return 0.0
    d = walk / tc * rob[a, 27]
    f_r = rob[a, 11] - walk
    if d > f_r:
        d = f_r
    return d if d > 0.0 else 0.0


@njit(cache=True, inline="always")
def _avg_sigma(var, window):
    """The noise (N) of an exponential average over ``window`` samples of a white reading of
    variance ``var`` (N^2): ``sqrt(var / (2 window - 1))``."""
    return np.sqrt(var / (2.0 * window - 1.0))


@njit(cache=True, inline="always")
def _entry_threshold(sp, var):
    """The averaged force that enters a contact: ``max(enter_force, noise_k sigma)``, ``sigma`` the
    noise of the ``noise_window`` average from the raw variance ``var`` (N^2)."""
    sig = _avg_sigma(var, sp.noise_window)
    return sp.noise_k * sig if sp.noise_k * sig > sp.enter_force else sp.enter_force


@njit(cache=True, inline="always")
def _start_transfer(X_r, active, anchor, t0, Tb, a, X_m, vmax, t_min, t):
    """Begin a bumpless transfer of axis ``a`` from the current reference to the mapped leader."""
    d0 = X_m[a] - X_r[a]
    if abs(d0) < 1e-9:
        active[a] = 0.0
        return
    active[a] = 1.0
    anchor[a] = X_r[a]
    t0[a] = t
    T = MIN_JERK_PEAK * abs(d0) / vmax  # the blend's peak speed is vmax
    Tb[a] = T if T > t_min else t_min


@njit(cache=True, inline="always")
def _free_reference(X_r, Xd_r, Xdd_r, active, anchor, t0, Tb, a, X_m, Xd_m, Xdd_m, t):
    """Free axis: the mapped leader, after a transfer where one is under way.

    ``X_r = X_a + (X_m - X_a) s(tau)`` from the anchor ``X_a``, with the rates of the
    product, so that position, velocity and acceleration stay continuous while ``X_m`` moves.
    """
    xm = X_m[a]
    if active[a] > 0.0:
        T = Tb[a]
        tau = (t - t0[a]) / T
        if tau < 1.0:
            xa = anchor[a]
            sv, ds, dds = min_jerk_rates(tau)
            sd = ds / T
            sdd = dds / (T * T)
            d = xm - xa
            X_r[a] = xa + d * sv
            Xd_r[a] = Xd_m[a] * sv + d * sd
            Xdd_r[a] = Xdd_m[a] * sv + 2.0 * Xd_m[a] * sd + d * sdd
            return
        active[a] = 0.0
    X_r[a] = xm
    Xd_r[a] = Xd_m[a]
    Xdd_r[a] = Xdd_m[a]


@njit(cache=True, inline="always")
def reference_step(p, s, tick, t, dt, X_m, Xd_m, Xdd_m, F_hf, X_f, Xd_f, F_em):
    """One tick of the follower's reference on all three axes (see the module docstring)."""
    reference_kernel(p.est, p.adm, p.bw, p.lim, p.sel, p.normal, p.has_object, p.transfer_min_time, s.est,
                     s.est_out, s.adm, s.bw, s.mode, s.surf, s.trusted, s.pen, s.blend_active, s.blend_anchor,
                     s.blend_t0, s.blend_T, s.pva, s.X_r, s.Xd_r, s.Xdd_r, s.X_adm, s.sel, s.K_hat, s.B_hat,
                     s.xe_hat, s.gate, s.P_trace, s.K_used, s.B_used, tick, t, dt, X_m, Xd_m, Xdd_m, F_hf, X_f,
                     Xd_f, F_em, s.rob, s.acc_f, s.tare)


@njit(cache=True, inline="always")
def _probe_goal(sp, est_p, est, est_out, rob, a, fh_n, f_goal, thr, releasing, safety, dt, pushing):
    """The learning phase's probe on axis ``a``: ``(dither amplitude m, force goal N)``.

    While the operator pushes and the gate stays shut ``probe_after`` s with ``K^`` known to
    within half (its relative standard error), a dither of force amplitude ``F_p =
    max(probe_force_min, probe_noise_k sigma)`` (``sigma`` the raw reading's noise) excites the
    estimator: its amplitude ``F_p / |K^ + i w B^|``, at most ``probe_speed_max / w``, followed
    through a first-order lag (``_PROBE_RISE``, also when it ends). The goal's trough stays
    ``F_p`` above the entry threshold and its crest under ``_PROBE_LIMIT_SHARE`` of the force
    limit.

    A starved estimate (``rob[a, 29]``: pushed ``probe_after`` s without one update since the
    last, latched in ``rob[a, 30]`` until the contact ends): the goal rises to that trough, no
    dither, while ``K^`` is not yet known for the probe. A touch held at the hand's light push
    presses less deep than guard (e) takes samples (the onset's lagging average put that point
    0.031 mm into 14 500 N/m, 0.45 N, and a 0.1-0.3 N hold stayed outside it for 12 s with 9
    updates: no probe, no gate, envelope-interior-s8's 46)."""
    amp = 0.0
    fc = f_goal
    if releasing or not (fh_n >= sp.leave_force or pushing) or f_goal <= 0.0:
        rob[a, 17] = 0.0
        rob[a, 29] = 0.0
    else:
        rob[a, 17] += dt
        rob[a, 29] += dt  # pushed since the last update (guard (e) zeroes it on one)
        if rob[a, 29] >= sp.probe_after:
            rob[a, 30] = 1.0
        ready = rob[a, 17] >= sp.probe_after and est[a, EST_N_UPD] >= est_p.gate_min_updates \
            and estimator_k_rel_std(est_p, est, a) < _PROBE_K_REL
        if ready or (rob[a, 17] >= sp.probe_after and rob[a, 30] > 0.5):
            fp = sp.probe_noise_k * np.sqrt(rob[a, 1])
            if fp < sp.probe_force_min:
                fp = sp.probe_force_min
            fc = f_goal if f_goal > thr + fp else thr + fp
            if safety:
                top = _PROBE_LIMIT_SHARE * rob[a, 12]
                if fc + fp > top:
                    fp = 0.5 * (top - thr)
                    if fp < 0.0:
                        fp = 0.0
                    fc = thr + fp
                    if fc < f_goal:
                        fc = f_goal
            if ready:
                w = 2.0 * np.pi * sp.probe_hz
                k = est_out[a, OUT_K]
                bw_ = est_out[a, OUT_B] * w
                amp = fp / np.sqrt(k * k + bw_ * bw_)
                if amp > sp.probe_speed_max / w:
                    amp = sp.probe_speed_max / w
    rob[a, 18] += (amp - rob[a, 18]) * (dt / _PROBE_RISE)
    if amp == 0.0 and rob[a, 18] < 1e-9:
        rob[a, 18] = 0.0
        rob[a, 16] = 0.0
    return rob[a, 18], fc


@njit(cache=True)
def reference_kernel(est_p, adm_p, bw_p, lim_p, sp, normal, has_object, t_min, est, est_out, adm, bw, mode, surf,
                     trusted, pen, b_on, b_x, b_t0, b_T, pva, X_r, Xd_r, Xdd_r, X_adm, sel, K_hat, B_hat, xe_hat,
                     gate_out, P_trace, K_used, B_used, tick, t, dt, X_m, Xd_m, Xdd_m, F_hf, X_f, Xd_f, F_em, rob,
                     acc_f, tare):
    """:func:`reference_step` on the block's arrays (for a caller that binds them once)."""
    vmax = sp.transfer_speed
    robust = sp.robust
    safety = sp.max_force < np.inf
    torque_layer = torque_limit_on(sp)
    # the mapped leader's acceleration, rate limited when jerk_max is finite (Omni at a stop)
    if sp.jerk_max < np.inf:
        jd = sp.jerk_max * dt
        for a in range(3):
            d = Xdd_m[a] - acc_f[a]
            if tick == 0:
                d = 0.0  # start from rest
            if d > jd:
                d = jd
            elif d < -jd:
                d = -jd
            acc_f[a] += d
        xdd_src = acc_f
    else:
        xdd_src = Xdd_m
    for a in range(3):
        if not has_object[a]:
            # no object on this axis: always free
            if tick == 0:
                _start_transfer(X_r, b_on, b_x, b_t0, b_T, a, X_m, vmax, t_min, t)
            _free_reference(X_r, Xd_r, Xdd_r, b_on, b_x, b_t0, b_T, a, X_m, Xd_m, xdd_src, t)
            X_adm[a] = np.nan
            sel[a] = 0.0
            K_hat[a] = np.nan
            B_hat[a] = np.nan
            xe_hat[a] = np.nan
            gate_out[a] = 0.0
            P_trace[a] = np.nan
            K_used[a] = np.nan
            B_used[a] = np.nan
            continue
        n = normal[a]
        state = int(mode[a])
        # a trusted surface lies deeper by the drift the reading held at the reset, over K^: the
        # estimate took that drift (the tare's lag, grown while it paused through the approach)
        # for the surface (0.28 N on 265 N/m put it 1 mm out, and a released follower 0.9 mm off the
        # object read as touching it for 0.32 s)
        s_in = 0.0
        d_pre = 0.0
        if robust and state == ADMIT and trusted[a, 0] > 0.0:
            d_pre = _untared_drift(est_p, est, rob, a, n, t)
            s_in = d_pre / trusted[a, 0]
        if est_p.update_inside > 0.5:
            # guard (e) of the estimator: only in contact, with the follower at or inside the
            # surface: the last position that did not read as a touch (a 100 mm/s impact on
            # 50 000 N/m runs on 0.2 mm in the 5 debounce ticks, and a 0.5 N rest is 0.01 mm
            # deep), or the estimated surface when it lies further out once 10 updates ran (the
            # averaged reading crosses the threshold 0.6 mm deep in 900 N/m at 29 mm/s, and the
            # learning phase's first back-off runs through those 0.6 mm at 27 mm/s: the samples
            # that tell B); a bounce or a pull-away reads zero force outside it
            # (or, once starved (rob[a, 30], _probe_goal), a re-touch holding its prior: the
            # prior's surface (its K^ 0.2 % off on 27 100 N/m) bounds the samples where the re-touch's
            # impact, 2.3 N at 15 mm/s, left the last non-touch point 0.05 mm deep, 1.4 N, deeper
            # than the starved hold presses; envelope-interior-s6's 59)
            informed = (est[a, EST_N_UPD] >= 10.0 or (robust and rob[a, 30] > 0.5 and est[a, EST_PRIOR_BAND] > 0.0)) \
                and est_out[a, OUT_K] >= est_p.gate_k_min
            # Under the robust rule the estimated surface extends the samples outward only once K^
            # is known to better than half (the probe's test), or once the contact starved: the
            # first updates of a light touch on 1134 N/m put K^ at 300-1300 N/m and the surface
            # 0.2-1.4 mm out, 68 samples of the follower's rebound, up to 0.6 mm outside the
            # object, read no force there, and they kept K^ 21 % low for the whole contact
            # (envelope-interior-s7's 53); a starved hold 0.02 mm outside the last non-touch
            # point on 17 300 N/m still needs the surface of ten updates (K^ 5 % off,
            # envelope-interior-s2's 44)
            known = informed and not (robust and estimator_k_rel_std(est_p, est, a) >= _PROBE_K_REL)
            x_in = n * (rob[a, 14] if robust else est[a, EST_X0])
            if (known or (informed and rob[a, 30] > 0.5)) and n * est_out[a, OUT_XE] < x_in:
                x_in = n * est_out[a, OUT_XE]
            use = state != 0 and n * X_f[a] >= x_in
            if use and known:
                # the object pushes and cannot pull: where the estimate predicts no push (the
                # follower leaves faster than the damper lets the surface follow, f = 0) the
                # linear law does not hold either (without this test object 1's first touch, whose
                # damper lets go, left K^ at 498 N/m and B^ at 9.4 N s/m). Under the robust rule
                # at least 0.35 of the entry threshold: below it the sensor cannot tell a touch from
                # its residual bias (a follower hovering at the surface read 0.15 N of bias
                # there, and those samples ran K^ from 684 to 10 N/m in 0.5 s). Not while K^ is
                # known to no better than half (the probe's test): ten updates fitted to noise
                # put the surface 0.86 mm inside a 396 N/m object at 8 963 N/m, predicted no push
                # wherever the follower pressed less deep, and so refused every later sample
                # (the estimate locked itself, the gate never opened; envelope-interior-s4's 16)
                if robust:
                    # the contact's push, without the drift the offset walked since the onset: a
                    # follower leaving the surface still reads that drift (0.35 N after 5 s at
                    # 0.033 N/s, and those samples ran K^ from 568 to 363 N/m in 0.5 s)
                    use = n * estimator_predict_contact(est_p, est, a, X_f[a], Xd_f[a]) > (
                        _UPDATE_PUSH_SHARE * _entry_threshold(sp, rob[a, 1]))
                else:
                    use = n * estimator_predict(est_p, est, a, X_f[a], Xd_f[a]) > 0.0
            if use and state == ADMIT and sp.release_pull and n * F_hf[a] < sp.leave_force and (
                    n * (X_m[a] - surf[a]) < s_in or n * (X_m[a] - X_f[a]) < -sp.exit_margin):
                # the operator lets go of a trusted contact: what the follower reads on its way
                # out is the release, with whatever the sensor drifted meanwhile (1 N after 13 s
                # at 0.04 N/s: read as contact while the follower withdrew 16 mm, K^ 1165 -> 23 N/m)
                use = False
        else:
            use = True  # every sample (the paper rule)
        if use:
            estimator_step(est_p, est, a, X_f[a], Xd_f[a], F_em[a])
            rob[a, 29] = 0.0  # an update: the estimate is not starved (_probe_goal)
        else:
            estimator_hold(est, a, est_p.offset_walk if robust and state == ADMIT else 0.0, est_p.drift_dt)
        estimator_outputs(est_p, est, a, est_out[a])
        gate = est_out[a, OUT_GATE] > 0.5
        fh_n = n * F_hf[a]
        leader_pen = n * (X_m[a] - surf[a]) - s_in
        leader_lead = n * (X_m[a] - X_f[a])
        fm = n * F_em[a]
        thr = sp.enter_force
        f_dec = fm
        releasing = False
        # the mapped leader advances exit_margin or more ahead of the follower: the operator
        # pushes on by position, whatever the hand's force (an operator model that pushes what it
        # feels held 0.04-0.1 N while it ran the leader 15 mm into an 88 N/m object, and the
        # learning phase, taking that for a release, kept the follower at the onset point)
        deep_advance = leader_lead > sp.exit_margin and n * Xd_m[a] > 0.0
        if robust or safety:
            # force average and its noise floor (estimated while free)
            w = sp.noise_window
            fa = rob[a, 0] + (fm - rob[a, 0]) / w
            rob[a, 0] = fa
            rob[a, 11] += (fm - rob[a, 11]) / (10.0 * w)  # the drift test's slower average
            f_dec = fa
            if state == 0:
                dv = fm - fa
                if rob[a, 7] < 100.0 or dv * dv < 16.0 * rob[a, 1]:
                    rob[a, 7] += 1.0
                    nv = rob[a, 7] if rob[a, 7] < 500.0 else 500.0
                    rob[a, 1] += (dv * dv - rob[a, 1]) / nv
            thr = _entry_threshold(sp, rob[a, 1])
        if robust:
            # the operator no longer pushes (and, once trusted, the mapped leader is outside):
            # let go; while learning, not pushing is enough (a touch that is not pushed on is
            # either let go by force or, when the force does not fall, found to be drift)
            # (while learning, an operator whose mapped leader still advances ahead of a follower
            # that does not touch has not let go: through the soft leader a 1 mm/s approach
            # pushes 0.06 N; a touch that presses is let go as before, its first back-off tells B)
            advancing = leader_lead > 0.0 and n * Xd_m[a] > 0.0 and (f_dec < 0.5 * thr or deep_advance)
            releasing = sp.release_pull and fh_n < sp.leave_force and (
                (state == LEARN and not advancing) or leader_pen < 0.0 or n * (X_m[a] - X_f[a]) < -sp.exit_margin)
            # a learning release that has backed the follower _RELEASE_LATCH_BEHIND exit_margin behind
            # the onset point goes on while the hand stays under twice the leave force: the leader
            # tracks the follower, so the back-off pulled the hand over the leave force and the return
            # let it under again, a 4 Hz swing 3-3.5 mm deep that never reached the object while the
            # reading held 0.16-0.25 N of untared drift (envelope-interior-s2's 26, s7's 3, s11's 12,
            # docs/robustness.md); now it withdraws to its exit (`withdrawn`, below)
            d_on = n * (X_f[a] - rob[a, 10])  # the follower against where the touch began (in contact)
            latched = sp.release_pull and state == LEARN and rob[a, 31] > 0.5 and not releasing \
                and not advancing and fh_n < _RELEASE_LATCH_HAND * sp.leave_force \
                and d_on < -_RELEASE_LATCH_BEHIND * sp.exit_margin
            if latched:
                releasing = True
            rob[a, 31] = (2.0 if (latched or rob[a, 31] > 1.5) else 1.0) if (releasing and state == LEARN) else 0.0
            new = state
            ev = EV_NONE
            if state == 0:
                # (not while the follower withdraws from the object: a static object's force only
                # falls then, and what rises is the drift the last contact's reading carries out;
                # 0.3 N of it entered a contact 40 ms after a release and held it 0.5 s)
                if f_dec > thr and (sp.press_entry or leader_lead >= -sp.exit_margin) \
                        and n * Xd_f[a] > -_ENTRY_WITHDRAW_SPEED:
                    rob[a, 2] += 1.0
                else:
                    rob[a, 2] = 0.0
                    rob[a, 14] = X_f[a]  # the last position that did not read as a touch
                if rob[a, 2] >= sp.debounce:
                    new = LEARN
                    ev = EV_ENTER
                    rob[a, 2] = 0.0
                    rob[a, 3] = 0.0
                    rob[a, 4] = 0.0
                    rob[a, 8] = 1.0  # a surface is known on this axis
                    rob[a, 9] = rob[a, 11]  # force at the onset (slow average)
                    rob[a, 10] = X_f[a]  # where the follower was at the onset
            else:
                depth = n * (X_f[a] - surf[a])  # the follower (measured) against the contact surface
                # withdrawn exit_margin without the force falling, or advanced exit_margin
                # without it rising: the reading is drift, not contact. Withdrawn counts from
                # the deeper of the surface in use and the onset point: a drifting reading
                # moves the estimated surface out with the follower (x^_e ran 600 -> 517 mm
                # under 0.05 N/s of drift), the onset point stays where the touch was (d_on)
                # once K^ is trusted the surface lies at most F_onset / K^ outside the onset
                # point: a follower withdrawn past that (and a fifth of exit_margin) touches
                # nothing, however slowly it withdraws (a drifted reading of 0.4 N held the state
                # 0.33 s after the pull-away while the follower crept back the 5 mm)
                # (while learning, the estimate once its standard error is under _WITHDRAW_K_REL,
                # taken at its lower bound K^ (1 - 2 rel): a drifted 0.3 N reading held a released
                # light touch 0.39 s while the follower withdrew the 5 mm at the release's speed)
                w_on = sp.exit_margin
                k_w = 0.0
                if state == ADMIT and trusted[a, 0] > 0.0:
                    k_w = trusted[a, 0]
                elif state == LEARN and est[a, EST_N_UPD] >= est_p.gate_min_updates:
                    kr = estimator_k_rel_std(est_p, est, a)
                    if kr < _WITHDRAW_K_REL:
                        k_w = est_out[a, OUT_K] * (1.0 - 2.0 * kr)
                if k_w > 0.0:
                    f_on = rob[a, 9] if rob[a, 9] > thr else thr
                    w_k = f_on / k_w + 0.2 * sp.exit_margin
                    if w_k < w_on:
                        w_on = w_k
                withdrawn = releasing and (depth < -sp.exit_margin or d_on < -w_on)
                k_s = 0.0  # the stiffness, damping and surface a release is judged against
                b_s = 0.0
                x_s = 0.0
                if state == ADMIT and trusted[a, 0] > 0.0:
                    k_s = trusted[a, 0]
                    b_s = trusted[a, 1]
                    x_s = surf[a]
                elif state == LEARN and rob[a, 19] > 0.5 and rob[a, 20] > 0.0:
                    # learning from the re-touch prior: the prior's surface is known as well
                    # (a noisy reading entered 3 mm outside a surface trusted at 25 600 N/m, and
                    # the release withdrew the 5 mm from that point for 0.6 s)
                    k_s = rob[a, 20]
                    b_s = rob[a, 21]
                    x_s = rob[a, 22]
                if releasing and k_s > 0.0 and not withdrawn:
                    # a trusted contact let go, the follower outside the trusted surface by more
                    # than the reading could press it in (and _SURFACE_MARGIN for the surface's
                    # own error): it touches nothing, the reading is drift (0.28 N of it held the
                    # state 0.5 s while a sagging follower crept out the 1 mm past the onset point)
                    # The reading: the slow average (it lags a falling force, so it errs on
                    # holding on), but no more than the 10-sample average plus its noise (noise_k of
                    # its sigma) and, while the follower withdraws, the damper's share B^ |v| (a
                    # touching follower that withdraws reads K d - B |v|): the slow average took
                    # 0.3 s to follow a release from 2 N to 0.33 N of drift, and a sagging follower
                    # held 0.17-0.36 mm outside the surface stayed inside the 0.26-0.70 mm it had to
                    # clear for 0.5 s (envelope-interior-s15's 41, docs/robustness.md); less the
                    # drift the estimate's offset walked through the contact
                    # (guard d; 0.17 N of it after a 15 s hold on 98 N/m held the state 0.35 s
                    # after the pull-away), at least its noise floor (noise_k of its sigma), not
                    # the entry threshold: enter_force / K^ is 3 mm on 98 N/m
                    # (less the drift it held at the reset, which is no push either; the surface
                    # then lies s_in deeper)
                    f_now = f_dec + sp.noise_k * _avg_sigma(rob[a, 1], sp.noise_window)
                    v_n = n * Xd_f[a]
                    if v_n < 0.0:
                        f_now -= b_s * v_n
                    f_w = rob[a, 11] if rob[a, 11] < f_now else f_now
                    f_w -= n * estimator_drift(est_p, est, a) + d_pre
                    f_n = sp.noise_k * _avg_sigma(rob[a, 1], 10.0 * sp.noise_window)
                    if not f_n > 0.0:
                        f_n = thr
                    if f_w < f_n:
                        f_w = f_n
                    withdrawn = n * (X_f[a] - x_s) - s_in < -(f_w / k_s + _SURFACE_MARGIN * sp.exit_margin)
                # the follower and the mapped leader are exit_margin outside where the touch
                # began and nothing is read: no contact, whatever the operator's force (under
                # 0.3 N of noise on 50 N/m the estimate ran 30 mm out and an operator pressing
                # 0.3 N on the way out held the state; a follower that a safety back-off holds
                # off while the leader is still inside keeps its contact)
                left = (d_on < -sp.exit_margin and n * (X_m[a] - rob[a, 10]) < -sp.exit_margin
                        and f_dec < 0.5 * thr)
                # (on the slow average: under 0.3 N of noise a soft object's rise, 0.25 N over
                # 5 mm of 50 N/m, was lost in the 10-sample average's noise and re-tared away)
                advanced = state == LEARN and depth > sp.exit_margin and rob[a, 11] - rob[a, 9] < 0.5 * thr
                # a learning release's back-off holds the follower outside where the touch began,
                # the mapped leader is outside it too and nothing is read: the operator's hand
                # pushes the leader toward the surface, not on the object (at 0.10-0.125 N, just
                # over the leave force, it held the state 0.4 s while the back-off came back)
                # (once latched, on the slow average too: under 0.25 N of noise the 10-sample average
                # dipped under half the threshold over 0.2 N of drift and ended the contact there,
                # without the re-tare its withdrawal gives, envelope-interior-s7's 53)
                backed_off = (state == LEARN and rob[a, 4] > 0.0 and d_on < 0.0 and leader_pen < 0.0
                              and f_dec < 0.5 * thr and (rob[a, 31] < 1.5 or rob[a, 11] < 0.5 * thr))
                if (fh_n < sp.leave_force and leader_pen < 0.0 and (
                        f_dec < 0.5 * thr or (not sp.press_entry and leader_pen < -sp.exit_margin))) \
                        or withdrawn or advanced or left or backed_off:
                    rob[a, 3] += 1.0
                else:
                    rob[a, 3] = 0.0
                if rob[a, 3] >= sp.debounce:
                    new = 0
                    ev = EV_EXIT
                    rob[a, 3] = 0.0
                    f_rt = f_dec if (withdrawn or advanced) else 0.0
                    if state == LEARN and withdrawn and rob[a, 31] > 1.5:
                        # a latched release's withdrawal: what it reads is drift (it did not fall
                        # over the withdrawal), and the 10-sample average near half the threshold
                        # is a coin toss; re-tare the slow average (left in, 0.2 N of drift entered
                        # a contact 1.6 mm outside the object and held the admittance off it on
                        # K^ 59 % low, envelope-interior-s7's 53). Not after every learning
                        # withdrawal: after a bounce the slow average still holds its force (an
                        # uncompensated tool's next impact then held 131-164 ms, four runs)
                        f_rt = rob[a, 11]
                    if state == ADMIT and f_rt < 0.5 * thr:
                        # the drift the reading holds by the estimate: what the tare missed at the
                        # onset and what the offset walked since. The 10-sample average alone is a
                        # coin toss under noise: 0.245 N of drift (5.8 s at 0.042 N/s) was re-tared
                        # or carried into free space by 20 ms of timing, and carried, with the
                        # tare paused by a 0.3 m/s move, it entered a contact 63 mm off the object
                        # (envelope-interior-s4's 24)
                        f_rt = n * estimator_drift(est_p, est, a) + _untared_drift(est_p, est, rob, a, n, t)
                    if 0.5 * thr <= f_rt <= _RETARE_MAX:
                        # re-tare the sensor axis: what it reads is not a contact
                        tare[0, a] += n * f_rt
                        tare[4, a] = 0.0
                        rob[a, 0] = 0.0
                        rob[a, 11] = 0.0
                elif state == LEARN and gate and (est[a, EST_PRIOR_BAND] <= 0.0 or (
                        not releasing and (fh_n >= sp.leave_force or rob[a, 4] <= 0.0 or safety) and (
                        f_dec <= fh_n + thr or est[a, EST_N_UPD] >= est_p.gate_relax_updates))):
                    # (a gate opened on the last contact's estimate hands it on while the operator
                    # pushes or advances and the touch does not press beyond the push: a re-touch
                    # that is let go stays in the learning phase, whose release lets go of it (in
                    # admittance an uncompensated 6 kg tool's sag held 1.1 N on 933 N/m for 0.14 s
                    # while the operator pushed 0.02 N), and an impact's overshoot is the
                    # learning phase's to take back (the admittance does not feed the force back:
                    # handed on 50 ms into a landing on 50 000 N/m it held 5.7 N for a 2.2 N push),
                    # at most until gate_relax_after: an uncompensated tool's sag presses beyond
                    # the push for good (fig. 9 B), and it waited through whole contacts; an
                    # operator who only advances, not pushing, gets it once the release's back-off
                    # is gone: unwound at the hand-on, the reference ran 3.3 mm in within 0.13 s
                    # and a sagging tool 3 mm ahead of it pressed 1.4 N against a 1.06 N limit;
                    # under the force safety layer the back-off comes back at the force's pace
                    # and is kept through the hand-on: waiting for it to be gone, a slow approach
                    # on 20 000 N/m bounced between touch and release and was never handed on)
                    new = ADMIT
                    ev = EV_TRUST
                elif state == ADMIT and not gate and not releasing:
                    # the estimate no longer fits (its gate closed): learn again, not an
                    # admittance on what is left of it (K^ at gate_k_min held the reference
                    # 5 mm off the object through a 2 N push); not while the operator lets go:
                    # the release runs on the last trusted estimate to its exit (learning anew,
                    # a follower already off a 64 N/m object held the state 0.5 s)
                    new = LEARN
                    ev = EV_DISTRUST
        else:
            new, ev = selection_update(sp, state, fm, fh_n, leader_pen, leader_lead, gate)
        if ev == EV_ENTER:
            if est_p.drift_dt > 0.0:
                # guard (f)'s prior on the drift rate, in the estimator's coordinates (its P is
                # the covariance over the residual's variance): drift_std over the noise floor
                vn = rob[a, 1] if rob[a, 1] > _DRIFT_VAR_FLOOR else _DRIFT_VAR_FLOOR
                est[a, EST_DRIFT_P0] = est_p.drift_std * est_p.drift_std / vn
            if robust and est_p.retouch_prior > 0.5 and rob[a, 19] > 0.5 and abs(X_f[a] - rob[a, 22]) <= sp.exit_margin:
                # a re-touch where the last trusted estimate put the surface: the same object,
                # as far as the loop can tell; start from that estimate (the offset learnt
                # afresh) and let the new samples confirm or correct it, instead of learning
                # from nothing (a 0.5 s re-touch under 0.19 N of noise on 54 N/m ended before
                # the gate opened; a light re-touch that hovered on 0.13 N of residual bias took
                # K^ from 2244 to 772 N/m against 2266, docs/robustness.md)
                estimator_reset_prior(est_p, est, a, X_f[a], rob[a, 20], rob[a, 21], rob[a, 22], rob[a, 23],
                                      rob[a, 24], rob[a, 25], rob[a, 26])
            else:
                estimator_reset(est_p, est, a, X_f[a])
            _mark_reset(rob, a, tare, t)
            estimator_outputs(est_p, est, a, est_out[a])
            surf[a] = X_f[a]  # contact point until an estimate is trusted
            pen[a] = 0.0
            if robust and safety:
                # a follower ahead of its reference (an uncompensated tool's weight) touched:
                # the reference stays where it was, the safety back-off taking the lead, instead
                # of jumping to the contact point: that took away the servo's pull that held the
                # sag (10 kg without the follower's compensator: 10 mm, 27 N at a 20 mm/s touch)
                lead = n * (X_f[a] - X_r[a])  # X_r: last tick's reference
                if lead > rob[a, 5]:
                    rob[a, 5] = lead
        elif ev == EV_DISTRUST:
            # bumpless: the learning phase's penetration from the reference before the
            # back-offs, against the onset point; the estimator starts afresh from here
            xr0 = X_r[a] + n * (rob[a, 4] + rob[a, 5])
            surf[a] = rob[a, 10]
            pen[a] = n * (xr0 - surf[a])
            if pen[a] < 0.0:
                # the reference outside the onset point (the learning phase keeps its penetration
                # >= 0): learning starts where the reference is (the limiter's floor jumped it
                # 1.06 mm in to the onset point on 151 N/m)
                surf[a] = xr0
                pen[a] = 0.0
            rob[a, 19] = 0.0  # the estimate no longer fits: no prior for the next contact
            estimator_reset(est_p, est, a, X_f[a])
            _mark_reset(rob, a, tare, t)
            estimator_outputs(est_p, est, a, est_out[a])
        elif ev == EV_TRUST:
            surf[a] = est_out[a, OUT_XE]
            trusted[a, 0] = est_out[a, OUT_K]
            trusted[a, 1] = est_out[a, OUT_B]
            # bumpless: admittance at the current reference's penetration, filter there; the
            # reference before the back-offs (they are subtracted after the filter again: a
            # filter started at the backed-off reference ran it the back-off's depth inward,
            # 10 mm and 32 N for the leading follower of a 10 kg tool)
            xr0 = X_r[a]
            if robust or safety:
                xr0 += n * (rob[a, 4] + rob[a, 5])
            pen0 = n * (xr0 - surf[a])
            if pen0 < 0.0:
                pen0 = 0.0
            admittance_reset(adm_p, adm, a, pen0)
            butterworth_reset(bw_p, bw, a, xr0)
        mode[a] = new
        if new == ADMIT and gate:
            # the estimate keeps adapting while trusted (eq. 26 is adaptive)
            surf[a] = est_out[a, OUT_XE]
            trusted[a, 0] = est_out[a, OUT_K]
            trusted[a, 1] = est_out[a, OUT_B]
            if robust and est_p.retouch_prior > 0.5:
                rob[a, 19] = 1.0
                rob[a, 20] = est_out[a, OUT_K]
                rob[a, 21] = est_out[a, OUT_B]
                rob[a, 22] = est_out[a, OUT_XE]
                rob[a, 23] = est[a, EST_P + 0]
                rob[a, 24] = est[a, EST_P + 1]
                rob[a, 25] = est[a, EST_P + 4]
                rob[a, 26] = est[a, EST_RESID_MS]
        if new == ADMIT:
            admittance_step(adm_p, adm, a, fh_n, trusted[a, 0], trusted[a, 1], False, pva)
            u = surf[a] + n * pva[0]
            X_adm[a] = u
            butterworth_step(bw_p, bw, a, u, pva)
            # limiter on the penetration relative to the surface (sec. 4.2.2)
            pva[0] = n * (pva[0] - surf[a])
            pva[1] = n * pva[1]
            pva[2] = n * pva[2]
            limiter_step(lim_p, a, pva)
            X_r[a] = surf[a] + n * pva[0]
            Xd_r[a] = n * pva[1]
            Xdd_r[a] = n * pva[2]
        else:
            X_adm[a] = np.nan
            if ev == EV_EXIT or tick == 0:
                _start_transfer(X_r, b_on, b_x, b_t0, b_T, a, X_m, vmax, t_min, t)  # no jump to a distant leader
            _free_reference(X_r, Xd_r, Xdd_r, b_on, b_x, b_t0, b_T, a, X_m, Xd_m, xdd_src, t)
            if new == 0 and sp.approach_speed_max < np.inf:
                # safe first touch: into the object no faster than approach_speed_max
                vlim = sp.approach_speed_max
                alim = 0.0
                near = sp.approach_zone <= 0.0 or (rob[a, 8] > 0.5 and n * (X_r[a] - surf[a]) > -sp.approach_zone)
                by_lead = False
                if not near and tick > 0 and (rob[a, 15] > 0.5 or n * (X_f[a] - rob[a, 6]) > sp.lead_margin):
                    # the follower runs ahead of its (last) reference: it touches first; once
                    # held back, the reference stays limited until it has caught up (no jump)
                    near = True
                    by_lead = True
                rob[a, 15] = 0.0
                k_land = trusted[a, 0]
                if robust and near and not k_land > 0.0:
                    # a surface learnt but not yet trusted: K^ at its upper bound once known to
                    # better than half (_PROBE_K_REL). Under a hand below the leave force the first
                    # touches on 18 400-22 200 N/m were released one by one with the gate shut,
                    # the hand ran the free leader 12-14 mm in meanwhile, and the reference came
                    # back at approach_speed_max: 2.2-3.2 N for a 0.5 N push (envelope-interior-s19's
                    # 40, s20's 47, docs/robustness.md). The surface is the last onset point: the
                    # estimate's x^_e after so few samples was further off (s20's 47 then failed)
                    kr = estimator_k_rel_std(est_p, est, a)
                    if kr < _PROBE_K_REL:
                        k_land = est_out[a, OUT_K] * (1.0 + 2.0 * kr)
                if near and sp.landing_force > 0.0 and rob[a, 8] > 0.5 and k_land > 0.0:
                    # landing on the known surface: slow enough that the servo's overshoot
                    # into a stiffness K^ stays near landing_force (selection module docstring);
                    # on the profile the reference decelerates at landing_decel (fed forward)
                    gap = n * (surf[a] - rob[a, 6])
                    gf = n * (surf[a] - X_f[a])  # a follower ahead of its reference lands first
                    if gf < gap:
                        gap = gf
                    if gap < 0.0:
                        gap = 0.0
                    vt = sp.landing_force / (k_land * sp.landing_time)
                    vl = np.sqrt(vt * vt + 2.0 * sp.landing_decel * gap)
                    if vl < vlim:
                        vlim = vl
                        if gap > 0.0:
                            alim = -sp.landing_decel
                lim = vlim * dt
                if near and tick > 0 and ev != EV_EXIT and n * (X_r[a] - rob[a, 6]) > lim:
                    X_r[a] = rob[a, 6] + n * lim
                    Xd_r[a] = n * vlim
                    Xdd_r[a] = n * alim
                    if by_lead:
                        rob[a, 15] = 1.0
                rob[a, 6] = X_r[a]
            else:
                rob[a, 15] = 0.0
            if new == LEARN:
                # before the estimate is trusted the follower neither follows the (soft,
                # deeper) mapped leader nor jumps back: its penetration integrates the
                # force error, keeping at least a light touch so the estimator is excited
                f_goal = fh_n if fh_n > sp.enter_force else sp.enter_force
                if releasing:
                    f_goal = 0.0  # the operator pulls away: no light touch kept
                d_amp = 0.0
                if robust and sp.probe_noise_k > 0.0:
                    d_amp, f_goal = _probe_goal(sp, est_p, est, est_out, rob, a, fh_n, f_goal, thr, releasing,
                                                safety, dt, deep_advance)
                f_lr = n * F_em[a]
                if robust and est_p.drift_dt > 0.0:
                    # the reading less the drift the estimate's offset took since the onset (guard
                    # f's rate with it): a reading that rises while the follower holds still is
                    # no push (0.5 N of drift at 0.05 N/s held the follower at the onset point,
                    # unexcited, while the operator ran the leader 18 mm in)
                    f_lr -= n * estimator_drift(est_p, est, a)
                rate = sp.learn_rate * (f_goal - f_lr)
                pen[a] += rate * dt
                pva[0] = pen[a]
                pva[1] = rate
                pva[2] = 0.0
                limiter_step(lim_p, a, pva)
                pen[a] = pva[0]
                X_r[a] = surf[a] + n * pva[0]
                Xd_r[a] = n * pva[1]
                Xdd_r[a] = 0.0
                if d_amp > 0.0:
                    # the probe's dither on top (its phase runs from the probe's start)
                    w = 2.0 * np.pi * sp.probe_hz
                    ph = w * rob[a, 16]
                    X_r[a] += n * d_amp * np.sin(ph)
                    Xd_r[a] += n * d_amp * w * np.cos(ph)
                    Xdd_r[a] -= n * d_amp * w * w * np.sin(ph)
                    rob[a, 16] += dt
            else:
                rob[a, 16] = 0.0
                rob[a, 17] = 0.0
                rob[a, 18] = 0.0
        if robust or safety:
            # back-offs after the limiter: release (operator pulls away) and force safety
            kg = est_out[a, OUT_K]
            if kg < sp.safety_k_floor:
                kg = sp.safety_k_floor
            vs = sp.safety_speed
            fmax = sp.max_force  # the force the safety layer holds to (the operator's push too)
            if safety and sp.push_factor > 0.0:
                fp = sp.push_factor * (fh_n if fh_n > 0.0 else 0.0) + sp.push_offset
                if fp < fmax:
                    fmax = fp
            # the level the back-offs come back to: with the torque-level layer on, where it holds
            # the force (0.90 of the limit); the reference pushing in to the limit while that
            # layer pushed out held a sagging 9.4 kg tool over its bound for 0.1 s after an impact
            f_hold = _FORCE_LIMIT_SHARE * fmax if torque_layer else fmax
            rel0 = rob[a, 4]
            if new != 0 and releasing:
                r = sp.safety_rate * f_dec / kg
                r_min = _RELEASE_SPEED_MIN_LEARN if new == LEARN else _RELEASE_SPEED_MIN
                if r < r_min:
                    # the operator pulls away: back off at least this fast (on a stiff K^ the law
                    # above moved 0.35 mm/s, and a drifted 0.4 N reading held the contact 0.8 s),
                    # twice as fast while learning (a reading that does not fall over exit_margin
                    # of withdrawal is drift: at 10 mm/s that test alone took 0.5 s)
                    r = r_min
                r = vs if r > vs else (-vs if r < -vs else r)
                rob[a, 4] += r * dt
            else:
                # what is left of the release back-off comes back at 0.1 safety_speed, and in
                # contact under the force safety layer no faster than its law lets the force
                # rise to the limit (at 25 mm/s it ran a sagging follower 0.65 mm into
                # 18 000 N/m in 26 ms, 2.1 N under a 0.02 N push)
                ru = vs * 0.1
                if safety and new != 0 and rob[a, 5] > 0.0:
                    ru = 0.0  # the safety back-off comes back first, at its own law's pace
                elif safety and new != 0:
                    rf = sp.safety_rate * (f_hold - f_dec) / kg
                    if rf < 0.0:
                        rf = 0.0
                    if rf < ru:
                        ru = rf
                rob[a, 4] -= ru * dt
            if rob[a, 4] < 0.0 or new == 0:
                rob[a, 4] = 0.0
            saf0 = rob[a, 5]
            if safety:
                rob[a, 12] = fmax
                r = sp.safety_rate * (f_dec - fmax) / kg
                if torque_layer:
                    if f_dec > f_hold:
                        # between the torque layer's level and the limit the reference goes no
                        # deeper: the back-off takes up the mode's reference speed into the object
                        vin = n * Xd_r[a]
                        if r < vin:
                            r = vin
                        if r < 0.0:
                            r = 0.0
                    else:
                        r = sp.safety_rate * (f_dec - f_hold) / kg
                r = vs if r > vs else (-vs if r < -vs else r)
                rob[a, 5] += r * dt
                if rob[a, 5] < 0.0:
                    rob[a, 5] = 0.0
            if ev == EV_EXIT:
                # the transfer starts at last tick's reference, back-offs included: keep the
                # release in the anchor (it decays with the transfer), take the safety out
                b_x[a] += n * saf0
                X_r[a] += n * saf0
                rel0 = 0.0
            off = rob[a, 4] + rob[a, 5]
            if off != 0.0 or rel0 + saf0 != 0.0:
                X_r[a] -= n * off
                Xd_r[a] -= n * (off - rel0 - saf0) / dt
        sel[a] = mode[a]
        K_hat[a] = est_out[a, OUT_K]
        B_hat[a] = est_out[a, OUT_B]
        xe_hat[a] = est_out[a, OUT_XE]
        gate_out[a] = est_out[a, OUT_GATE]
        P_trace[a] = est_out[a, OUT_TRACE]
        K_used[a] = trusted[a, 0] if new == ADMIT else np.nan
        B_used[a] = trusted[a, 1] if new == ADMIT else np.nan


@njit(cache=True)
def force_limit_torque(gain, rate, damping, max_force, exit_margin, normal, has_object, F_em, X_f, Xd_f, rob, J, tau,
                       ei, e, dt, push):
    """The force safety layer at the follower's torque (issue 12; selection module docstring).

    The reference-level layer backs the reference off; it cannot bound the force when the
    follower does not track its reference (a 10 kg tool without the follower's compensator
    ran 10-35 mm from it and held 237 N on 50 000 N/m). Here, on every object axis, the
    excess of the measured force over this tick's limit (``rob[a, 12]``, the reference
    layer's ``min(max_force, push_factor F_h + push_offset)``) is no longer cancelled by the
    ``J^T F^_e`` term of eq. 30 but pushed back against, with a damper on the follower's
    speed into the object while over the limit (an impact's energy) and an integral that
    holds a steady push (a tool's uncompensated weight) at the limit::

        p = force_gain max(x, 0) + force_damping max(v, 0) [x > 0] + z
        z' = force_rate min(x, max_force)        while pressing (F >= F_lim / 2)
        z' = -z / 1 s                            otherwise, near the surface (it holds back
                                                 the push a while, so that the follower comes
                                                 back slowly)
        z' = -z / 20 ms                          once the follower is exit_margin outside
                                                 where the touch began
        tau -= J^T n p,        x = F - F_lim,  z >= 0 (below 1 mN: 0)

    with ``F_lim`` 0.90 of the reference layer's limit (``_FORCE_LIMIT_SHARE``: its regulation error
    stays under it).

    While it pushes, the PID's integral of eq. 29 is held (it would wind up against the
    limit). Writes ``push`` (N, along each axis's inward normal) and returns whether it acted.
    ``gain, rate, damping, max_force, exit_margin``: the selection parameters ``force_gain``,
    ``force_rate``, ``force_damping``, ``max_force``, ``exit_margin``, as scalars (measured,
    benchmarks/results/force_limit_speed.json: the parameter tuple as the argument, 0.75-1.0 of
    the loop's speed before the limit; inlined into the tick, 0.67-0.75; scalars, 1.12-1.62 in a
    run where the old tree itself varied 21-30 k ticks/s).
    """
    acted = False
    for a in range(3):
        push[a] = 0.0
        if not has_object[a]:
            continue
        n = normal[a]
        fl = _FORCE_LIMIT_SHARE * rob[a, 12]
        fm = n * F_em[a]
        ex = fm - fl
        z = rob[a, 13]
        if fm >= 0.5 * fl:
            z += rate * (ex if ex < max_force else max_force) * dt
        elif n * (X_f[a] - rob[a, 10]) < -exit_margin:
            z -= z * dt / _FORCE_LIMIT_RELEASE  # withdrawn from where the touch began: let go
        else:
            z -= z * dt / _FORCE_LIMIT_HOLD
        if z < _FORCE_LIMIT_ZERO:
            z = 0.0
        rob[a, 13] = z
        p = z
        if ex > 0.0:
            p += gain * ex
            vn = n * Xd_f[a]
            if vn > 0.0:
                p += damping * vn
        if p > 0.0:
            acted = True
            push[a] = p
            for i in range(3):
                tau[i] -= J[a, i] * n * p
    if acted:
        for i in range(3):
            ei[i] -= e[i] * dt
    return acted
