"""Online environment estimation: weighted (forgetting-factor) recursive least squares.

Paper sec. 4.2.3, eq. 42-48, one independent estimator per Cartesian axis. The model is
eq. 4 on one axis, ``f = B x' + K (x - x_e)``, written linear in the parameters with a
constant column so that the rest position ``x_e`` is identified too::

    f = phi^T theta,   phi = [(x - x0) / l, x' / v, 1],   theta = [K l, B v, c]
    x_e = x0 - c / K

* ``x0`` is the regressor origin (m), set by :func:`estimator_reset` to the position at
  contact onset. The paper's ``phi = [X, X']`` fits ``f = K X + B X'`` and cannot represent
  ``x_e``; with the absolute position as regressor the ``K`` and ``c`` columns would be
  nearly collinear (``x ~ 0.6 m`` against penetrations of millimetres).
* ``l`` (``position_scale``, m) and ``v`` (``velocity_scale``, m/s) normalise the regressor
  so that its three columns are of order one; ``P(0) = p0 I`` and every covariance bound
  are in these normalised coordinates. With ``l = v = 1`` it is the plain regressor.
* ``f`` is the measured environment force on the axis (N, the robot-exerted force ``F_e``
  of eq. 4, sensor ``F^_e``). For an object approached from above (eq. 51) ``f < 0``; the
  model and the estimator are the same.

Update, eq. 46-48 (``lambda`` = forgetting factor)::

    L     = P phi / (lambda + phi^T P phi)                       (47)
    theta = theta + L (f - phi^T theta)                          (46)
    P     = (P - L phi^T P) / lambda,  then P = (P + P^T) / 2    (48)

Guards (SYSTEM.md sec. 6; each is a parameter and can be switched off):

(a) *freeze*: while ``|f| < force_threshold`` (no contact, nothing to learn from) theta and
    P are held. ``force_threshold = 0`` switches it off.
(b) *covariance bound*: the ``1/lambda`` inflation of eq. 48 is limited to
    ``max(1, p_max / trace)``, so an update never raises ``trace(P)`` above ``p_max`` (nor
    above its value before the update): ``trace(P) <= max(trace(P(0)), p_max)`` always.
    Steady contact (constant regressor) therefore cannot blow P up. The default
    ``p_max = 10`` is well below ``trace(P(0)) = 3e4``: after a reset the estimator runs as
    plain least squares until it is well informed (``trace(P) < 10``), and from then on
    forgets only as much as keeps ``trace(P)`` at ``p_max`` (a constant-trace regime).
    This is what makes ``lambda = 0.90`` usable with a noisy force sensor: with
    ``p_max = 3e4`` the estimator remembers about 10 samples and, at 0.05 N of noise, K^
    is 11 % off (RMS) after a push, against 0.6 % with ``p_max = 10`` (docs/blocks.md).
    ``p_max = inf`` switches the bound off.
(c) *reset*: :func:`estimator_reset` at contact onset sets the regressor origin ``x0`` and
    puts P back to ``P(0)`` and theta to the prior ``[k_prior l, b_prior v, 0]``
    (rest position at ``x0``; the paper's ``theta(0) = 0``). The step does the same by
    itself at the first update after ``auto_reset_after`` consecutive frozen samples
    (a new contact), with ``x0`` = the position of that sample; ``inf`` switches the
    automatic reset off.
(d) *offset walk* (``offset_walk = q > 0``, the robust rule with ``lambda = 1``): ``q`` is
    added to ``P_cc`` at every update, a random walk of the offset ``c`` (a Kalman filter
    whose only moving parameter is ``c``). A force reading that drifts during a steady hold
    (sensor drift, 0.05 N/s in issue 12) then moves ``c`` and not ``K^``: with exponential
    forgetting the hold's constant regressor forgot what the push had taught about ``K``,
    and 0.7 N of drift over 14 s took ``K^`` from 500 to 144 N/m. ``q = (dt / T_c)^2``
    gives ``c`` a memory of about ``T_c``. In admittance the walk goes on in time: a sample the
    reference holds there (guard e) adds ``q`` as well (:func:`estimator_hold`), so that the
    drift of a hold without usable samples is the offset's when samples resume, not ``K``'s
    (while learning it does not: the gate, which reads ``P``, then stayed shut for whole
    contacts, docs/robustness.md).
    With ``lambda = 1`` the prior ``P(0)`` never fades:
    it must be uninformative (the robust rule's ``p0 = 1e8``). The walk is then read as the
    sensor's drift, not as the object moving: a fourth parameter ``c0``, the offset at the reset,
    has no regressor of its own and does not walk (``C0`` and its covariances ``PC``, the same
    Kalman update; a fixed-point smoother of ``c``), and the rest position the loop uses is
    ``x_e = x0 - c0 / K`` (with ``x0 - c / K`` the surface ran out with 0.5 N of drift over a
    13 s hold and took the follower off the object while the operator pushed, docs/robustness.md).
    ``theta``, ``P`` and the predictions are those of the 3-parameter filter: ``c0`` never feeds
    back.
(e) *inside only* (``update_inside``, applied by the reference block, which knows the
    contact state and the object's normal): a sample updates only while the axis is in
    contact and the follower is at or inside the surface (its last position before the force
    read as a touch; the outer of that and ``x^_e`` once 10 updates ran, under the robust rule
    once ``K^`` is also known to better than half or the contact starved), and where the
    estimate predicts a push (the object cannot pull; under the robust rule at least 0.35 of
    the entry threshold, and the contact's push, :func:`estimator_predict_contact`, without
    the drift the offset walked since the reset). The spring-damper law holds
    only in contact: a bounce off a stiff object or the pull-away at the end gives samples
    of zero force outside it, which the force freeze (a) let through under sensor noise
    (0.3 N on 50 000 N/m: ``K^`` 63 % low) and under a drifted reading (K^ 47 % low after
    the release). The choice is on the position, not the measured force, so that noise
    does not select the samples (a force threshold keeps the samples whose noise is
    positive near the surface, and biases ``K^`` low). With it the robust rule sets
    ``force_threshold = 0``. Held samples go through :func:`estimator_hold`.
(f) *drift rate* (``drift_dt > 0``, with guard d): the offset's drift rate ``r`` (N/s) is a
    fourth parameter of the regression (guard d's ``c0`` is none), regressor ``tau`` the time
    since the reset (``TAU``, advanced by ``drift_dt`` at every update, frozen sample and hold):
    ``f = phi^T theta + r tau``. A steady
    approach makes the penetration a ramp in time, indistinguishable from a drifting reading:
    with the walk alone ``K^ -> K + r / v`` (81.6 N/m on 54 N/m at 1.7 mm/s and 0.048 N/s); a
    hold then tells ``r``, and the covariance of ``K`` with ``r`` built during the approach mends
    ``K^``. ``r``'s prior variance is the column ``DRIFT_P0`` (set by the caller, kept by a reset;
    0: ``p0``). :func:`estimator_drift` includes ``r tau``; the contact prediction and ``x_e`` do
    not. ``theta``/``P`` of the 3-parameter filter are the marginals of the joint one (``PR``,
    ``PC_R``: ``r``'s covariances).

Confidence gate (column ``GATE``, output ``OUT_GATE``): the estimate may be handed to the
admittance model only when, since the last reset, *all* of

* at least ``gate_min_updates`` updates ran (not frozen),
* the positions of the updates (and the reset point ``x0``) span at least
  ``gate_min_range`` (m): ``K`` is not identifiable before the penetration changes (the
  "gentle touch" trap), *or*, when ``gate_min_force_range > 0``, the measured forces of the
  updates span at least ``gate_min_force_range + 6 sigma_e`` (N; ``sigma_e`` the residual's
  RMS, so that noise alone does not count): a force range is reached on any stiffness, a
  fixed penetration of 0.3 mm is 15 N on a 50 000 N/m object (issue 12),
* the normalised a-priori residual ``|f - phi^T theta| / max(|f|, residual_force_floor)``,
  averaged over an exponential window of ``residual_window`` samples, is at most
  ``gate_max_residual``,
* ``K^ >= gate_k_min`` (N/m),
* the standard error of ``K^``, ``sigma_e sqrt(P_KK) / l`` with ``sigma_e^2`` the averaged
  squared residual, is at most ``gate_max_k_std K^`` (the covariance criterion: it keeps
  the gate shut under sensor noise until K is actually determined); after
  ``gate_relax_updates`` updates without it, ``gate_relaxed_k_std`` (when larger) instead:
  a precise estimate where the noise allows one, a coarser one rather than none (0.3 N of
  noise on 500 N/m never reaches 1 %, issue 12); with ``gate_relax_ramp_updates > 0`` the
  limit rises linearly from ``gate_max_k_std`` to ``gate_relaxed_k_std`` over that many
  updates (a 5 % estimate is more than 10 % off one time in twenty, and a constant push never
  mends it: an estimate the contact can still make precise is not handed on coarse).

After :func:`estimator_reset_prior` (a contact that starts from an earlier contact's estimate)
the excitation criterion is taken as met (the earlier contact met it) and the standard-error
limit is the larger of ``gate_max_k_std`` and ``gate_relaxed_k_std`` from the start: the gate
opens once ``gate_min_updates`` updates agree with the estimate (the residual criterion,
which starts pessimistic as after any reset). A ``K^`` that moves more than ``PRIOR_BAND``
from the prior refutes it: a different object, learnt afresh from that sample on
(:func:`estimator_reset`, same origin; an open gate closes). The band is three of the prior's
standard errors until the gate opens, then at least ``PRIOR_OPEN_BAND`` (10 %) of the prior.

Once open, the gate is latched until the next reset, except that it closes again when the
averaged normalised residual exceeds ``gate_close_residual`` or ``K^`` falls below
``gate_k_min`` (hysteresis, so that it does not chatter).

State layout (``estimator_state``): shape ``(3, N_STATE)`` float64, one row per axis; the
columns are the module constants ``THETA`` (3 columns, normalised ``[K l, B v, c]``),
``P`` (9 columns, row-major 3x3, normalised), ``X0`` (m), ``N_UPD``, ``X_LO``, ``X_HI`` (m),
``RESID`` (N), ``RESID_AVG``, ``GATE``, ``FROZEN``, ``FROZEN_RUN``, ``RESID_MS`` (N^2), ``F_LO``,
``F_HI`` (N), ``C0`` (N), ``PC`` (4 columns: ``c0``'s covariance with ``theta`` and its variance,
normalised; used only while ``offset_walk > 0``), ``PRIOR_K`` and ``PRIOR_BAND`` (N/m, set by
:func:`estimator_reset_prior`, ``PRIOR_BAND = 0`` otherwise).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit

from teleadapt._checks import checked_float

__all__ = [
    "WRLSParams",
    "wrls",
    "estimator_state",
    "estimator_reset",
    "estimator_reset_prior",
    "estimator_step",
    "estimator_hold",
    "estimator_predict",
    "estimator_predict_contact",
    "estimator_outputs",
    "estimator_theta",
    "estimator_k_rel_std",
    "estimator_drift",
    "N_STATE",
    "N_OUT",
    "OUT_K",
    "OUT_B",
    "OUT_XE",
    "OUT_TRACE",
    "OUT_GATE",
]

# --- state columns -----------------------------------------------------------------------
THETA = 0  # 3 columns: normalised parameters [K l, B v, c]
P = 3  # 9 columns: covariance, row-major 3x3, normalised coordinates
X0 = 12  # regressor origin, m
N_UPD = 13  # updates since reset
X_LO = 14  # smallest position seen by an update since reset, m
X_HI = 15  # largest position seen by an update since reset, m
RESID = 16  # last a-priori residual f - phi^T theta, N
RESID_AVG = 17  # exponentially averaged normalised residual
GATE = 18  # 1.0 when the estimate may be used
FROZEN = 19  # 1.0 when the last step was frozen (guard a)
FROZEN_RUN = 20  # consecutive frozen steps (for the automatic reset at contact onset)
RESID_MS = 21  # exponentially averaged squared residual, N^2
F_LO = 22  # smallest force seen by an update since reset, N
F_HI = 23  # largest force seen by an update since reset, N
C0 = 24  # the offset at the reset, smoothed by every later update (guard d's fixed point), N
PC = 25  # 4 columns: covariance of C0 with [K l, B v, c] and its variance, normalised
PRIOR_K = 29  # the earlier contact's K^ a reset started from (estimator_reset_prior), N/m
PRIOR_BAND = 30  # how far K^ may move from it before the prior counts as refuted, N/m (0: no prior)
THETA_R = 31  # the offset's drift rate r (guard f), N/s
PR = 32  # 4 columns: covariance of r with [K l, B v, c] and its variance, normalised
PC_R = 36  # covariance of C0 with r
TAU = 37  # time since the reset (the drift's regressor), s
DRIFT_P0 = 38  # the drift rate's prior variance, normalised (0: p0); set by the caller, kept by a reset
N_STATE = 39

#: once the gate has opened on a prior, K^ may move this share of it before the prior counts
#: as refuted (issue 12's tolerance on K^)
PRIOR_OPEN_BAND = 0.1

# --- output columns of estimator_outputs ---------------------------------------------------
OUT_K = 0  # K^ clipped >= 0, N/m
OUT_B = 1  # B^ clipped >= 0, N s/m
OUT_XE = 2  # rest position x0 - c / K^, m
OUT_TRACE = 3  # trace(P), normalised coordinates
OUT_GATE = 4  # 1.0 when the gate is open
N_OUT = 5




class WRLSParams(NamedTuple):
    """Packed parameters of the per-axis WRLS estimator (eq. 42-48), SI units.

    Attributes
    ----------
    forgetting : float
        Forgetting factor ``lambda`` of eq. 45-48 (paper: 0.90).
    p0 : float
        Initial covariance ``P(0) = p0 I`` in normalised coordinates (paper: 10000).
    k_prior, b_prior : float
        Prior ``K`` (N/m) and ``B`` (N s/m) that a reset starts from (paper: 0).
    position_scale : float
        Regressor scale ``l`` of the penetration, m.
    velocity_scale : float
        Regressor scale ``v`` of the velocity, m/s.
    force_threshold : float
        Freeze (guard a) while ``|f|`` is below it, N; 0 disables.
    p_max : float
        Bound on ``trace(P)`` (guard b), normalised coordinates; ``inf`` disables.
    gate_min_updates : float
        Updates needed since reset before the gate may open.
    gate_min_range : float
        Penetration range needed since reset before the gate may open, m.
    gate_k_min : float
        Smallest ``K^`` the gate accepts, N/m.
    gate_max_residual : float
        Averaged normalised residual below which the gate may open.
    gate_close_residual : float
        Averaged normalised residual above which an open gate closes.
    gate_max_k_std : float
        Largest relative standard error of ``K^`` with which the gate may open.
    residual_window : float
        Length (samples) of the exponential residual averages.
    residual_force_floor : float
        Smallest force the residual is normalised by, N.
    auto_reset_after : float
        Consecutive frozen samples after which the next update resets the estimator.
    gate_min_force_range, gate_relaxed_k_std, gate_relax_updates, gate_relax_ramp_updates : float
        Force-range excitation criterion and the relaxed standard-error limit with its ramp
        (``wrls``).
    offset_walk : float
        Random-walk variance added to ``P_cc`` per update, normalised (guard d).
    update_inside : float
        1.0: the reference block updates only in contact, inside the surface (guard e).
    retouch_prior : float
        1.0: the reference block starts a contact near the last trusted surface from that
        estimate (:func:`estimator_reset_prior`).
    """

    forgetting: float
    p0: float
    k_prior: float
    b_prior: float
    position_scale: float
    velocity_scale: float
    force_threshold: float
    p_max: float
    gate_min_updates: float
    gate_min_range: float
    gate_k_min: float
    gate_max_residual: float
    gate_close_residual: float
    gate_max_k_std: float
    residual_window: float
    residual_force_floor: float
    auto_reset_after: float
    gate_min_force_range: float = 0.0  # N, 0: the penetration range alone (issue 12)
    gate_relaxed_k_std: float = 0.0  # relative K^ standard error accepted after gate_relax_updates (0: off)
    gate_relax_updates: float = 0.0  # updates since the reset after which gate_relaxed_k_std applies
    offset_walk: float = 0.0  # q added to P_cc at every update: the offset c as a random walk (0: off)
    update_inside: float = 0.0  # 1.0: the caller updates only in contact, inside the surface (reference.py)
    retouch_prior: float = 0.0  # 1.0: the caller starts a re-touch from the last trusted estimate (reference.py)
    gate_relax_ramp_updates: float = 0.0  # updates over which the limit rises to gate_relaxed_k_std (0: a step)
    drift_dt: float = 0.0  # guard f: the sample period, s, with which the time since the reset is the drift's regressor (0: off)
    drift_std: float = 0.0  # guard f: the drift rate's prior standard deviation, N/s (the caller scales it, DRIFT_P0)


def wrls(*, forgetting: float = 0.90, p0: float = 1.0e4, k_prior: float = 0.0,
         b_prior: float = 0.0, position_scale: float = 0.01, velocity_scale: float = 0.1,
         force_threshold: float = 0.2, p_max: float = 10.0,
         gate_min_updates: float = 50, gate_min_range: float = 3.0e-4,
         gate_k_min: float = 10.0, gate_max_residual: float = 0.02,
         gate_close_residual: float = 0.1, gate_max_k_std: float = 0.01,
         residual_window: float = 20.0, residual_force_floor: float = 1.0,
         auto_reset_after: float = 100.0, gate_min_force_range: float = 0.0,
         gate_relaxed_k_std: float = 0.0, gate_relax_updates: float = 0.0,
         offset_walk: float = 0.0, update_inside: bool = False,
         retouch_prior: bool = False, gate_relax_ramp_updates: float = 0.0,
         drift_dt: float = 0.0, drift_std: float = 0.0) -> WRLSParams:
    """Parameters of the WRLS estimator of eq. 42-48 with its guards and gate.

    Defaults: the paper's ``P(0) = 10000 I``, ``theta(0) = 0``, ``lambda = 0.90`` (sec. 5);
    the regressor scales, guards and gate are this library's (module docstring).

    Parameters
    ----------
    forgetting : float
        ``lambda`` in ``(0, 1]``.
    p0 : float
        ``P(0) = p0 I``, in ``(0, 1e12]`` (normalised coordinates).
    k_prior : float
        Prior stiffness after a reset, N/m, ``>= 0``.
    b_prior : float
        Prior damping after a reset, N s/m, ``>= 0``.
    position_scale : float
        Penetration scale ``l`` of the regressor, m, in ``(0, 10]``.
    velocity_scale : float
        Velocity scale ``v`` of the regressor, m/s, in ``(0, 100]``.
    force_threshold : float
        Freeze threshold on ``|f|`` (guard a), N, ``>= 0`` (0: never freeze). Default
        0.2 N, four standard deviations of a 0.05 N sensor noise.
    p_max : float
        Bound on ``trace(P)`` (guard b), normalised coordinates, ``> 0``; ``inf`` disables.
    gate_min_updates : float
        Updates since reset before the gate may open, ``>= 1``.
    gate_min_range : float
        Penetration range since reset before the gate may open, m, ``>= 0``.
    gate_k_min : float
        Smallest accepted ``K^``, N/m, ``>= 0``.
    gate_max_residual : float
        Averaged normalised residual to open the gate, ``> 0``.
    gate_close_residual : float
        Averaged normalised residual that closes an open gate, ``>= gate_max_residual``.
    gate_max_k_std : float
        Largest relative standard error of ``K^`` to open the gate, ``> 0``.
    residual_window : float
        Samples of the exponential residual averages, ``>= 1``.
    residual_force_floor : float
        Smallest force the residual is normalised by, N, ``> 0``.
    auto_reset_after : float
        Consecutive frozen samples after which the next update resets (guard c), ``>= 1``
        or ``inf``.
    gate_min_force_range : float
        Force range since reset (above the noise) that satisfies the excitation criterion
        instead of ``gate_min_range``, N, ``>= 0`` (0: off).
    gate_relaxed_k_std, gate_relax_updates : float
        The relative standard error of ``K^`` accepted once ``gate_relax_updates`` updates
        ran without the gate opening (0: off).
    gate_relax_ramp_updates : float
        Updates over which the accepted relative standard error rises from ``gate_max_k_std``
        to ``gate_relaxed_k_std`` once ``gate_relax_updates`` ran, ``>= 0`` (0: a step).
    offset_walk : float
        ``q >= 0`` added to ``P_cc`` at every update (guard d): the offset ``c`` is a random
        walk, so that a slowly drifting force reading moves ``c`` and not ``K^``. 0: off.
    update_inside : bool
        Tells the caller (the reference block) to update only while the axis is in
        contact and the follower is at or inside the contact surface (guard e).
    drift_dt : float
        The sample period, s, ``>= 0`` (guard f): the offset's drift rate ``r`` is a fourth
        parameter with the time since the reset as its regressor. 0: off.
    drift_std : float
        The drift rate's prior standard deviation, N/s, ``>= 0``: the caller turns it into the
        prior variance ``DRIFT_P0`` of the state (normalised by its noise estimate); 0 there: ``p0``.

    Returns
    -------
    WRLSParams

    Raises
    ------
    ValueError
        Naming the argument, the bad value and the allowed range.
    """
    forgetting = checked_float("forgetting", forgetting, 0.0, 1.0, lo_open=True)
    p0 = checked_float("p0", p0, 0.0, 1e12, lo_open=True)
    k_prior = checked_float("k_prior", k_prior, 0.0, 1e9, unit="N/m")
    b_prior = checked_float("b_prior", b_prior, 0.0, 1e9, unit="N s/m")
    position_scale = checked_float("position_scale", position_scale, 0.0, 10.0, lo_open=True,
                                   unit="m")
    velocity_scale = checked_float("velocity_scale", velocity_scale, 0.0, 100.0, lo_open=True,
                                   unit="m/s")
    force_threshold = checked_float("force_threshold", force_threshold, 0.0, 1e6, unit="N")
    p_max = checked_float("p_max", p_max, 0.0, np.inf, lo_open=True, allow_inf=True)
    gate_min_updates = checked_float("gate_min_updates", gate_min_updates, 1.0, 1e12)
    gate_min_range = checked_float("gate_min_range", gate_min_range, 0.0, 10.0, unit="m")
    gate_k_min = checked_float("gate_k_min", gate_k_min, 0.0, 1e9, unit="N/m")
    gate_max_residual = checked_float("gate_max_residual", gate_max_residual, 0.0, 1e3,
                                      lo_open=True)
    gate_close_residual = checked_float("gate_close_residual", gate_close_residual,
                                        gate_max_residual, 1e3)
    gate_max_k_std = checked_float("gate_max_k_std", gate_max_k_std, 0.0, 1e3, lo_open=True)
    residual_window = checked_float("residual_window", residual_window, 1.0, 1e9)
    residual_force_floor = checked_float("residual_force_floor", residual_force_floor, 0.0,
                                         1e6, lo_open=True, unit="N")
    auto_reset_after = checked_float("auto_reset_after", auto_reset_after, 1.0, np.inf,
                                     allow_inf=True)
    return WRLSParams(forgetting=forgetting, p0=p0, k_prior=k_prior, b_prior=b_prior,
                      position_scale=position_scale, velocity_scale=velocity_scale,
                      force_threshold=force_threshold, p_max=p_max,
                      gate_min_updates=gate_min_updates, gate_min_range=gate_min_range,
                      gate_k_min=gate_k_min, gate_max_residual=gate_max_residual,
                      gate_close_residual=gate_close_residual, gate_max_k_std=gate_max_k_std,
                      residual_window=residual_window,
                      residual_force_floor=residual_force_floor,
                      auto_reset_after=auto_reset_after,
                      gate_min_force_range=checked_float("gate_min_force_range", gate_min_force_range, 0.0, 1e6,
                                                         unit="N"),
                      gate_relaxed_k_std=checked_float("gate_relaxed_k_std", gate_relaxed_k_std, 0.0, 1e3),
                      gate_relax_updates=checked_float("gate_relax_updates", gate_relax_updates, 0.0, 1e12),
                      offset_walk=checked_float("offset_walk", offset_walk, 0.0, 1e6),
                      update_inside=1.0 if update_inside else 0.0,
                      retouch_prior=1.0 if retouch_prior else 0.0,
                      gate_relax_ramp_updates=checked_float("gate_relax_ramp_updates", gate_relax_ramp_updates,
                                                            0.0, 1e12),
                      drift_dt=checked_float("drift_dt", drift_dt, 0.0, 1.0, unit="s"),
                      drift_std=checked_float("drift_std", drift_std, 0.0, 1e6, unit="N/s"))


def estimator_state(p: WRLSParams, x0=None) -> np.ndarray:
    """Preallocated estimator state for the three axes, each at its reset values.

    Parameters
    ----------
    p : WRLSParams
    x0 : None, float or (3,) array_like
        Regressor origin of each axis, m. ``None`` (default): taken from the first update
        (an automatic reset is pending, unless ``auto_reset_after`` is ``inf``; then 0).

    Returns
    -------
    (3, N_STATE) float64 ndarray
        Column layout in the module docstring.
    """
    s = np.zeros((3, N_STATE))
    pending = x0 is None
    x0 = np.broadcast_to(np.asarray(0.0 if pending else x0, dtype=np.float64), (3,))
    for ax in range(3):
        estimator_reset(p, s, ax, float(x0[ax]))
        if pending and np.isfinite(p.auto_reset_after):
            s[ax, FROZEN_RUN] = p.auto_reset_after
    return s


@njit(cache=True)
def estimator_reset(p, state, axis, x0):
    """Contact onset (guard c): regressor origin ``x0``, ``P = P(0)``, theta = prior.

    Parameters
    ----------
    p : WRLSParams
    state : (3, N_STATE) float64 ndarray
        Updated in place.
    axis : int
        0, 1 or 2.
    x0 : float
        Position at contact onset, m; the prior puts the rest position there.
    """
    row = state[axis]
    row[THETA + 0] = p.k_prior * p.position_scale
    row[THETA + 1] = p.b_prior * p.velocity_scale
    row[THETA + 2] = 0.0
    for i in range(9):
        row[P + i] = 0.0
    row[P + 0] = p.p0
    row[P + 4] = p.p0
    row[P + 8] = p.p0
    row[X0] = x0
    row[N_UPD] = 0.0
    row[X_LO] = x0
    row[X_HI] = x0
    row[RESID] = 0.0
    row[RESID_AVG] = 1.0  # pessimistic until data say otherwise
    row[GATE] = 0.0
    row[FROZEN] = 1.0
    row[FROZEN_RUN] = 0.0
    row[RESID_MS] = 0.0
    row[F_LO] = 1e300  # finite "none yet": the state stays finite (the first update sets both)
    row[F_HI] = -1e300
    row[C0] = 0.0  # c at the reset: c0 = c, fully correlated with it
    row[PC + 0] = 0.0
    row[PC + 1] = 0.0
    row[PC + 2] = p.p0
    row[PC + 3] = p.p0
    row[PRIOR_K] = 0.0
    row[PRIOR_BAND] = 0.0
    row[THETA_R] = 0.0  # guard f: no drift known, uninformed
    row[PR + 0] = 0.0
    row[PR + 1] = 0.0
    row[PR + 2] = 0.0
    if p.drift_dt > 0.0:
        row[PR + 3] = row[DRIFT_P0] if row[DRIFT_P0] > 0.0 else p.p0
    else:
        row[PR + 3] = 0.0
    row[PC_R] = 0.0
    row[TAU] = 0.0


@njit(cache=True)
def estimator_reset_prior(p, state, axis, x0, k, b, xe, pkk, pkb, pbb, resid_ms):
    """Contact onset from an earlier contact's estimate (guard c with a prior; eq. 46-48 then run
    from it): :func:`estimator_reset`, then
    ``theta = [k l, b v, k (x0 - xe)]`` with the ``[K, B]`` block of ``P`` from that contact
    (``pkk, pkb, pbb``, normalised) and its averaged squared residual; the offset stays
    uninformed (``P_cc = p0``: the sensor's offset and the surface's position are learnt
    afresh). Raised where needed so that ``K^``'s relative standard error is at least
    ``gate_max_k_std``: a prior no more certain than the gate asks. That bounds its standard
    error, not its weight against new samples (a prior from a deep contact keeps a large one): a
    push on a different object refutes it rather than outweighing it (51-313 ms under a 2 N
    push, tests/blocks/test_estimator.py). Sets ``PRIOR_K`` and ``PRIOR_BAND`` (the gate's criteria
    and the prior's refutation, module docstring).

    Parameters
    ----------
    p : WRLSParams
    state : (3, N_STATE) float64 ndarray
        Updated in place.
    axis : int
        0, 1 or 2.
    x0 : float
        Position at contact onset, m.
    k, b, xe : float
        The earlier estimate: stiffness N/m, damping N s/m, rest position m.
    pkk, pkb, pbb : float
        Its covariance block of ``[K l, B v]``, normalised coordinates.
    resid_ms : float
        Its averaged squared residual, N^2.
    """
    estimator_reset(p, state, axis, x0)
    row = state[axis]
    l = p.position_scale
    row[THETA + 0] = k * l
    row[THETA + 1] = b * p.velocity_scale
    c = k * (x0 - xe)
    row[THETA + 2] = c
    row[C0] = c
    scale = 1.0
    if resid_ms > 0.0 and pkk > 0.0:
        floor = (p.gate_max_k_std * k * l) ** 2 / resid_ms  # P_KK at the strict gate's limit
        if pkk < floor:
            scale = floor / pkk
    row[P + 0] = pkk * scale
    row[P + 1] = pkb * scale
    row[P + 3] = pkb * scale
    row[P + 4] = pbb * scale
    row[RESID_MS] = resid_ms
    row[PRIOR_K] = k
    row[PRIOR_BAND] = 0.0
    if k > 0.0:
        rel = estimator_k_rel_std(p, state, axis)
        if rel < p.gate_max_k_std:
            rel = p.gate_max_k_std
        row[PRIOR_BAND] = 3.0 * rel * k


@njit(cache=True)
def estimator_step(p, state, axis, x, xdot, f):
    """One WRLS update (eq. 46-48) on ``axis`` with the guards and the gate.

    Parameters
    ----------
    p : WRLSParams
    state : (3, N_STATE) float64 ndarray
        Updated in place.
    axis : int
        0, 1 or 2.
    x : float
        Measured position on the axis, m (base frame).
    xdot : float
        Measured velocity on the axis, m/s.
    f : float
        Measured environment force on the axis, N (robot-exerted ``F_e`` of eq. 4).

    Returns
    -------
    float
        1.0 when the gate is open after this step, else 0.0.
    """
    row = state[axis]
    lam = p.forgetting
    if not (abs(f) >= p.force_threshold and np.isfinite(f) and np.isfinite(x)
            and np.isfinite(xdot)):
        # guard (a): unexcited (or an invalid sample): hold everything
        row[FROZEN] = 1.0
        row[FROZEN_RUN] += 1.0
        row[TAU] += p.drift_dt
        return row[GATE]
    if row[FROZEN_RUN] >= p.auto_reset_after:  # guard (c), automatic: contact onset
        estimator_reset(p, state, axis, x)
    row[FROZEN] = 0.0
    row[FROZEN_RUN] = 0.0
    # normalised regressor, eq. 34 with the constant column
    f0 = (x - row[X0]) / p.position_scale
    f1 = xdot / p.velocity_scale
    f2 = 1.0
    p00 = row[P + 0]
    p01 = row[P + 1]
    p02 = row[P + 2]
    p11 = row[P + 4]
    p12 = row[P + 5]
    p22 = row[P + 8]
    # guard (f): the drift rate r, regressor the time since the reset (off: drift_dt = 0 keeps
    # tau, r and its covariances at zero, and every term below that holds them adds nothing)
    row[TAU] += p.drift_dt
    f3 = row[TAU]
    p03 = row[PR + 0]
    p13 = row[PR + 1]
    p23 = row[PR + 2]
    p33 = row[PR + 3]
    # P phi (P symmetric)
    g0 = p00 * f0 + p01 * f1 + p02 * f2 + p03 * f3
    g1 = p01 * f0 + p11 * f1 + p12 * f2 + p13 * f3
    g2 = p02 * f0 + p12 * f1 + p22 * f2 + p23 * f3
    gr = p03 * f0 + p13 * f1 + p23 * f2 + p33 * f3
    den = lam + f0 * g0 + f1 * g1 + f2 * g2 + f3 * gr
    l0 = g0 / den  # eq. 47
    l1 = g1 / den
    l2 = g2 / den
    e = f - (f0 * row[THETA + 0] + f1 * row[THETA + 1] + f2 * row[THETA + 2])  # eq. 35
    e -= f3 * row[THETA_R]
    lr = gr / den
    row[THETA_R] += lr * e
    row[THETA + 0] += l0 * e  # eq. 46
    row[THETA + 1] += l1 * e
    row[THETA + 2] += l2 * e
    if p.offset_walk > 0.0:
        # guard (d)'s fixed point: c0, the offset at the reset, has no regressor of its own
        # (it is not in phi^T theta) and does not walk; it learns through its covariance
        # with theta, so that later changes of c that the walk explains stay out of it
        g3 = row[PC + 0] * f0 + row[PC + 1] * f1 + row[PC + 2] * f2 + row[PC_R] * f3
        l3 = g3 / den
        row[C0] += l3 * e
    # eq. 48: P - L phi^T P = P - L (P phi)^T, symmetrised
    q00 = p00 - l0 * g0
    q11 = p11 - l1 * g1
    q22 = p22 - l2 * g2
    q01 = p01 - 0.5 * (l0 * g1 + l1 * g0)
    q02 = p02 - 0.5 * (l0 * g2 + l2 * g0)
    q12 = p12 - 0.5 * (l1 * g2 + l2 * g1)
    tr = q00 + q11 + q22
    scale = 1.0 / lam
    if tr * scale > p.p_max:  # guard (b): limit the inflation
        scale = p.p_max / tr
        if scale < 1.0:
            scale = 1.0
    row[P + 0] = q00 * scale
    row[P + 1] = q01 * scale
    row[P + 2] = q02 * scale
    row[P + 3] = q01 * scale
    row[P + 4] = q11 * scale
    row[P + 5] = q12 * scale
    row[P + 6] = q02 * scale
    row[P + 7] = q12 * scale
    row[P + 8] = q22 * scale + p.offset_walk  # guard (d)
    if p.offset_walk > 0.0:
        row[PC + 0] = (row[PC + 0] - l3 * g0) * scale
        row[PC + 1] = (row[PC + 1] - l3 * g1) * scale
        row[PC + 2] = (row[PC + 2] - l3 * g2) * scale
        row[PC + 3] = (row[PC + 3] - l3 * g3) * scale
        row[PC_R] = (row[PC_R] - l3 * gr) * scale
    row[PR + 0] = (p03 - 0.5 * (l0 * gr + lr * g0)) * scale
    row[PR + 1] = (p13 - 0.5 * (l1 * gr + lr * g1)) * scale
    row[PR + 2] = (p23 - 0.5 * (l2 * gr + lr * g2)) * scale
    row[PR + 3] = (p33 - lr * gr) * scale
    # gate bookkeeping
    row[N_UPD] += 1.0
    if x < row[X_LO]:
        row[X_LO] = x
    if x > row[X_HI]:
        row[X_HI] = x
    if f < row[F_LO]:
        row[F_LO] = f
    if f > row[F_HI]:
        row[F_HI] = f
    row[RESID] = e
    fa = abs(f)
    if fa < p.residual_force_floor:
        fa = p.residual_force_floor
    r = abs(e) / fa
    row[RESID_AVG] += (r - row[RESID_AVG]) / p.residual_window
    row[RESID_MS] += (e * e - row[RESID_MS]) / p.residual_window
    k_hat = row[THETA + 0] / p.position_scale
    prior = row[PRIOR_BAND] > 0.0
    if prior and abs(k_hat - row[PRIOR_K]) > row[PRIOR_BAND]:
        # the samples refute the earlier contact's estimate: learn this object afresh (an
        # open gate closes: the caller goes back to learning)
        estimator_reset(p, state, axis, row[X0])
        return row[GATE]
    # standard error of K^ (N/m): sigma_e sqrt(P_KK) / l
    k_std = np.sqrt(row[RESID_MS] * row[P + 0]) / p.position_scale
    if row[GATE] > 0.5:
        if row[RESID_AVG] > p.gate_close_residual or k_hat < p.gate_k_min:
            row[GATE] = 0.0
    else:
        # the accepted relative standard error: gate_max_k_std, then (gate_relax_updates on, or
        # a prior) rising to gate_relaxed_k_std over gate_relax_ramp_updates
        k_lim = p.gate_max_k_std
        if p.gate_relaxed_k_std > p.gate_max_k_std:
            if prior:
                k_lim = p.gate_relaxed_k_std
            elif row[N_UPD] >= p.gate_relax_updates:
                ramp = (row[N_UPD] - p.gate_relax_updates) / p.gate_relax_ramp_updates \
                    if p.gate_relax_ramp_updates > 0.0 else 1.0
                if ramp >= 1.0:
                    k_lim = p.gate_relaxed_k_std
                else:
                    k_lim = p.gate_max_k_std + ramp * (p.gate_relaxed_k_std - p.gate_max_k_std)
        if (row[N_UPD] >= p.gate_min_updates
                and (prior
                     or row[X_HI] - row[X_LO] >= p.gate_min_range
                     or (p.gate_min_force_range > 0.0
                         and row[F_HI] - row[F_LO] >= p.gate_min_force_range + 6.0 * np.sqrt(row[RESID_MS])))
                and row[RESID_AVG] <= p.gate_max_residual
                and k_hat >= p.gate_k_min
                and k_std <= k_lim * k_hat):
            row[GATE] = 1.0
            if prior and row[PRIOR_BAND] < PRIOR_OPEN_BAND * row[PRIOR_K]:
                # trusted: from here K^ may move as far as the envelope's tolerance from the prior
                row[PRIOR_BAND] = PRIOR_OPEN_BAND * row[PRIOR_K]
    return row[GATE]


@njit(cache=True)
def estimator_predict(p, state, axis, x, xdot):
    """The force the current estimate predicts at ``(x, xdot)``, ``phi^T theta`` (N), in the
    arithmetic of :func:`estimator_step`'s a-priori residual (eq. 35)."""
    row = state[axis]
    return ((x - row[X0]) / p.position_scale * row[THETA + 0] + xdot / p.velocity_scale * row[THETA + 1]
            + 1.0 * row[THETA + 2] + row[TAU] * row[THETA_R])


@njit(cache=True)
def estimator_predict_contact(p, state, axis, x, xdot):
    """The contact force the estimate predicts at ``(x, xdot)`` (N): :func:`estimator_predict`
    with the offset at the reset, ``c0``, for ``c`` while ``offset_walk > 0`` (guard d): the walk
    since the reset is the sensor's drift, which a follower off the surface still reads."""
    row = state[axis]
    c = row[C0] if p.offset_walk > 0.0 else row[THETA + 2]
    return (x - row[X0]) / p.position_scale * row[THETA + 0] + xdot / p.velocity_scale * row[THETA + 1] + c


@njit(cache=True)
def estimator_drift(p, state, axis):
    """The offset the estimate walked since the reset, ``c - c0`` (N; 0 while ``offset_walk = 0``):
    under guard d the sensor's drift since the contact began, which the reading still holds."""
    if p.offset_walk > 0.0:
        row = state[axis]
        return row[THETA + 2] + row[TAU] * row[THETA_R] - row[C0]
    return 0.0


@njit(cache=True)
def estimator_k_rel_std(p, state, axis):
    """The standard error of ``K^`` relative to ``K^`` (the gate's covariance criterion,
    ``sigma_e sqrt(P_KK) / (l K^)``); ``inf`` while ``K^ <= 0``."""
    row = state[axis]
    k = row[THETA + 0]
    if not k > 0.0:
        return np.inf
    return np.sqrt(row[RESID_MS] * row[P + 0]) / k


@njit(cache=True)
def estimator_hold(state, axis, walk=0.0, dt=0.0):
    """A sample that is not used (guard e): theta held, counted as frozen.

    Parameters
    ----------
    state : (3, N_STATE) float64 ndarray
        Updated in place.
    axis : int
        0, 1 or 2.
    walk : float
        Added to ``P_cc``: the offset's random walk (guard d) goes on in time while no sample
        is used (the reference passes ``offset_walk`` in admittance, 0 otherwise). Without it a
        6 s hold under 0.043 N/s of drift left the offset 0.26 N behind, and the first samples
        after it took K^ from 933 to 545 N/m on 978 N/m.
    dt : float
        The time the hold lasts, s (the caller passes ``drift_dt``): with guard f the drift's
        regressor, the time since the reset, goes on through samples that are not used.
    """
    state[axis, FROZEN] = 1.0
    state[axis, FROZEN_RUN] += 1.0
    state[axis, TAU] += dt  # guard f: the drift goes on in time
    if walk > 0.0:
        state[axis, P + 8] += walk


@njit(cache=True)
def estimator_outputs(p, state, axis, out):
    """The estimate of ``axis`` as the rest of the loop uses it.

    Parameters
    ----------
    p : WRLSParams
    state : (3, N_STATE) float64 ndarray
    axis : int
        0, 1 or 2.
    out : (N_OUT,) float64 ndarray
        Receives ``[K^ >= 0 (N/m), B^ >= 0 (N s/m), x_e (m), trace(P), gate (1.0 open / 0.0 closed)]``. ``x_e = x0 - c / K^`` with the unclipped ``K^``
        (``c0`` instead of ``c`` while ``offset_walk > 0``, guard d); it is ``x0`` while
        ``K^ <= 1e-9 N/m`` (not identified).
    """
    row = state[axis]
    k = row[THETA + 0] / p.position_scale
    b = row[THETA + 1] / p.velocity_scale
    c = row[THETA + 2]
    out[OUT_K] = k if k > 0.0 else 0.0
    out[OUT_B] = b if b > 0.0 else 0.0
    if p.offset_walk > 0.0:
        c = row[C0]  # the rest position at the reset: the walk since then is the sensor's drift
    out[OUT_XE] = row[X0] - c / k if k > 1e-9 else row[X0]
    out[OUT_TRACE] = row[P + 0] + row[P + 4] + row[P + 8]
    out[OUT_GATE] = row[GATE]


@njit(cache=True)
def estimator_theta(p, state, axis, out3):
    """The unclipped estimate in physical units, ``f = K (x - x0) + B x' + c``.

    Parameters
    ----------
    p : WRLSParams
    state : (3, N_STATE) float64 ndarray
    axis : int
        0, 1 or 2.
    out3 : (3,) float64 ndarray
        Receives ``[K (N/m), B (N s/m), c (N)]``.
    """
    row = state[axis]
    out3[0] = row[THETA + 0] / p.position_scale
    out3[1] = row[THETA + 1] / p.velocity_scale
    out3[2] = row[THETA + 2]
