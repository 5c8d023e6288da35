"""Scenario files: the single source of every number a run uses.

A scenario is a TOML file validated by the pydantic model :class:`Scenario`. Every field
has the paper's value as its default (sec. 5) or, where the paper is silent, a documented
choice (``docs/scenario.md``). The paper's cases are embedded presets
(``teleadapt/scenarios/*.toml``); a user's file may name one in ``extends`` and override
any subset of it. Unknown keys, wrong types and out-of-range values are errors that name
the key and the allowed range, raised before anything runs.

Frames: follower positions are in the PUMA560 base frame (x forward, z up, origin at the
shoulder, ``d1 = 0``); the operator's waypoints are given there too and mapped back to the
leader with the inverse of eq. 9.
"""

from __future__ import annotations

import copy
import difflib
import json
import math
import os
import re
import tomllib
from importlib import resources
from pathlib import Path
from typing import Annotated, Any, Literal, Union

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

__all__ = [
    "Scenario",
    "ScenarioError",
    "load_scenario",
    "list_presets",
    "preset_path",
    "deep_merge",
    "run_memory_bytes",
    "available_memory_bytes",
    "AUTO_RECORD_ROWS",
]

Vec3 = Annotated[list[float], Field(min_length=3, max_length=3)]
NonNeg = Annotated[float, Field(ge=0.0)]
Pos = Annotated[float, Field(gt=0.0)]
NonNeg3 = Union[NonNeg, Annotated[list[NonNeg], Field(min_length=3, max_length=3)]]

_AXES = {"x": 0, "y": 1, "z": 2}


class ScenarioError(ValueError):
    """A scenario file or dictionary that does not validate; the message names the key."""


class _M(BaseModel):
    model_config = ConfigDict(extra="forbid", validate_assignment=True, strict=True)


class Gains(_M):
    """Joint-space PID gains of eq. 11/29 (diagonal), s^-2, s^-1, s^-3."""

    kp: NonNeg3 = Field(description="proportional gain K_p (1/s^2)")
    kv: NonNeg3 = Field(description="derivative gain K_v (1/s)")
    ki: NonNeg3 = Field(0.0, description="integral gain K_i (1/s^3)")


class LeaderGains(Gains):
    """Leader PID gains, sec. 5: K_p,l = 400 I, K_v,l = 0.1 I, K_i,l = 0."""

    kp: NonNeg3 = Field(400.0, description="proportional gain K_p (1/s^2)")
    kv: NonNeg3 = Field(0.1, description="derivative gain K_v (1/s)")
    ki: NonNeg3 = Field(0.0, description="integral gain K_i (1/s^3)")


class FollowerGains(Gains):
    """Follower PID gains, sec. 5: K_p,f = 800 I, K_v,f = 40 I, K_i,f = 0."""

    kp: NonNeg3 = Field(800.0, description="proportional gain K_p (1/s^2)")
    kv: NonNeg3 = Field(40.0, description="derivative gain K_v (1/s)")
    ki: NonNeg3 = Field(0.0, description="integral gain K_i (1/s^3)")


class Perturbation(_M):
    """What the plant has and the nominal model does not know (sec. 5 'modeling uncertainties')."""

    payload_kg: float = Field(0.0, ge=0.0, le=100.0, description="point mass at the flange, kg")
    viscous: NonNeg3 = Field(0.0, description="joint viscous friction, N m s/rad")
    coulomb: NonNeg3 = Field(0.0, description="joint Coulomb friction, N m")
    friction_smoothing: float = Field(0.01, gt=0.0, le=10.0, description="tanh velocity scale of the Coulomb sign, rad/s")
    mass_scale: float = Field(1.0, gt=0.0, le=10.0, description="scale of every link mass and inertia of the plant")


class Compensator(_M):
    """Neural compensator of eq. 16-25 (12 inputs, one hidden layer, 3 outputs)."""

    enabled: bool = Field(False, description="whether the compensator acts and learns")
    hidden: int = Field(9, ge=1, le=1000, description="hidden units")
    eta: float = Field(0.008, ge=0.0, le=10.0, description="learning rate")
    mu: float = Field(0.0, ge=0.0, lt=1.0, description="momentum")
    kp: NonNeg3 = Field(description="output gain K_N,p")
    ki: NonNeg3 = Field(description="output gain K_N,i")
    error: Literal["printed", "classic"] = Field("printed", description="E = Phi - tau_N (eq. 19) or E = Phi")
    training: Literal["printed", "feedback"] = Field(
        "printed", description="Phi of eq. 14/32 with the error acceleration e'' ('printed') or the feedback "
                               "command K_p e + K_v e' + K_i int e only ('feedback', Kawato's feedback-error learning)")
    integral: Literal["sum", "time"] = Field("sum", description="integral of tau_N as a per-tick sum or a time integral")
    init_scale: float = Field(1.0, ge=0.0, le=100.0, description="initial hidden-weight scale")
    output_init_scale: float = Field(0.1, ge=0.0, le=100.0, description="initial output-weight scale")
    velocity_range: Pos = Field(1.0, description="joint speed that maps to input 1 (rad/s)")
    accel_range: Pos = Field(20.0, description="joint acceleration that maps to input 1 (rad/s^2)")
    force_range: Pos = Field(5.0, description="force that maps to input 1 (N)")
    input_limit: Pos = Field(1.0, description="scaled inputs are clipped to [-input_limit, input_limit] (dimensionless)")


class Stops(_M):
    """Mechanical stops at the joint ranges, modelled as stiff spring-dampers."""

    stiffness: NonNeg = Field(description="N m/rad")
    damping: NonNeg = Field(description="N m s/rad")


class LeaderCompensator(Compensator):
    """Leader NNC, sec. 5: K_Nl,p = 5, K_Nl,i = 0.07 (training: see docs/compensator.md)."""

    kp: NonNeg3 = Field(5.0, description="output gain K_N,p")
    ki: NonNeg3 = Field(0.07, description="output gain K_N,i")
    training: Literal["printed", "feedback"] = Field(
        "feedback", description="Phi with e'' ('printed', diverges on the Omni) or the feedback command only")
    integral: Literal["sum", "time"] = Field(
        "time", description="integral of tau_N as a time integral (as printed) or a per-tick sum")


class FollowerCompensator(Compensator):
    """Follower NNC, sec. 5: K_Nf,p = 1.5, K_Nf,i = 0.01."""

    kp: NonNeg3 = Field(1.5, description="output gain K_N,p")
    ki: NonNeg3 = Field(0.01, description="output gain K_N,i")


class IK(_M):
    """Inverse kinematics of a Cartesian target's rates, ``qd = J^-1 xd`` (damped near singularities)."""

    det_min: Pos = Field(description="|det J| (m^3) below which the solve is damped")
    damping_max: NonNeg = Field(description="largest damping lambda of the damped least squares, at det J = 0 (m)")


class LeaderIK(IK):
    det_min: Pos = Field(2.0e-4, description="|det J| (m^3) below which the solve is damped")
    damping_max: NonNeg = Field(0.01, description="largest damping lambda of the damped least squares, at det J = 0 (m)")


class FollowerIK(IK):
    det_min: Pos = Field(5.0e-3, description="|det J| (m^3) below which the solve is damped")
    damping_max: NonNeg = Field(0.05, description="largest damping lambda of the damped least squares, at det J = 0 (m)")


class LeaderStops(Stops):
    stiffness: NonNeg = Field(5.0, description="N m/rad")
    damping: NonNeg = Field(0.05, description="N m s/rad")


class FollowerStops(Stops):
    stiffness: NonNeg = Field(2000.0, description="N m/rad")
    damping: NonNeg = Field(50.0, description="N m s/rad")


class Leader(_M):
    """The PHANTOM Omni and its controller (eq. 10-12)."""

    motor_inertia: bool = Field(True, description="add the motors' rotor inertia to the model (docs/model.md)")
    q0: Vec3 = Field([0.0, 0.25, 0.75], description="start posture (q1, q2, q3 absolute), rad")
    gains: LeaderGains = Field(LeaderGains(), description="PID gains of eq. 11 (sec. 5: K_p = 400, K_v = 0.1, K_i = 0)")
    accel_feedforward: bool = Field(False, description="feed the follower's acceleration forward (eq. 11); off: it closes an algebraic loop with eq. 29")
    perturbation: Perturbation = Field(Perturbation(), description="what the Omni has and its model does not know")
    compensator: LeaderCompensator = Field(LeaderCompensator(), description="the leader's neural compensator (eq. 14-25)")
    stops: LeaderStops = Field(LeaderStops(), description="the Omni's mechanical stops at its joint ranges")
    ik: LeaderIK = Field(LeaderIK(), description="IK of the leader's joint target (the follower mapped back)")


class Follower(_M):
    """The PUMA560 (first 3 joints, wrist locked) and its controller (eq. 28-30)."""

    motor_inertia: bool = Field(True, description="add the motors' rotor inertia to the model (toolbox Jm G^2)")
    q0: Vec3 = Field([0.0, -0.5, 2.2], description="start posture, rad (table 1 ranges)")
    gains: FollowerGains = Field(FollowerGains(), description="PID gains of eq. 29 (sec. 5: K_p = 800, K_v = 40, K_i = 0)")
    perturbation: Perturbation = Field(Perturbation(), description="what the PUMA560 has and its model does not know (sec. 5: 5 kg tool, friction)")
    compensator: FollowerCompensator = Field(FollowerCompensator(), description="the follower's neural compensator (eq. 32-33)")
    stops: FollowerStops = Field(FollowerStops(), description="the PUMA560's mechanical stops at the table 1 ranges")
    ik: FollowerIK = Field(FollowerIK(), description="IK of the follower's joint target (its reference)")


class MappingCfg(_M):
    """Workspace mapping of eq. 9 and the forwarded force."""

    scale: Annotated[list[Pos], Field(min_length=3, max_length=3)] = Field(
        [2.8, 2.9, 4.3], description="S of eq. 9 per axis (dimensionless; sec. 3.1: 2.8, 2.9, 4.3)")
    translation: Vec3 = Field([0.0, 0.0, 0.0], description="T of eq. 9, m (paper: 0)")
    delta: float = Field(0.0, ge=-np.pi, le=np.pi, description="rotation about z, rad")
    force_scale: float = Field(1.0, gt=0.0, le=1000.0, description="factor on F_h sent to the follower")


class Move(_M):
    """A free-space move of the operator's intent (minimum-jerk path) to a follower-frame target."""

    kind: Literal["move"] = Field("move", description="action type: a move")
    t0: NonNeg = Field(description="start, s")
    t1: NonNeg = Field(description="end, s")
    target: Vec3 = Field(description="where the follower should go, PUMA560 base frame, m")


class Push(_M):
    """A push along an object's inward normal, the operator pushing until it feels the profile's force."""

    kind: Literal["push"] = Field("push", description="action type: a push")
    t0: NonNeg = Field(description="start, s")
    t1: NonNeg = Field(description="end, s")
    object: int = Field(ge=1, description="object number (1-based, as in eq. 49-51)")
    profile: list[Annotated[list[float], Field(min_length=2, max_length=2)]] = Field(
        description="target force knots [t (s, from t0), F (N)], cosine ramps between them", min_length=1)


class Operator(_M):
    """The operator: arm impedance (eq. 1) and the session script."""

    kh: NonNeg3 = Field(160.0, description="arm stiffness K_h, N/m")
    bh: NonNeg3 = Field(5.0, description="arm damping B_h, N s/m")
    gain: float = Field(0.4, gt=0.0, le=100.0, description="push depth rate per newton of force error, m/(N s)")
    vmax: float = Field(0.1, gt=0.0, le=10.0, description="push depth rate limit (leader frame), m/s")
    approach_speed: float = Field(0.01, gt=0.0, le=10.0, description="push depth rate limit until contact is felt (leader frame), m/s")
    touch_force: float = Field(0.15, ge=0.0, le=100.0, description="force along the normal at which the operator feels contact, N")
    response_time: float = Field(0.05, gt=0.0, le=10.0, description="lag with which the hand's push speed follows the commanded rate, s")
    actions: list[Annotated[Union[Move, Push], Field(discriminator="kind")]] = Field(
        [], description="the session script: moves and pushes in time order (operator.actions.N.KEY)")


class Obj(_M):
    """One unilateral spring-damper object (eq. 4)."""

    name: str = Field("", description="label in figures and metrics (default 'object N')")
    axis: Literal["x", "y", "z"] = Field(description="the follower-frame axis the object acts along")
    normal: Literal[1, -1] = Field(description="+1: the object lies beyond rest on the positive side")
    rest: float = Field(ge=-10.0, le=10.0, description="surface position x_e, m")
    stiffness: float = Field(ge=0.0, le=1e7, description="K, N/m")
    damping: float = Field(0.0, ge=0.0, le=1e6, description="B, N s/m")
    lateral: dict[Literal["x", "y", "z"], Annotated[list[float], Field(min_length=2, max_length=2)]] = Field(
        {}, description="extent on the other axes, {axis = [lo, hi]} in m (default: unbounded)")

    @model_validator(mode="after")
    def _check_lateral(self):
        for ax, (lo, hi) in self.lateral.items():
            if ax == self.axis:
                raise ValueError(f"lateral.{ax}: an object's extent is given on the two other axes, "
                                 f"not on its own axis {self.axis!r}")
            if not lo < hi:
                raise ValueError(f"lateral.{ax}: [{lo}, {hi}] needs lo < hi (m)")
        return self


class Sensor(_M):
    """The follower's force sensor (F^_e of eq. 30)."""

    noise_std: float = Field(0.0, ge=0.0, le=100.0, description="force sensor noise standard deviation, N")
    bias: Union[float, Vec3] = Field(0.0, description="constant offset of the raw reading, N (one number or x, y, z); "
                                     "wrist sensors: up to about 1 N")
    drift: Union[float, Vec3] = Field(0.0, description="rate at which the offset grows, N/s (one number or x, y, z)")
    tare: Literal["none", "start", "track"] = Field("track", description="taring (paper rule: none): none; start (mean raw reading over "
                                                    "tare_time at the start, in free space); track (start, then follow "
                                                    "the offset on free axes where the follower does not move into its "
                                                    "object, docs/robustness.md)")
    tare_time: float = Field(0.2, gt=0.0, le=100.0, description="averaging time of the start tare, s")
    tare_tau: float = Field(2.0, gt=0.0, le=1e4, description="time constant of the tracked tare, s")
    tare_band: float = Field(0.3, gt=0.0, le=100.0, description="the tracked tare follows only while the tared reading is within this of zero, N")
    tare_still_speed: float = Field(5.0e-4, ge=0.0, le=10.0, description="the tracked tare pauses while the follower moves into its object faster than this, m/s (paper rule: 1e-3)")


class Estimator(_M):
    """WRLS of eq. 42-48 (paper: P(0) = 10000, theta(0) = 0, lambda = 0.90)."""

    forgetting: float = Field(1.0, gt=0.0, le=1.0, description="forgetting factor lambda of eq. 45-48 (sec. 5 and the paper rule: 0.90; the robust rule: 1, with the offset a random walk, offset_memory)")
    p0: float = Field(1.0e8, gt=0.0, le=1e12, description="initial covariance P(0), normalised coordinates (sec. 5 and the paper rule: 10000; with forgetting = 1 the prior never fades, and 10000 shrinks K^ toward 0 with a standard deviation of 10 000 N/m: a 50 000 N/m object read 4 800 N/m)")
    position_scale: float = Field(0.01, gt=0.0, le=10.0, description="regressor scale of the penetration, m")
    velocity_scale: float = Field(0.1, gt=0.0, le=100.0, description="regressor scale of the velocity, m/s")
    force_threshold: float = Field(0.0, ge=0.0, le=100.0, description="freeze below this |force|, N (paper rule: 0.2; the robust rule chooses samples by position instead, update_inside)")
    offset_memory: float = Field(0.3, ge=0.0, le=1e4, description="the offset of the force model as a random walk with about this memory, s: a drifting force reading moves the offset, not K^ (0: off, the paper rule)")
    drift_rate_std: float = Field(0.05, ge=0.0, le=1e3, description="with offset_memory, the offset's drift rate as a fourth parameter of the force model, constant through a contact (its regressor the time since the onset), with this prior standard deviation, N/s (issue 12's largest drift): a reading that drifts while the follower advances at a steady speed no longer reads as stiffness (0.048 N/s at 1.7 mm/s took K^ 45 % over 54 N/m); 0: off, the random walk alone (the paper rule, and the robust rule before this change)")
    update_inside: bool = Field(True, description="update only while the axis is in contact, the follower at or inside the surface (its last position before the force read as a touch, or the estimated surface once 10 updates ran) and the estimate predicting a push there; off, the paper rule: every sample with |force| >= force_threshold")
    retouch_prior: bool = Field(True, description="a contact that begins within selection.exit_margin of the surface the last trusted estimate put on its axis starts from that estimate (K^, B^ and their covariance, at least gate_max_k_std uncertain; the offset learnt afresh); its gate opens once the new samples agree, and the learning phase hands it on while the operator pushes (or advances: without the force safety layer only with no release back-off left), once the reading is within the entry threshold of the push or gate_relax_after has passed; K^ leaving three of the prior's standard errors (10 % once trusted) refutes it; a distrusted estimate is dropped (off, the paper rule: every contact learns from theta(0))")
    p_max: float = Field(1.0, gt=0.0, description="covariance trace bound (paper rule: 10)")
    gate_min_updates: int = Field(50, ge=1, description="updates since the contact onset before the gate may open")
    gate_min_range: float = Field(3.0e-4, ge=0.0, le=1.0, description="penetration range needed before the gate opens, m")
    gate_k_min: float = Field(10.0, ge=0.0, description="smallest K^ the gate accepts, N/m")
    gate_max_residual: float = Field(0.12, gt=0.0, description="averaged normalised residual below which the gate may open (paper rule: 0.02)")
    gate_close_residual: float = Field(0.4, gt=0.0, description="averaged normalised residual above which an open gate closes (paper rule: 0.1)")
    gate_max_k_std: float = Field(0.01, gt=0.0, description="largest relative standard error of K^ with which the gate may open")
    gate_relaxed_k_std: float = Field(0.05, ge=0.0, le=10.0, description="the same limit once gate_relax_after has passed since the contact onset without the gate opening (0: off, the paper rule): a coarser estimate where the noise never allows a precise one")
    gate_relax_after: float = Field(0.5, ge=0.0, le=1e4, description="time of estimator updates since the contact onset after which gate_relaxed_k_std applies, s")
    gate_relax_ramp: float = Field(4.0, ge=0.0, le=1e4, description="time over which the accepted relative standard error rises from gate_max_k_std to gate_relaxed_k_std once gate_relax_after has passed, s (0: a step): an estimate that the contact could still make precise is not handed on coarse")
    gate_min_force_range: float = Field(0.3, ge=0.0, le=1e4, description="force range since the contact onset (above 6 residual RMS) that satisfies the excitation criterion instead of gate_min_range, N (0: off, the paper rule); reachable on any stiffness")
    k_prior: NonNeg = Field(0.0, le=1e7, description="stiffness a reset starts from, N/m (paper: theta(0) = 0)")
    b_prior: NonNeg = Field(0.0, le=1e6, description="damping a reset starts from, N s/m (paper: theta(0) = 0)")
    residual_window: float = Field(20.0, ge=1.0, le=1e6, description="length of the exponential residual averages, samples")
    residual_force_floor: float = Field(3.0, gt=0.0, le=1e3, description="smallest force the residual is normalised by, N (paper rule: 1)")
    auto_reset_after: int = Field(0, ge=0, le=10**9, description="consecutive frozen samples after which the estimator resets "
                                  "itself; 0: never (the selection matrix resets it at every contact onset)")

    @model_validator(mode="after")
    def _check_gate(self):
        if self.gate_close_residual < self.gate_max_residual:
            raise ValueError(f"gate_close_residual ({self.gate_close_residual}) must be >= gate_max_residual "
                             f"({self.gate_max_residual}): the gate closes above the residual it opens below")
        return self


class Filter(_M):
    """Butterworth of eq. 27."""

    order: int = Field(3, ge=1, le=8, description="filter order (paper: 3)")
    cutoff_hz: float = Field(8.0, gt=0.0, le=1000.0, description="cut-off frequency w_c / 2 pi, Hz (paper: 8)")
    method: Literal["zoh", "bilinear"] = Field("zoh", description="discretisation: zero-order hold state space or bilinear (Tustin)")


class Limiter(_M):
    """Limit function of sec. 4.2.2 on the commanded penetration and its speed."""

    x_max: float = Field(0.05, gt=0.0, le=1.0, description="largest commanded penetration, m")
    v_max: float = Field(0.25, gt=0.0, le=10.0, description="largest commanded penetration speed, m/s")


class Selection(_M):
    """The selection matrix's contact hysteresis and the bumpless transfers (docs/deviations.md)."""

    enter_force: float = Field(0.3, gt=0.0, le=100.0, description="measured force that starts a contact, N")
    leave_force: float = Field(0.1, ge=0.0, le=100.0, description="operator force below which a contact may end, N")
    learn_rate: float = Field(0.01, ge=0.0, le=10.0, description="penetration rate per newton of force error before the estimate is trusted, m/(N s); 0 holds the penetration")
    exit_margin: float = Field(0.005, ge=0.0, le=1.0, description="mapped leader this far outside the object ends a contact even if the follower still presses, m")
    transfer_speed: float = Field(0.5, gt=0.0, le=10.0, description="peak speed of the bumpless transfer to the mapped leader at the start and after a contact, m/s")
    transfer_min_time: float = Field(0.2, gt=0.0, le=100.0, description="shortest bumpless transfer, s")
    debounce: int = Field(5, ge=1, le=10_000, description="consecutive ticks a contact entry or exit condition must hold (1: one sample, the paper rule)")
    noise_k: float = Field(5.0, ge=0.0, le=100.0, description="entry threshold in standard deviations of the averaged force's noise, estimated online while free (0: enter_force alone, the paper rule)")
    noise_window: float = Field(10.0, ge=1.0, le=1e4, description="samples of the exponential force average that entry and exit decide on (1: the raw reading, the paper rule)")
    press_entry: bool = Field(True, description="register a contact whenever the follower presses, wherever the mapped leader is (off, the paper rule: only when the mapped leader is not more than exit_margin behind)")
    release_pull: bool = Field(True, description="when the operator no longer pushes and the mapped leader is outside, aim at zero force and back off until the force is below half the entry threshold (docs/robustness.md; off: the paper rule)")
    probe_noise_k: float = Field(2.0, ge=0.0, le=100.0, description="the learning phase's probe: while the operator pushes and the estimator's gate stays shut probe_after s, a penetration dither of this many standard deviations of the reading's noise (at least probe_force_min) excites K (robust rule, docs/robustness.md; 0: off, the paper rule)")
    probe_force_min: float = Field(0.1, ge=0.0, le=100.0, description="the probe's least force amplitude, N")
    probe_after: float = Field(0.5, ge=0.0, le=1e4, description="learning with the gate shut this long before the probe starts, and pushed this long without an estimator update before a starved contact presses at the probe's trough, s")
    probe_hz: float = Field(4.0, gt=0.0, le=100.0, description="the probe's frequency, Hz")
    probe_speed_max: float = Field(0.03, gt=0.0, le=10.0, description="the probe's largest speed, m/s (its amplitude is capped to probe_speed_max / (2 pi probe_hz))")


class Safety(_M):
    """Force safety layer and rate limits (issue 12, docs/robustness.md)."""

    max_force: float = Field(12.0, ge=0.0, le=1e5, description="largest force the follower may hold on an object, N: the reference backs off above it in every state (0: off, the paper rule)")
    rate: float = Field(30.0, gt=0.0, le=1e4, description="back-off bandwidth of the safety layer and the release, 1/s (rate = rate * force / max(K^, k_floor))")
    k_floor: float = Field(1000.0, gt=0.0, le=1e7, description="smallest stiffness the back-off rate assumes, N/m")
    speed: float = Field(0.25, gt=0.0, le=10.0, description="largest back-off speed, m/s")
    push_factor: float = Field(2.0, ge=0.0, le=1e3, description="with max_force set, the limit is also at most push_factor * (the operator's present push along the normal) + push_offset (0: off, the paper rule)")
    push_offset: float = Field(1.0, ge=0.0, le=1e4, description="the relative limit's offset, N")
    approach_speed_max: float = Field(0.02, ge=0.0, le=10.0, description="on a free object axis the reference moves into the object no faster than this, m/s (0: off, the paper rule): a first touch's impact force is v sqrt(K m)")
    approach_zone: float = Field(0.015, ge=0.0, le=10.0, description="the approach speed limit acts only within this distance of the axis's last contact surface, m (0: everywhere, also before any contact; paper rule: 0 with the limit off)")
    lead_margin: float = Field(0.005, ge=0.0, le=10.0, description="where the follower runs more than this ahead of its reference toward an object's side (a tool's uncompensated weight), the approach speed limit acts on that free axis wherever it is, before any contact too: the follower strikes a surface the reference is still that far from, m (0: off, the paper rule)")
    accel_jerk_max: float = Field(50.0, ge=0.0, le=1e9, description="rate limit on the mapped leader acceleration the free reference feeds forward, m/s^3 (0: off, the paper rule); an Omni joint stop is otherwise an acceleration step")
    landing_force: float = Field(1.0, ge=0.0, le=1e4, description="within approach_zone of a known surface the approach speed also falls so that the follower's overshoot into the trusted stiffness K^ (robust rule: before one is trusted, the estimate at its upper bound K^ (1 + 2 rel) once rel < 0.5) stays near this, N (0: off, the paper rule): sqrt(v_t^2 + 2 landing_decel gap), v_t = landing_force / (K^ times the follower servo's stopping time, from its gains)")
    landing_decel: float = Field(0.5, gt=0.0, le=1e3, description="deceleration of that landing profile, m/s^2")
    force_gain: float = Field(10.0, ge=0.0, le=100.0, description="torque-level force limit: beyond 0.90 of the limit above, the follower's torque no longer cancels the measured force's excess (eq. 30's J^T F^_e) but pushes back on it this many times (force_gain, force_rate and force_damping all 0: off, the paper rule); it holds where the follower does not track its reference")
    force_rate: float = Field(100.0, ge=0.0, le=1e4, description="rate of that limit's integral on the excess, 1/s: it holds the force at the limit against a steady push (a tool's uncompensated weight)")
    force_damping: float = Field(3000.0, ge=0.0, le=1e6, description="that limit's damper on the follower's speed into the object while the force is over the limit, N s/m: it takes an impact's energy out (a bounce otherwise comes back as a new impact)")
    follower_torque_max: Union[float, Vec3] = Field(0.0, description="|tau| limit of each PUMA560 joint command, N m (0: none; one number or joints 1-3)")
    leader_torque_max: Union[float, Vec3] = Field(0.0, description="|tau| limit of each Omni joint command, N m (0: none; one number or joints 1-3)")
    leader_force_max: float = Field(0.0, ge=0.0, le=1e3, description="limit of the force the Omni's joint torque command renders at the stylus, |J^-T tau|, N (0: none; the PHANTOM Omni's rating: 3.3 N peak); the command is scaled, its direction kept")
    leader_force_continuous: float = Field(0.0, ge=0.0, le=1e3, description="the Omni's continuous force rating at the stylus, N (0: none; the PHANTOM Omni's: 0.88 N): a heat state, |J^-T tau_l|^2 low-passed over leader_heat_tau_s (trace signal heat_l), derates the peak limit smoothly down to this as it reaches its square")
    leader_heat_tau_s: float = Field(20.0, gt=0.0, le=1e5, description="time constant of that heat state, s (an assumption of the order of a small DC motor's winding; the Omni's is not published)")


class ChannelDirection(_M):
    """One direction of the channel (blocks/channel.py, docs/channel.md)."""

    delay_s: float | None = Field(None, ge=0.0, le=10.0, description="one-way delay of this direction, s, not "
                                  "rounded (sample-and-hold: served at the first tick at or after the arrival); "
                                  "unset: channel.delay_s")
    jitter_s: float = Field(0.0, ge=0.0, le=1.0, description="largest extra delay of a packet, s (uniform on "
                            "[0, jitter_s], seeded; a packet overtaken by a newer one is dropped)")
    loss: float = Field(0.0, ge=0.0, lt=1.0, description="long-run fraction of packets lost (seeded); the receiver "
                        "holds the last packet")
    burst: float = Field(1.0, ge=1.0, le=1.0e6, description="mean length of a loss burst, packets (1: independent "
                         "losses; more: a two-state Gilbert chain)")

    @model_validator(mode="after")
    def _check_burst(self):
        if self.burst > 1.0 and self.loss > self.burst / (self.burst + 1.0):
            raise ValueError(f"loss: got {self.loss} with burst {self.burst}, allowed at most burst / (burst + 1) = "
                             f"{self.burst / (self.burst + 1.0):.4g} (the Gilbert chain's good->bad probability "
                             "would exceed 1)")
        return self


class Channel(_M):
    """The communication channel (sec. 2.5: neglected) and its passivity layer (docs/channel.md)."""

    delay_s: float = Field(0.0, ge=0.0, le=10.0, description="one-way delay of both channels, s (paper: 0); "
                           "channel.forward.delay_s or channel.backward.delay_s, where given, replace it for "
                           "that direction")
    forward: ChannelDirection = Field(ChannelDirection(), description="leader -> follower: mapped position, "
                                      "velocity, acceleration and the operator's force")
    backward: ChannelDirection = Field(ChannelDirection(), description="follower -> leader: position, velocity, "
                                       "acceleration")
    passivity: Literal["off", "tdpa"] = Field("off", description="time-domain passivity layer on the channel's "
                                              "power ports: 'off' (observers only) or 'tdpa' (observers and "
                                              "passivity controllers)")
    tdpa_damping_ratio: float = Field(0.5, gt=0.0, le=1000.0, description="largest joint damping a passivity "
                                      "controller adds, in units of its arm's smallest joint inertia over dt (an "
                                      "explicit damper reverses the velocity within a tick above 1 and is "
                                      "unstable above 2; measured: 1 let a 500 Hz limit cycle grow, 2 unstable; "
                                      "10 was the default with the actuator ports and joint damping)")
    tdpa_local_share: float = Field(0.5, ge=0.0, le=1.0, description="share of a side's input energy "
                                    "a side may let out again itself; the rest of what it may let out entered on the other "
                                    "side (0: the strict time-domain passivity network, the default with the "
                                    "actuator ports; 0.5 measured with the end ports)")
    tdpa_controller: Literal["damping", "position"] = Field("position", description="what a passivity controller "
                                                             "changes: 'damping' adds joint damping to the actuator's "
                                                             "torque; 'position' lets the leader's joint target slip "
                                                             "toward the arm, then scales either arm's active torque "
                                                             "and damps (the follower's target never slips)")
    tdpa_ports: Literal["actuators", "ends"] = Field("ends", description="the passivity network's ports: "
                                                      "'actuators' (both arms' joint torque and velocity) or 'ends' "
                                                      "(the hand and the object: the arms' kinetic energy and "
                                                      "friction inside the network, observed from the actuators)")
    tdpa_drift_s: float = Field(1.0, gt=0.0, le=1.0e6, description="time constant of the position-modifying "
                                "controller's return to the commanded target, s, where the energy budget allows")

    def delays(self) -> tuple[float, float]:
        """(forward, backward) one-way delays, s."""
        f = self.delay_s if self.forward.delay_s is None else self.forward.delay_s
        b = self.delay_s if self.backward.delay_s is None else self.backward.delay_s
        return f, b


class Guard(_M):
    """When a run counts as diverged: it stops there and reports it."""

    max_joint_angle: float = Field(1000.0, gt=0.0, le=1e9, description="|q| of either arm beyond which the run stops, rad")
    max_joint_speed: float = Field(1.0e5, gt=0.0, le=1e12, description="|q'| of either arm beyond which the run stops, rad/s")


#: ``contact_rule = "paper"``: the value every key of the robust contact rule (issue 12,
#: docs/robustness.md) takes where the scenario does not give it; the presets' rule before
#: issue 12 made the robust rule the default (docs/deviations.md, "Contact rule")
PAPER_CONTACT_RULE: dict[str, dict] = {
    "sensor": {"tare": "none", "tare_still_speed": 1.0e-3},
    "estimator": {"forgetting": 0.90, "p0": 1.0e4, "force_threshold": 0.2, "offset_memory": 0.0, "drift_rate_std": 0.0, "update_inside": False, "retouch_prior": False, "p_max": 10.0, "gate_max_residual": 0.02, "gate_close_residual": 0.1, "gate_relaxed_k_std": 0.0,
                  "gate_min_force_range": 0.0, "residual_force_floor": 1.0},
    "selection": {"debounce": 1, "noise_k": 0.0, "noise_window": 1.0, "press_entry": False, "release_pull": False,
                  "probe_noise_k": 0.0},
    "safety": {"max_force": 0.0, "push_factor": 0.0, "approach_speed_max": 0.0, "approach_zone": 0.0, "lead_margin": 0.0,
               "accel_jerk_max": 0.0, "landing_force": 0.0, "force_gain": 0.0, "force_rate": 0.0,
               "force_damping": 0.0},
}


class Scenario(_M):
    """A complete, validated run description."""

    name: str = Field("custom", description="the run's name (output folder, figure titles)")
    description: str = Field("", description="free text shown by 'teleadapt presets'")
    extends: str | None = Field(None, description="preset this file overrides")
    duration: float = Field(12.0, gt=0.0, le=1.0e6, description="s")
    dt: float = Field(1.0e-3, gt=0.0, le=0.01, description="control period, s")
    substeps: int = Field(1, ge=1, le=100, description="plant integration sub-steps per tick")
    seed: int = Field(0, ge=0, description="seeds the compensators' initial weights (numpy default_rng(2 seed + 1) "
                      "leader, (2 seed + 2) follower) and the sensor noise (xoshiro256** from SplitMix64 of "
                      "stream 3 of the seed); one seed, one run")
    record_every: int = Field(1, ge=1, description="record every n-th tick")
    contact_rule: Literal["robust", "paper"] = Field(
        "robust", description="defaults of the contact keys: robust (debounced noise-floor entry, press entry, "
        "release on pull-away, tracked tare, force-range gate, 12 N and 2 F_h + 1 N force limit, approach and "
        "jerk limits; docs/robustness.md) or paper (the paper presets' rule before issue 12: one-sample "
        "entry, no tare, no limits; teleadapt.scenario.PAPER_CONTACT_RULE); keys a scenario gives win either way")
    leader: Leader = Field(Leader(), description="the PHANTOM Omni and its controller (eq. 10-12)")
    follower: Follower = Field(Follower(), description="the PUMA560 and its controller (eq. 28-30)")
    mapping: MappingCfg = Field(MappingCfg(), description="workspace mapping of eq. 9")
    operator: Operator = Field(Operator(), description="the operator's arm (eq. 1) and session script")
    objects: list[Obj] = Field([], description="unilateral spring-damper objects (eq. 4), one per axis at most (objects.N.KEY)")
    sensor: Sensor = Field(Sensor(), description="the follower's force sensor")
    estimator: Estimator = Field(Estimator(), description="WRLS estimation of the objects (eq. 42-48)")
    filter: Filter = Field(Filter(), description="Butterworth filter of eq. 27")
    limiter: Limiter = Field(Limiter(), description="limiter of sec. 4.2.2")
    selection: Selection = Field(Selection(), description="selection matrix: contact entry, exit and transfers")
    safety: Safety = Field(Safety(), description="force safety layer, actuator limits and acceleration rate limit (issue 12)")
    channel: Channel = Field(Channel(), description="communication channel between the sides")
    guard: Guard = Field(Guard(), description="when a run counts as diverged")

    @model_validator(mode="after")
    def _apply_contact_rule(self):
        # the paper rule fills the contact keys the scenario does not give; they stay "unset", so
        # that override(contact_rule=...) switches them (Scenario.override dumps set keys only)
        if self.contact_rule == "paper":
            for section, keys in PAPER_CONTACT_RULE.items():
                sub = getattr(self, section)
                fill = {k: v for k, v in keys.items() if k not in sub.model_fields_set}
                if fill:
                    new = sub.model_copy(update=fill)
                    object.__setattr__(new, "__pydantic_fields_set__", set(sub.model_fields_set))
                    object.__setattr__(self, section, new)
            self.estimator._check_gate()
        return self

    @model_validator(mode="after")
    def _check_actions(self):
        if not self.filter.cutoff_hz < 0.5 / self.dt:
            raise ValueError(f"filter.cutoff_hz: {self.filter.cutoff_hz} Hz must be below the Nyquist frequency "
                             f"{0.5 / self.dt:g} Hz of dt = {self.dt} s")
        last = -np.inf
        for i, a in enumerate(self.operator.actions):
            where = f"operator.actions.{i}"
            if not a.t1 > a.t0:
                raise ValueError(f"{where}.t1: got {a.t1} s, allowed after {where}.t0 ({a.t0} s)")
            if a.t0 < last - 1e-12:
                raise ValueError(f"{where}.t0: got {a.t0} s, before the previous action ends at {last} s "
                                 f"(operator.actions.{i - 1}.t1); allowed t0 >= {last}")
            last = a.t1
            if isinstance(a, Push):
                if a.object > len(self.objects):
                    raise ValueError(f"{where}.object: {a.object} but the scenario has {len(self.objects)} objects "
                                     f"(allowed 1..{len(self.objects)})")
                ts = [k[0] for k in a.profile]
                if any(t2 <= t1 for t1, t2 in zip(ts, ts[1:])):
                    raise ValueError(f"{where}.profile: knot times must increase")
        axes = [o.axis for o in self.objects]
        if len(set(axes)) != len(axes):
            raise ValueError("objects: at most one object per axis (the selection matrix is per axis)")
        return self

    @field_validator("objects")
    @classmethod
    def _names(cls, v):
        for i, o in enumerate(v):
            if not o.name:
                o.name = f"object {i + 1}"
        return v

    @model_validator(mode="before")
    @classmethod
    def _finite_everywhere(cls, data):
        bad = list(_non_finite(data))
        if bad:
            raise ValueError("; ".join(
                f"{k}: got {v!r}, allowed a finite number" + (f" in {r}" if (r := _field_range(_loc(k))) else "")
                for k, v in bad))
        return data

    @field_validator("extends")
    @classmethod
    def _safe_extends(cls, v):
        if v and not (v.endswith(".toml") or _SAFE_NAME.match(v)):
            raise ValueError(f"extends: got {v!r}, allowed an embedded preset's name (teleadapt presets) or a "
                             "scenario file ending in .toml")
        return v

    @field_validator("name")
    @classmethod
    def _safe_name(cls, v):
        if not _SAFE_NAME.match(v) or ".." in v:
            raise ValueError(f"name: got {v!r}, allowed 1-100 characters of A-Z a-z 0-9 . _ + - starting with a "
                             "letter or digit (it names the output folder)")
        return v

    @model_validator(mode="after")
    def _check_edges(self):
        _check_bounds(self)
        n_ticks = int(round(self.duration / self.dt))
        if n_ticks < _MIN_TICKS:
            raise ValueError(f"duration: {self.duration} s is {n_ticks} ticks of dt = {self.dt} s; "
                             f"allowed at least {_MIN_TICKS} ticks ({_MIN_TICKS * self.dt:g} s)")
        if "record_every" not in self.model_fields_set:
            # not given: long runs record at a lower rate (docs/scenario.md, "record_every")
            object.__setattr__(self, "record_every", max(1, -(-n_ticks // AUTO_RECORD_ROWS)))
        rows = -(-n_ticks // self.record_every)
        if rows < 2:
            raise ValueError(f"record_every: {self.record_every} records {rows} row of the {n_ticks} ticks; "
                             f"allowed at most {max(1, n_ticks // 2)} (two rows or more)")
        for side in ("leader", "follower"):
            for key in ("q0",):
                if len(getattr(getattr(self, side), key)) != 3:  # pragma: no cover - the schema says 3
                    raise ValueError(f"{side}.{key}: expected 3 values")
        for i, o in enumerate(self.objects):
            if o.name and (len(o.name) > 64 or not o.name.isprintable() or "$" in o.name):
                raise ValueError(f"objects.{i}.name: got {o.name!r}, allowed up to 64 printable characters "
                                 "without '$' (it labels the figures)")
        return self

    # ------------------------------------------------------------------ helpers
    def to_dict(self) -> dict:
        return self.model_dump(mode="json")

    def to_toml(self) -> str:
        """The fully resolved scenario as TOML; loading it gives an equal scenario (``extends`` is
        kept as provenance: every key is given, so the preset it names contributes nothing)."""
        return _to_toml(self.to_dict())

    def override(self, changes: dict) -> "Scenario":
        """A new scenario with ``changes`` (a nested dict, or dotted keys) merged over this one."""
        given = self.model_dump(mode="json", exclude_unset=True)  # what ``extends`` gave is in it already
        return scenario_from_dict(deep_merge(given, _undot(changes)), source="override", resolve_extends=False)


# --------------------------------------------------------------------------------------
# loading
# --------------------------------------------------------------------------------------


def _presets_dir():
    return resources.files("teleadapt") / "scenarios"


def list_presets() -> dict[str, str]:
    """Embedded presets: name -> description."""
    out = {}
    for entry in sorted(_presets_dir().iterdir(), key=lambda e: e.name):
        if entry.name.endswith(".toml"):
            data = tomllib.loads(entry.read_text())
            out[entry.name[:-5]] = data.get("description", "")
    return out


def preset_path(name: str):
    names = list(list_presets())
    p = _presets_dir() / f"{name}.toml"
    if not isinstance(name, str) or not _SAFE_NAME.match(name) or name not in names or not p.is_file():
        close = difflib.get_close_matches(str(name), names, n=1, cutoff=0.5)
        hint = f"; did you mean {close[0]!r}?" if close else ""
        raise ScenarioError(f"unknown preset {name!r}{hint} (available: {', '.join(names)})")
    return p


def deep_merge(base: dict, over: dict) -> dict:
    """``over`` merged into a copy of ``base`` (tables merge, everything else replaces)."""
    out = copy.deepcopy(base)
    for k, v in over.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = deep_merge(out[k], v)
        elif isinstance(v, dict) and isinstance(out.get(k), list) and v and all(str(i).isdigit() for i in v):
            # {"objects": {"0": {...}}}: change single elements of a list ("objects.0.stiffness")
            lst = out[k]
            for i, item in v.items():
                i = int(i)
                if not 0 <= i < len(lst):
                    raise ScenarioError(f"{k}.{i}: no such element ({k} has {len(lst)}, counted from 0)")
                lst[i] = deep_merge(lst[i], item) if isinstance(item, dict) and isinstance(lst[i], dict) else item
        else:
            out[k] = copy.deepcopy(v)
    return out


def _undot(d: dict) -> dict:
    out: dict = {}
    for k, v in d.items():
        parts = k.split(".")
        cur = out
        for p in parts[:-1]:
            cur = cur.setdefault(p, {})
        cur[parts[-1]] = _undot(v) if isinstance(v, dict) else v
    return out


def _field_range(loc: tuple) -> str:
    """The allowed range of the field at ``loc`` (e.g. ``(0, 1]``), from the model's metadata."""
    import annotated_types as at

    model: Any = Scenario
    info = None
    for part in loc:
        if isinstance(part, int) or model is None:
            continue
        fields = getattr(model, "model_fields", {})
        if part not in fields:
            model = None
            continue
        info = fields[part]
        ann = info.annotation
        model = None
        for cand in (ann, *getattr(ann, "__args__", ())):
            for c in (cand, *getattr(cand, "__args__", ())):
                if isinstance(c, type) and issubclass(c, BaseModel):
                    model = c
    if info is None:
        return ""
    lo = hi = None
    lo_open = hi_open = False
    metas = list(info.metadata)
    ann = info.annotation
    for a in (ann, *getattr(ann, "__args__", ())):
        for md in getattr(a, "__metadata__", ()):
            # Field(...) inside Annotated carries its constraints in its own metadata
            metas += list(getattr(md, "metadata", [md]))
    for m in metas:
        if isinstance(m, at.Gt):
            lo, lo_open = m.gt, True
        elif isinstance(m, at.Ge):
            lo, lo_open = m.ge, False
        elif isinstance(m, at.Lt):
            hi, hi_open = m.lt, True
        elif isinstance(m, at.Le):
            hi, hi_open = m.le, False
    if lo is None and hi is None:
        return ""
    left = ("(" if lo_open else "[") + (f"{lo:g}" if lo is not None else "-inf")
    right = (f"{hi:g}" if hi is not None else "inf") + (")" if hi_open else "]")
    if hi is None:
        right = "inf)"
    if lo is None:
        left = "(-inf"
    return f"{left}, {right}"


def _model_at(loc: tuple):
    """The model class of the table at ``loc`` (list indices skipped), or None."""
    model: Any = Scenario
    for part in loc:
        if isinstance(part, int) or (isinstance(part, str) and part.isdigit()):
            continue
        fields = getattr(model, "model_fields", {})
        if part not in fields:
            return None
        ann = fields[part].annotation
        model = None
        stack = [ann]
        while stack:
            c = stack.pop()
            if isinstance(c, type) and issubclass(c, BaseModel):
                model = c
                break
            stack.extend(getattr(c, "__args__", ()))
        if model is None:
            return None
    return model


def _known_keys(loc: tuple) -> list[str]:
    model = _model_at(loc)
    if model is None and loc and loc[-1] in ("move", "push"):
        model = Move if loc[-1] == "move" else Push
    if model is None and "actions" in loc:
        return sorted(set(Move.model_fields) | set(Push.model_fields))
    return list(getattr(model, "model_fields", {}))


def _format_error(e: ValidationError, source: str) -> str:
    lines = [f"{source}: invalid scenario"]
    errors = e.errors()
    range_locs = {tuple(x for x in err["loc"][:3]) for err in errors
                  if err["type"] in ("greater_than", "greater_than_equal", "less_than", "less_than_equal")}
    seen = set()
    for err in errors:
        # a number-or-list field reports both branches; the range is the useful one
        if err["type"] == "list_type" and tuple(err["loc"][:3]) in range_locs:
            continue
        # drop pydantic's internal location parts (union branches, constrained types)
        parts = [x for x in err["loc"] if not (isinstance(x, str) and (x in ("move", "push") or "[" in x
                                                                        or "-" in x or "function" in x))]
        loc = ".".join(str(x) for x in parts)
        msg = err["msg"]
        rng = _field_range(tuple(parts)) if err["type"] in (
            "greater_than", "greater_than_equal", "less_than", "less_than_equal") else ""
        extra = f" (allowed range {rng})" if rng else ""
        if err["type"] == "extra_forbidden":
            known = _known_keys(tuple(parts[:-1]))
            close = difflib.get_close_matches(str(parts[-1]), known, n=1, cutoff=0.6) if parts else []
            hint = f"did you mean {close[0]!r}? " if close else ""
            where = ".".join(str(x) for x in parts[:-1]) or "the top level"
            lines.append(f"  {loc}: unknown key; {hint}(allowed at {where}: {', '.join(known)})")
            continue
        msg = msg.removeprefix("Value error, ")
        got = err.get("input")
        gots = "" if isinstance(got, (dict, list)) or got is None else f", got {got!r}"
        if ", got " in msg or msg.startswith("got "):
            gots = ""
        if parts and (msg.startswith(f"{parts[-1]}:") or msg.startswith(f"{parts[-1]}.")):
            # the check names its own key: attach it to the parent's location
            parent = ".".join(str(x) for x in parts[:-1])
            line = f"  {parent + '.' if parent else ''}{msg}{extra}{gots}"
        elif loc and re.match(r"^[a-z_][a-z_0-9.]*[ :]", msg):
            # a cross-field check names its own key: attach it to the location
            line = f"  {loc}.{msg}{extra}{gots}"
        else:
            line = f"  {loc + ': ' if loc else ''}{msg}{extra}{gots}"
        if line not in seen:
            seen.add(line)
            lines.append(line)
    return "\n".join(lines)


def _resolve_extends(data: dict, source: str, depth: int = 0, base_dir: Path | None = None) -> dict:
    """Merge ``data`` over what its ``extends`` names: an embedded preset (a name, see
    ``teleadapt presets``) or a scenario file whose name ends in ``.toml`` (relative to the
    extending file's folder). Nothing else is read."""
    base_name = data.get("extends") if isinstance(data, dict) else None
    if not base_name:
        return data
    if not isinstance(base_name, str):
        raise ScenarioError(f"{source}: extends: got {base_name!r}, allowed a preset name or a .toml file")
    if depth > 8:
        raise ScenarioError(f"{source}: extends: chain deeper than 8 (a loop?)")
    if base_name.endswith(".toml"):
        path = Path(base_name)
        if not path.is_absolute():
            path = (base_dir or Path.cwd()) / path
        base = _read_toml(path, f"{source}: extends")
        base_source, next_dir = str(path), path.parent
    else:
        try:
            base = tomllib.loads(preset_path(base_name).read_text())
        except ScenarioError as e:
            raise ScenarioError(f"{source}: extends: {e}; a file must be named with its .toml suffix") from None
        base_source, next_dir = base_name, None
    base = _resolve_extends(base, base_source, depth + 1, next_dir)
    merged = deep_merge(base, {k: v for k, v in data.items()})
    return merged


def scenario_from_dict(data: dict, *, source: str = "<dict>", base_dir: Path | None = None,
                       resolve_extends: bool = True) -> Scenario:
    """Validate a nested dict (TOML's shape) into a :class:`Scenario`.

    Besides the schema: finite numbers, the builder's ranges, reachable objects and
    targets, and the memory the run will need (docs/reliability.md).
    """
    if not isinstance(data, dict):
        raise ScenarioError(f"{source}: expected a table of keys, got {type(data).__name__}")
    if resolve_extends:
        data = _resolve_extends(data, source, base_dir=base_dir)
    try:
        sc = Scenario.model_validate(data)
    except ValidationError as e:
        raise ScenarioError(_format_error(e, source)) from None
    check_reachability(sc, source=source)
    check_resources(sc, source=source)
    return sc


def _read_toml(p: Path, source: str) -> dict:
    """A TOML file as a dict; every way it can fail is a :class:`ScenarioError`."""
    try:
        raw = p.read_bytes()
    except FileNotFoundError:
        raise ScenarioError(f"{source}: {p}: no such scenario file") from None
    except IsADirectoryError:
        raise ScenarioError(f"{source}: {p}: is a folder, expected a scenario .toml file") from None
    except OSError as e:
        raise ScenarioError(f"{source}: {p}: cannot be read ({e.strerror or e})") from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as e:
        line = raw[:e.start].count(b"\n") + 1
        raise ScenarioError(f"{source}: {p}: not UTF-8 text (byte {raw[e.start]:#04x} at line {line}); "
                            "save the file as UTF-8") from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ScenarioError(f"{source}: {p}: not valid TOML: {e}") from None


def load_scenario(name_or_path: str | Path) -> Scenario:
    """A preset by name (``teleadapt presets``) or a TOML file path."""
    p = Path(name_or_path)
    if p.suffix == ".toml" or p.exists():
        data = _read_toml(p, "scenario")
        return scenario_from_dict(data, source=str(p), base_dir=p.parent)
    data = tomllib.loads(preset_path(str(name_or_path)).read_text())
    return scenario_from_dict(data, source=f"preset {name_or_path}")


def check_reachability(sc: Scenario, *, source: str = "<scenario>") -> None:
    """Start postures inside the joint ranges; move targets inside both workspaces."""
    from teleadapt.robots import omni, puma560
    from teleadapt.workspace import Mapping

    leader, follower = omni(), puma560().locked(3)
    if not leader.within_limits(sc.leader.q0):
        raise ScenarioError(f"{source}: leader.q0 {sc.leader.q0} lies outside the Omni's joint ranges "
                            f"{np.round(leader.qlim, 3).tolist()} (and q3 - q2 in [-0.81, 1.25] rad)")
    if not follower.within_limits(sc.follower.q0):
        raise ScenarioError(f"{source}: follower.q0 {sc.follower.q0} lies outside the PUMA560's table 1 ranges "
                            f"{np.round(np.degrees(follower.qlim), 1).tolist()} deg")
    check_objects_reachable(sc, follower, source=source)
    m = Mapping(scale=sc.mapping.scale, translation=sc.mapping.translation, delta=sc.mapping.delta)
    for i, a in enumerate(sc.operator.actions):
        if isinstance(a, Move):
            p = np.asarray(a.target, float)
            rf = follower.ikine(p, follower.qlim.mean(axis=1), report=True)
            rl = leader.ikine(m.inverse(p), np.array([0.0, 0.5, 0.9]), report=True)
            bad = [name for name, r in (("the PUMA560's", rf), ("the Omni's (mapped back by eq. 9)", rl)) if not r.ok]
            if bad:
                raise ScenarioError(
                    f"{source}: operator.actions.{i}.target: got {a.target} m, it lies outside {' and '.join(bad)} "
                    "workspace; choose a point both arms reach (teleadapt workspace shows them)")


# --------------------------------------------------------------------------------------
# edge checks beyond the schema (issue 10): docs/reliability.md lists them
# --------------------------------------------------------------------------------------

#: the only keys where ``inf`` means something ("no bound")
_INF_OK = {"estimator.p_max"}
_SAFE_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._+-]{0,99}$")
_MIN_TICKS = 10
#: Records kept when ``record_every`` is not given: a longer run records every
#: ``ceil(ticks / AUTO_RECORD_ROWS)``-th tick (360 000 rows: 6 min at 1 kHz, 0.42 GB).
AUTO_RECORD_ROWS = 360_000
#: Peak bytes per recorded value: the record, the trace's copy and metrics' work arrays.
_BYTES_PER_VALUE = 8 * 2.5

# bounds that the builder (teleadapt.blocks) or the physics need beyond a field's own:
# dotted key (a "*" matches leader and follower) -> (lo, hi, lo_open, why)
_BOUNDS: dict[str, tuple[float, float, bool, str]] = {
    "filter.order": (3, 8, False, "the Butterworth of blocks/filters.py supports orders 3 to 8"),
    "filter.cutoff_hz": (0.1, 1000.0, False, "below 0.1 Hz the filter's time constant exceeds a second"),
    "estimator.gate_min_updates": (1, 1e12, False, "as blocks/estimator.py accepts"),
    "estimator.gate_k_min": (0.0, 1e9, False, "as blocks/estimator.py accepts (N/m)"),
    "estimator.gate_max_residual": (0.0, 1e3, True, "as blocks/estimator.py accepts"),
    "estimator.gate_close_residual": (0.0, 1e3, True, "as blocks/estimator.py accepts"),
    "estimator.gate_max_k_std": (0.0, 1e3, True, "as blocks/estimator.py accepts"),
    "*.compensator.velocity_range": (0.0, 1e4, True, "rad/s"),
    "*.compensator.accel_range": (0.0, 1e6, True, "rad/s^2"),
    "*.compensator.force_range": (0.0, 1e5, True, "N"),
    "*.compensator.kp": (0.0, 1e3, False, "output gain; measured: 1e4 diverges"),
    "*.compensator.ki": (0.0, 1e3, False, "output gain"),
    # plant friction the integrator resolves at dt = 1 ms (measured: the Omni diverges at
    # 4000 N m s/rad, the PUMA560 at 1e4)
    "leader.perturbation.viscous": (0.0, 1.0, False, "N m s/rad; the Omni's motors give about 0.1 N m"),
    "leader.perturbation.coulomb": (0.0, 10.0, False, "N m"),
    "follower.perturbation.viscous": (0.0, 100.0, False, "N m s/rad"),
    "follower.perturbation.coulomb": (0.0, 1000.0, False, "N m"),
    "*.stops.stiffness": (0.0, 1e7, False, "N m/rad"),
    "*.stops.damping": (0.0, 1e5, False, "N m s/rad"),
    "operator.kh": (0.0, 1e5, False, "N/m; measured: 1e6 makes the leader diverge"),
    "operator.bh": (0.0, 100.0, False, "N s/m; measured: 1000 makes the leader diverge"),
    "seed": (0, 2**63 - 1, False, "a 64-bit seed"),
    "record_every": (1, 1e9, False, "ticks"),
    "objects.*.lateral": (-10.0, 10.0, False, "m, as the object's rest"),
    "mapping.translation": (-10.0, 10.0, False, "m"),
    "mapping.scale": (0.0, 1e3, True, "a factor"),
    "sensor.bias": (-100.0, 100.0, False, "N"),
    "sensor.drift": (-10.0, 10.0, False, "N/s"),
    "safety.follower_torque_max": (0.0, 1e5, False, "N m (0: none)"),
    "safety.leader_torque_max": (0.0, 1e3, False, "N m (0: none)"),
}
# discrete-time stability of the joint PID at the control period: K_p dt^2, K_v dt at most
# 0.1 and K_i dt^3 at most 0.01 (the paper: 8e-4 and 0.04 on the follower at dt = 1 ms;
# measured: the leader diverges at K_p dt^2 = 0.4 or K_v dt = 0.5)
_GAIN_DT_POWER = {"kp": (2, 0.1), "kv": (1, 0.1), "ki": (3, 0.01)}


def _loc(dotted: str) -> tuple:
    return tuple(int(x) if x.isdigit() else x for x in dotted.split("."))


def _non_finite(data, prefix: str = ""):
    """(dotted key, value) of every NaN or infinite number in a nested dict/list."""
    if isinstance(data, dict):
        for k, v in data.items():
            yield from _non_finite(v, f"{prefix}{k}.")
    elif isinstance(data, (list, tuple)):
        for i, v in enumerate(data):
            yield from _non_finite(v, f"{prefix}{i}.")
    elif isinstance(data, float) and not math.isfinite(data):
        if not (data == math.inf and prefix[:-1] in _INF_OK):
            yield prefix[:-1], data


def _values(v) -> list:
    if isinstance(v, dict):
        return [x for val in v.values() for x in _values(val)]
    if isinstance(v, (list, tuple)):
        return [x for val in v for x in _values(val)]
    return [v]


def _bound_keys(sc: "Scenario"):
    d = sc.to_dict()
    for pattern, spec in _BOUNDS.items():
        parts = pattern.split(".")
        heads = ["leader", "follower"] if parts[0] == "*" else [parts[0]]
        for head in heads:
            if parts[1:2] == ["*"]:
                for i, item in enumerate(d.get(head, [])):
                    val = item
                    for p in parts[2:]:
                        val = val.get(p, {}) if isinstance(val, dict) else {}
                    yield f"{head}.{i}.{'.'.join(parts[2:])}", val, spec
                continue
            val = d.get(head)
            for p in parts[1:]:
                val = val.get(p) if isinstance(val, dict) else None
            yield ".".join([head, *parts[1:]]), val, spec


def _check_bounds(sc: "Scenario") -> None:
    for key, val, (lo, hi, lo_open, why) in _bound_keys(sc):
        for x in _values(val):
            if not isinstance(x, (int, float)) or isinstance(x, bool):
                continue
            if not ((x > lo if lo_open else x >= lo) and x <= hi):
                raise ValueError(f"{key}: got {val!r}, allowed {'(' if lo_open else '['}{lo:g}, {hi:g}] ({why})")
    for side in ("leader", "follower"):
        g = getattr(sc, side).gains
        for k, (pw, c) in _GAIN_DT_POWER.items():
            lim = c / sc.dt ** pw
            v = getattr(g, k)
            if max(_values(v)) > lim:
                raise ValueError(f"{side}.gains.{k}: got {v!r}, allowed [0, {lim:g}] at dt = {sc.dt:g} s "
                                 f"(K dt^{pw} <= {c:g} keeps the discrete joint loop stable)")


def available_memory_bytes() -> int | None:
    """Memory this process may still use: MemAvailable, capped by a cgroup limit; None if unknown."""
    avail = None
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    avail = int(line.split()[1]) * 1024
    except (OSError, ValueError):
        try:
            avail = os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
        except (ValueError, OSError, AttributeError):
            avail = None
    try:
        lim = open("/sys/fs/cgroup/memory.max").read().strip()
        cur = int(open("/sys/fs/cgroup/memory.current").read().strip())
        if lim != "max":
            room = int(lim) - cur
            avail = room if avail is None else min(avail, room)
    except (OSError, ValueError):
        pass
    return avail


def _record_columns() -> int:
    try:
        from teleadapt.loop import N_REC
    except Exception:  # noqa: BLE001 - an estimate is enough here
        return 160
    return int(N_REC)


def run_memory_bytes(sc: "Scenario") -> int:
    """Peak memory a run of ``sc`` needs for its record, trace and metrics (estimate), bytes."""
    n_ticks = int(round(sc.duration / sc.dt))
    rows = -(-n_ticks // sc.record_every)
    return int(rows * _record_columns() * _BYTES_PER_VALUE)


def _gib(n: float) -> str:
    return f"{n / 2**30:.3g} GiB"


def check_resources(sc: "Scenario", *, source: str = "<scenario>") -> None:
    """Refuse a run whose record would not fit in the memory available now."""
    need = run_memory_bytes(sc)
    have = available_memory_bytes()
    if have is not None and need > 0.8 * have:
        n_ticks = int(round(sc.duration / sc.dt))
        every = -(-int(need * sc.record_every) // int(0.5 * have))
        raise ScenarioError(
            f"{source}: duration: {sc.duration:g} s recorded every {sc.record_every} tick(s) needs about "
            f"{_gib(need)} of memory, {_gib(have)} is available; allowed record_every >= {max(every, 1)} "
            f"(or a duration below {sc.duration * 0.8 * have / need:.4g} s) for {n_ticks} ticks")


def _reach_grid(lo: float, hi: float, n: int = 17) -> np.ndarray:
    return np.linspace(lo, hi, n)


def check_objects_reachable(sc: "Scenario", follower, *, source: str = "<scenario>") -> None:
    """Each object's surface must have a point the follower reaches (PUMA560, wrist locked)."""
    tool = np.asarray(follower.tool, float)[:3, 3]
    reach = float(np.sum(np.abs(follower.a)) + np.sum(np.abs(follower.d)) + np.linalg.norm(tool)) + 0.05
    for i, o in enumerate(sc.objects):
        ax = _AXES[o.axis]
        others = [a for a in (0, 1, 2) if a != ax]
        ranges = []
        for a in others:
            lo, hi = o.lateral.get("xyz"[a], [-reach, reach])
            ranges.append(_reach_grid(max(lo, -reach), min(hi, reach)) if max(lo, -reach) < min(hi, reach) else [])
        ok = False
        if abs(o.rest) <= reach and len(ranges[0]) and len(ranges[1]):
            uu, vv = np.meshgrid(ranges[0], ranges[1], indexing="ij")
            pts = np.zeros((uu.size, 3))
            pts[:, ax], pts[:, others[0]], pts[:, others[1]] = o.rest, uu.ravel(), vv.ravel()
            r = np.linalg.norm(pts - [0.0, 0.0, 0.0], axis=1)
            # nearest the middle of the reach first: most surfaces are found at the first point
            for p in pts[np.argsort(np.abs(r - 0.6 * reach))]:
                if np.linalg.norm(p) <= reach and follower.ikine(p, report=True).ok:
                    ok = True
                    break
        if not ok:
            raise ScenarioError(
                f"{source}: objects.{i}.rest: got {o.rest} m on axis {o.axis}, but no point of that surface "
                f"(within its lateral extent) is reachable by the PUMA560 (first 3 joints, reach about "
                f"{reach - 0.05:.2f} m); allowed a surface the follower reaches (teleadapt workspace shows it)")


# --------------------------------------------------------------------------------------
# TOML writing (for traces and reports; tomllib only reads)
# --------------------------------------------------------------------------------------


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(float(v)) if isinstance(v, float) else str(v)
    if isinstance(v, str):
        return json.dumps(v, ensure_ascii=False)
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{k} = {_toml_value(x)}" for k, x in v.items()) + " }"
    if v is None:
        return '""'
    raise TypeError(type(v))


def _to_toml(d: dict, prefix: str = "") -> str:
    lines, tables, arrays = [], [], []
    for k, v in d.items():
        if v is None:
            continue
        if isinstance(v, dict) and k != "lateral":
            tables.append((k, v))
        elif isinstance(v, list) and v and all(isinstance(x, dict) for x in v):
            arrays.append((k, v))
        else:
            lines.append(f"{k} = {_toml_value(v)}")
    out = "\n".join(lines)
    for k, v in tables:
        name = f"{prefix}{k}"
        out += f"\n\n[{name}]\n" + _to_toml(v, name + ".")
    for k, items in arrays:
        name = f"{prefix}{k}"
        for it in items:
            out += f"\n\n[[{name}]]\n" + _to_toml(it, name + ".")
    return out.strip() + "\n"
