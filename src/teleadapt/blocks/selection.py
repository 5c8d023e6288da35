"""The selection matrix (sec. 4.2, fig. 5 b) with contact hysteresis, per object axis.

Each object acts along one Cartesian axis. That axis is *free* (the follower tracks the
mapped leader) or *constrained* (it tracks the admittance trajectory). The paper switches
on the interaction; a program needs a rule that does not chatter and does not jump:

* ``FREE -> LEARN`` when the measured force along the object's inward normal exceeds
  ``enter_force`` and the operator is going there: the mapped leader is not more than
  ``exit_margin`` behind the follower along the normal (a follower that presses only by its
  own error while the operator pulls away is not a new contact). The estimator is reset at the contact point (regressor origin) and
  starts learning. No estimate is handed on yet: the
  follower's penetration integrates the force error ``learn_rate (max(F_h, enter_force) -
  F_e)`` (the mapped leader is deeper than the follower, so following it would overshoot;
  holding still would never excite the estimator).
* ``LEARN -> ADMIT`` when the estimator's confidence gate opens. The admittance model of
  eq. 26 starts at the current penetration and the Butterworth filter at the current
  reference position and velocity (bumpless).
* ``LEARN/ADMIT -> FREE`` when the operator no longer pushes (force along the normal below
  ``leave_force``), the mapped leader has left the object (its penetration below zero) and
  the follower no longer presses on it (measured force below ``enter_force``): then the
  mapped leader is where the follower is, and the switch does not jump. A follower that
  keeps pressing although commanded to the surface (a model error the controller does not
  compensate) is released once the mapped leader is ``exit_margin`` outside the object.
  Without the force condition such a follower would leave and re-enter the contact every
  tick, each time deeper (measured on the perturbed case without compensators).
* Whenever an axis becomes free (and at the start, the robots being apart) the reference
  does not jump to the mapped leader: the offset decays along a minimum-jerk profile whose
  peak speed is ``transfer_speed`` (at least 0.2 s).

The state is one float per object: 0 free, 1 learning, 2 admittance.

Robust contact handling (issue 12; on when ``debounce > 1``, ``noise_k > 0``,
``press_entry`` or ``release_pull``; :func:`teleadapt.blocks.reference.reference_kernel`
runs it, this module's :func:`selection_update` is the rule above):

* the force that decides is the measured force averaged over ``noise_window`` samples
  (exponential), against ``max(enter_force, noise_k sigma)`` where ``sigma`` is the
  averaged force's noise, estimated online while the axis is free (``sigma_raw /
  sqrt(2 noise_window - 1)``);
* entry and exit each need ``debounce`` consecutive ticks;
* ``press_entry``: a contact is registered whenever the follower presses, wherever the
  mapped leader is;
* ``release_pull``: when the operator no longer pushes and the mapped leader is outside the
  object, the learning phase aims at zero force (not ``enter_force``) and the reference
  backs off the object at a rate ``safety_rate (F / max(K^, safety_k_floor))``, at least 10 mm/s
  (``blocks.reference._RELEASE_SPEED_MIN``: on a stiff K^ the rate alone is a crawl; 20 mm/s
  while learning, ``_RELEASE_SPEED_MIN_LEARN``), until the
  averaged force is below half the entry threshold; then the axis is free (a bumpless
  transfer to the mapped leader). The ``exit_margin`` release is not used (the follower
  is let go by force, not by the leader's distance), except that a released axis whose
  reference has backed off ``exit_margin`` behind the contact surface is let go and its
  sensor axis re-tared (what is left is drift, not contact: the force did not fall as the
  follower withdrew).

Force safety layer (``max_force`` finite): on every object axis, in every state, the
reference backs off the object while the averaged measured force exceeds ``max_force``,
at ``safety_rate (F - max_force) / max(K^, safety_k_floor)`` (at most ``safety_speed``),
and comes back at the same law below it (never deeper than the mode's own reference).
It acts after the limiter, in free space too: no estimate or compensator failure holds
more than ``max_force`` in steady state. With ``push_factor > 0`` the limit is also at most
``push_factor max(F_h, 0) + push_offset`` (the operator's present push along the normal).
The reference layer cannot bound the force of a follower that does not track its reference
(a heavy tool without the follower's compensator); a second layer acts at the follower's
torque (``force_gain``, ``force_rate``, ``force_damping``,
:func:`teleadapt.blocks.reference.force_limit_torque`): over 0.90 of that limit, eq. 30 no
longer cancels the measured force's excess but pushes back on it, with a damper on the speed
into the object and an integral that holds a steady push at the limit. With that second layer
on, the two hold one level: above 0.90 of the limit the reference goes no deeper (the safety
back-off takes up the mode's reference speed into the object), and below it the back-offs
return toward 0.90 of the limit, not to the limit (the reference pushing in while the torque
layer pushed out held a sagging 9.4 kg tool's force over its bound for 0.1 s after the impact).

``approach_speed_max`` (finite): on an object axis that is free, the reference moves into
the object no faster than this (the follower then lags the mapped leader): the impact
force of a first touch is ``v sqrt(K m)``; 0.1 m/s on 50 000 N/m gave 84 N. With
``approach_zone > 0`` only within that distance of the axis's last contact surface (free
space elsewhere is tracked at full speed; the first touch is not limited), and wherever the
follower runs more than ``lead_margin`` ahead of its reference toward the object (a heavy tool
without the follower's compensator sags 9-14 mm ahead: it strikes a surface that the
reference, and so the operator's intent, is still that far from, at the operator's speed:
181 mm/s into 50 000 N/m held 12 N over 100 ms). Landing on a
known surface (``landing_force > 0``, a trusted ``K^``; under the robust rule, before one is
trusted, the estimate at its upper bound ``K^ (1 + 2 rel)`` once its relative standard error
``rel`` is under 0.5, on the last onset point): the limit falls to
``sqrt(v_t^2 + 2 landing_decel gap)`` with ``v_t = landing_force / (K^ landing_time)``, ``gap``
the reference's distance to the surface and ``landing_time`` the follower servo's stopping
distance per unit speed, so that the overshoot of a touch, ``K^ v landing_time``, stays near
``landing_force`` (20 mm/s into 20 000 N/m otherwise overshoots by 0.26 mm, 5 N).

While learning, an operator who does not push (``release_pull``) lets go as above, unless the
mapped leader is ahead of the follower and still advancing into the object (through the soft
leader a 1 mm/s approach pushes 0.06 N, under ``leave_force``: the follower then waited off the
surface at zero force and the estimate never got its excitation), while the follower reads
less than half the entry threshold (it does not touch; a touch that presses is let go as before,
and its first back-off is what tells a pure spring's B); once trusted: not pushing and the mapped leader outside the surface
estimate or ``exit_margin`` behind the follower. A reading that does not fall as the follower
withdraws ``exit_margin`` behind the contact point (the surface in use or the follower's position at
the onset, whichever is deeper), or does not rise as it advances ``exit_margin`` into the
object (judged on a force average 10 times slower than ``noise_window``), is not a contact:
the axis is let go and, when the averaged reading is at most 2 N, its sensor axis is re-tared
by it. A contact also ends when the follower and the mapped leader are both ``exit_margin``
outside the onset position and the reading is below half the entry threshold, whatever the
operator's force, and a learning contact ends when its release back-off holds the follower outside
the onset position with the mapped leader outside it too and the reading below half the entry
threshold, whatever the operator's force (its hand then pushes the leader toward the surface, not
on the object). A mapped leader ``exit_margin`` or more ahead of the follower and advancing is an
operator who pushes, whatever the hand's force: no learning release, and the probe runs. A
learning release that has backed the follower 0.4 ``exit_margin`` behind the onset position
goes on while the hand stays under twice ``leave_force`` (the leader tracks the follower, so the
back-off itself pulls the hand over the leave force: a 4 Hz swing that never reached the
object); latched, its withdrawal re-tares by the slow average, and its exit by back-off needs
the slow average under half the entry threshold too.

A trusted contact whose estimator gate closes (its residual grew or ``K^`` fell under
``gate_k_min``) goes back to learning (``EV_DISTRUST``): bumpless, from the reference before the
back-offs against the onset point, the estimator reset there; an admittance on what was left of
the estimate (``K^`` at 10 N/m) held the follower 5 mm off the object through a 2 N push. While
the operator lets go of a trusted contact (under ``leave_force``, the mapped leader outside the
surface or ``exit_margin`` behind the follower) the estimate is not updated: what the follower
reads on its way out is the release plus whatever the sensor drifted meanwhile, and a gate that
closes then does not send it back to learning. A released learning contact's withdrawal counts
from the surface the untrusted estimate puts (``F_onset / K^``, ``K^`` at its lower bound), once
its relative standard error is under 0.25. A released trusted contact also ends once the follower
is outside the trusted surface by ``max(reading, threshold) / K^`` plus 0.05 ``exit_margin``: a
spring cannot press it from there, the reading is drift. The reading is the 100-sample average, at
most the 10-sample average plus ``noise_k`` of its sigma and ``B^ |v|`` while the follower
withdraws (the slow average alone lags a release by 0.3 s). No contact begins while the follower
withdraws faster than 5 mm/s (a static object's force only falls then).

The probe (``probe_noise_k > 0``): while learning, the operator pushing and the gate shut for
``probe_after`` s, a sinusoidal penetration dither of ``max(probe_force_min, probe_noise_k
sigma)`` in force, at ``probe_hz``, at most ``probe_speed_max``, excites the estimator
(``reference._probe_goal``; a constant light touch does not move the penetration, and with the
offset a random walk nothing else tells ``K``). Before ``K^`` is known for the dither, a pushed
contact that went ``probe_after`` s without one estimator update presses at the dither's trough
(the entry threshold plus that amplitude) for the rest of its learning: a hold at the hand's
light push can stay shallower than guard (e) takes samples. A starved re-touch that holds the
re-touch prior takes the prior's surface as guard (e)'s point.

A re-touch (``estimator.retouch_prior``): a contact that begins within ``exit_margin`` of the
last trusted surface starts its estimator from that estimate (``estimator_reset_prior``), whose
gate opens on agreeing samples; the learning phase hands it on while the operator pushes (or
advances; without the force safety layer only with no release back-off left to unwind), once the averaged reading is within the entry threshold of the push (an impact's
overshoot is the learning phase's to take back) or ``gate_relax_after`` has passed (a sagging
uncompensated tool presses beyond the push for good). A distrusted estimate is not reused.
A learning contact that started from the prior is released against the prior's surface as a
trusted one is against its own.

A release back-off that is no longer wanted (the operator pushes again, or advances) comes back
at 0.1 ``safety_speed``; in contact under the force safety layer it waits while the safety
back-off comes back and then returns no faster than the safety law lets the force rise to its
limit, ``safety_rate (F_max - F) / max(K^, safety_k_floor)`` (``F_max`` 0.90 of the limit with
the torque-level layer on). The release at a trusted surface
reads the slow force average less the drift the estimate's offset walked through the contact
(``estimator_drift``), at least that average's noise floor.

``jerk_max`` (finite): the mapped leader acceleration the free reference feeds forward is
rate limited (an Omni hitting a joint stop is an acceleration step).
"""

from __future__ import annotations

from typing import NamedTuple

from numba import njit

__all__ = ["FREE", "LEARN", "ADMIT", "SelectionParams", "selection_params", "selection_update",
           "EV_NONE", "EV_ENTER", "EV_TRUST", "EV_EXIT", "EV_DISTRUST"]

FREE = 0
LEARN = 1
ADMIT = 2

EV_NONE = 0
EV_ENTER = 1
EV_TRUST = 2
EV_EXIT = 3
EV_DISTRUST = 4  # ADMIT -> LEARN: the estimator's gate closed (robust rule)


class SelectionParams(NamedTuple):
    enter_force: float  # N, measured contact force along the normal that starts a contact
    leave_force: float  # N, operator force along the normal below which a contact may end
    learn_rate: float  # m/(N s), penetration rate per newton of force error while learning
    exit_margin: float  # m, mapped leader outside the object that ends a contact regardless
    transfer_speed: float  # m/s, peak speed of the bumpless transfer to the mapped leader
    # issue 12 (module docstring); the defaults are the rule above
    robust: bool = False
    debounce: float = 1.0  # ticks
    noise_k: float = 0.0  # threshold in noise standard deviations of the averaged force
    noise_window: float = 1.0  # samples of the force average
    press_entry: bool = False
    release_pull: bool = False
    max_force: float = float("inf")  # N
    safety_rate: float = 30.0  # 1/s
    safety_k_floor: float = 1000.0  # N/m
    safety_speed: float = 0.25  # m/s
    jerk_max: float = float("inf")  # m/s^3
    push_factor: float = 0.0  # safety limit relative to the operator's push (0: off)
    push_offset: float = 1.0  # N
    approach_speed_max: float = float("inf")  # m/s, free reference speed into an object axis
    approach_zone: float = 0.0  # m, the speed limit acts within this of the last contact surface (0: everywhere)
    landing_force: float = 0.0  # N, force overshoot allowed when landing on a known surface (0: off)
    landing_decel: float = 0.5  # m/s^2, deceleration of the landing profile
    landing_time: float = 0.0  # s, the follower's stopping distance per unit speed (its servo's peak error)
    force_gain: float = 0.0  # torque-level force limit: the excess over the limit fed back this many times (0: off)
    force_rate: float = 0.0  # 1/s, its integral's rate on the excess
    force_damping: float = 0.0  # N s/m, its damper on the speed into the object while over the limit
    lead_margin: float = float("inf")  # m, a follower this far ahead of its reference: the approach limit acts anywhere
    # the learning phase's probe (robust rule, docs/robustness.md): a penetration dither while the gate stays shut
    probe_noise_k: float = 0.0  # force amplitude in standard deviations of the raw reading's noise (0: off)
    probe_force_min: float = 0.1  # N, least force amplitude
    probe_after: float = 0.5  # s learning with the gate shut before the probe starts
    probe_hz: float = 4.0  # Hz
    probe_speed_max: float = 0.03  # m/s, largest dither speed


def selection_params(*, enter_force: float = 0.3, leave_force: float = 0.1,
                     learn_rate: float = 0.01, exit_margin: float = 0.005,
                     transfer_speed: float = 0.5, debounce: int = 1, noise_k: float = 0.0,
                     noise_window: float = 1.0, press_entry: bool = False, release_pull: bool = False,
                     max_force: float = float("inf"), safety_rate: float = 30.0,
                     safety_k_floor: float = 1000.0, safety_speed: float = 0.25,
                     jerk_max: float = float("inf"), push_factor: float = 0.0, push_offset: float = 1.0,
                     approach_speed_max: float = float("inf"), approach_zone: float = 0.0,
                     landing_force: float = 0.0, landing_decel: float = 0.5,
                     landing_time: float = 0.0, force_gain: float = 0.0,
                     force_rate: float = 0.0, force_damping: float = 0.0,
                     lead_margin: float = float("inf"), probe_noise_k: float = 0.0,
                     probe_force_min: float = 0.1, probe_after: float = 0.5, probe_hz: float = 4.0,
                     probe_speed_max: float = 0.03) -> SelectionParams:
    """Hysteresis thresholds of the selection matrix (N) and the learning-phase rate."""
    if not enter_force > 0:
        raise ValueError(f"selection.enter_force: must be > 0 N, got {enter_force}")
    if not leave_force >= 0:
        raise ValueError(f"selection.leave_force: must be >= 0 N, got {leave_force}")
    if not learn_rate >= 0:
        raise ValueError(f"selection.learn_rate: must be >= 0 m/(N s), got {learn_rate}")
    if not exit_margin >= 0:
        raise ValueError(f"selection.exit_margin: must be >= 0 m, got {exit_margin}")
    if not transfer_speed > 0:
        raise ValueError(f"selection.transfer_speed: must be > 0 m/s, got {transfer_speed}")
    for name, v, lo in (("debounce", debounce, 1), ("noise_window", noise_window, 1.0)):
        if not v >= lo:
            raise ValueError(f"selection.{name}: must be >= {lo}, got {v}")
    if not noise_k >= 0:
        raise ValueError(f"selection.noise_k: must be >= 0, got {noise_k}")
    if not (push_factor >= 0 and push_offset >= 0):
        raise ValueError(f"safety.push_factor, safety.push_offset: must be >= 0, got {push_factor}, {push_offset}")
    for name, v in (("approach_speed_max", approach_speed_max), ("max_force", max_force), ("safety_rate", safety_rate), ("safety_k_floor", safety_k_floor),
                    ("safety_speed", safety_speed), ("jerk_max", jerk_max)):
        if not v > 0:
            raise ValueError(f"safety.{name}: must be > 0, got {v}")
    if not (landing_force >= 0 and landing_decel > 0 and landing_time >= 0):
        raise ValueError(f"safety.landing_force, safety.landing_decel: must be >= 0 and > 0, got {landing_force}, "
                         f"{landing_decel}")
    if landing_force > 0 and not landing_time > 0:
        raise ValueError(f"safety.landing_force = {landing_force} N needs the follower servo's stopping time "
                         f"landing_time > 0 s (teleadapt.sim.servo_stop_time), got {landing_time}")
    if not (force_gain >= 0 and force_rate >= 0 and force_damping >= 0):
        raise ValueError(f"safety.force_gain, safety.force_rate, safety.force_damping: must be >= 0, got "
                         f"{force_gain}, {force_rate}, {force_damping}")
    if not lead_margin > 0:
        raise ValueError(f"safety.lead_margin: must be > 0 m, got {lead_margin}")
    if not (probe_noise_k >= 0 and probe_force_min >= 0 and probe_after >= 0):
        raise ValueError(f"selection.probe_noise_k, probe_force_min, probe_after: must be >= 0, got {probe_noise_k}, "
                         f"{probe_force_min}, {probe_after}")
    if not (probe_hz > 0 and probe_speed_max > 0):
        raise ValueError(f"selection.probe_hz, probe_speed_max: must be > 0, got {probe_hz}, {probe_speed_max}")
    robust = bool(debounce > 1 or noise_k > 0 or press_entry or release_pull)
    return SelectionParams(float(enter_force), float(leave_force), float(learn_rate), float(exit_margin),
                           float(transfer_speed), robust, float(debounce), float(noise_k), float(noise_window),
                           bool(press_entry), bool(release_pull), float(max_force), float(safety_rate),
                           float(safety_k_floor), float(safety_speed), float(jerk_max), float(push_factor),
                           float(push_offset), float(approach_speed_max), float(approach_zone), float(landing_force),
                           float(landing_decel), float(landing_time), float(force_gain), float(force_rate),
                           float(force_damping), float(lead_margin), float(probe_noise_k), float(probe_force_min),
                           float(probe_after), float(probe_hz), float(probe_speed_max))


@njit(cache=True)
def selection_update(p, state, f_meas_n, fh_n, leader_pen, leader_lead, gate):
    """Next selection state of one object and the event that led there.

    Parameters
    ----------
    state : int
        Current state (FREE, LEARN, ADMIT).
    f_meas_n : float
        Measured environment force along the object's inward normal, N.
    fh_n : float
        Operator force along the inward normal (forwarded to the follower), N.
    leader_pen : float
        Penetration of the mapped leader beyond the current surface estimate, m.
    leader_lead : float
        How far the mapped leader is ahead of the follower along the inward normal, m.
    gate : bool
        Whether the estimator's confidence gate is open.

    Returns
    -------
    (int, int)
        New state and event code.
    """
    if state == FREE:
        if f_meas_n > p.enter_force and leader_lead >= -p.exit_margin:
            return LEARN, EV_ENTER
        return FREE, EV_NONE
    if fh_n < p.leave_force and leader_pen < 0.0 and (f_meas_n < p.enter_force or leader_pen < -p.exit_margin):
        return FREE, EV_EXIT
    if state == LEARN and gate:
        return ADMIT, EV_TRUST
    return state, EV_NONE
