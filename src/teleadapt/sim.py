"""From a scenario to a trace: build the models, pack the loop, run it.

>>> from teleadapt.scenario import load_scenario
>>> from teleadapt.sim import simulate
>>> trace = simulate(load_scenario("paper-ideal-object1"))
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace

import numpy as np

from teleadapt import __version__
from teleadapt._threads import blas_one_thread
from teleadapt.blocks import compensator as nnc
from teleadapt.blocks.admittance import admittance, admittance_state
from teleadapt.blocks.environment import environment
from teleadapt.blocks.estimator import estimator_state, wrls
from teleadapt.blocks.filters import butterworth, butterworth_state, limiter
from teleadapt.blocks.operator import operator_params, operator_state
from teleadapt.blocks.selection import selection_params
from teleadapt.blocks.channel import channel
from teleadapt.blocks.passivity import passivity_params
from teleadapt.blocks.mapping import mapping_params
from teleadapt.blocks.reference import ReferenceParams
from teleadapt.blocks.sensor import sensor_params, sensor_state
from teleadapt.blocks.side import SideParams
from teleadapt.loop import CHANNELS, N_REC, GuardParams, LoopParams, LoopState, advance, channel_index, make_state
from teleadapt.robots import DHArm, omni, puma560
from teleadapt.robots.ik import IK_OMNI, IK_PUMA3
from teleadapt.scenario import Move, Scenario
from teleadapt.trace import Trace
from teleadapt.workspace import Mapping

__all__ = ["Built", "build", "simulate", "models", "run_built", "records_to_trace", "nn_seed"]


def _vec3(x) -> np.ndarray:
    return np.broadcast_to(np.asarray(x, float), (3,)).copy()


def _perturbed(arm: DHArm, p) -> DHArm:
    """The plant: the nominal arm plus what the controller does not know."""
    if p.mass_scale != 1.0:
        arm = replace(arm, m=arm.m * p.mass_scale, inertia_com=arm.inertia_com * p.mass_scale)
    if p.payload_kg > 0:
        arm = arm.payload(p.payload_kg)
    v, c = _vec3(p.viscous), _vec3(p.coulomb)
    if np.any(v > 0) or np.any(c > 0):
        arm = arm.with_friction(v, c, smoothing=p.friction_smoothing)
    return arm


def models(sc: Scenario) -> dict[str, DHArm]:
    """The four arm models of a scenario: leader and follower, plant and nominal."""
    l_nom = omni(motor_inertia=sc.leader.motor_inertia)
    f_nom = puma560(motor_inertia=sc.follower.motor_inertia).locked(3)
    return {
        "leader_nominal": l_nom,
        "leader_plant": _perturbed(l_nom, sc.leader.perturbation),
        "follower_nominal": f_nom,
        "follower_plant": _perturbed(f_nom, sc.follower.perturbation),
    }


def mapping_of(sc: Scenario) -> Mapping:
    return Mapping(scale=sc.mapping.scale, translation=sc.mapping.translation, delta=sc.mapping.delta)


def _nn(cfg, arm: DHArm, side: str, dt: float, seed: int):
    """Compensator parameters and state; inputs scaled to [-1, 1] over physical ranges."""
    qlo, qhi = arm.qlim[:, 0], arm.qlim[:, 1]
    vr, ar, fr = cfg.velocity_range, cfg.accel_range, cfg.force_range
    if side == "leader":  # q_l, qd_l, qdd_l, F_h (eq. 15)
        lo = np.concatenate([qlo, -vr * np.ones(3), -ar * np.ones(3), -fr * np.ones(3)])
        hi = np.concatenate([qhi, vr * np.ones(3), ar * np.ones(3), fr * np.ones(3)])
    else:  # q_f, qd_f, q_target, F_e (eq. 33)
        lo = np.concatenate([qlo, -vr * np.ones(3), qlo, -fr * np.ones(3)])
        hi = np.concatenate([qhi, vr * np.ones(3), qhi, fr * np.ones(3)])
    offset, scale = nnc.scaling_from_ranges(lo, hi)
    p = nnc.compensator_params(
        n_hidden=cfg.hidden, eta=cfg.eta, mu=cfg.mu, offset=offset, scale=scale, input_limit=cfg.input_limit,
        k_p=_vec3(cfg.kp), k_i=_vec3(cfg.ki), error=cfg.error, integral=cfg.integral, dt=dt,
        enabled=cfg.enabled,
    )
    s = nnc.compensator_state(p, seed, init_scale=cfg.init_scale, output_init_scale=cfg.output_init_scale)
    return p, s


@dataclass
class Built:
    """A scenario packed for the compiled loop."""

    scenario: Scenario
    params: LoopParams
    state: LoopState
    n_ticks: int
    models: dict
    mapping: Mapping


def _side(sc_side, nom: DHArm, plant: DHArm, nn_p, *, accel_ff: bool, nn_target_in: int) -> SideParams:
    """Pack one side (leader or follower) for :mod:`teleadapt.blocks.side`."""
    qlim, coupled, coupled_lim = nom.limits
    if nom.ik_kind not in (IK_PUMA3, IK_OMNI):
        raise ValueError(f"the loop needs an arm with an analytic inverse kinematics (ik_kind {IK_PUMA3} or {IK_OMNI}), "
                         f"got ik_kind {nom.ik_kind}")
    return SideParams(
        plant=plant.chain, nominal=nom.chain, plant_is_nominal=plant is nom, ik_kind=nom.ik_kind,
        ik_params=nom.ik_params, qlim=qlim, coupled=coupled, coupled_lim=coupled_lim,
        kp=_vec3(sc_side.gains.kp), kv=_vec3(sc_side.gains.kv), ki=_vec3(sc_side.gains.ki),
        accel_ff=bool(accel_ff), phi_edd=1.0 if sc_side.compensator.training == "printed" else 0.0,
        nn_target_in=int(nn_target_in), det_min=float(sc_side.ik.det_min), lam_max=float(sc_side.ik.damping_max),
        stop_k=float(sc_side.stops.stiffness), stop_b=float(sc_side.stops.damping), nn=nn_p, external=False,
    )


def _channel(sc: Scenario, direction: str):
    """One direction of the channel: its own keys, ``channel.delay_s`` where its delay is unset."""
    c = getattr(sc.channel, direction)
    f, b = sc.channel.delays()
    return channel(f if direction == "forward" else b, sc.dt, jitter_s=c.jitter_s, loss=c.loss, burst=c.burst,
                   key=f"channel.{direction}")


def build(sc: Scenario) -> Built:
    """Pack a validated scenario into loop parameters and a fresh state."""
    dt = sc.dt
    mods = models(sc)
    l_nom, l_pl, f_nom, f_pl = mods["leader_nominal"], mods["leader_plant"], mods["follower_nominal"], mods["follower_plant"]
    mp = mapping_of(sc)
    objs = [dict(axis="xyz".index(o.axis), normal=o.normal, rest=o.rest, stiffness=o.stiffness,
                 damping=o.damping, lateral={"xyz".index(k): tuple(v) for k, v in o.lateral.items()},
                 name=o.name) for o in sc.objects]
    env = environment(objs)
    # operator: start where the leader is; targets and normals mapped back to the leader frame
    ql0 = np.asarray(sc.leader.q0, float)
    qf0 = np.asarray(sc.follower.q0, float)
    x0 = l_nom.fkine(ql0)
    actions = []
    for a in sc.operator.actions:
        if isinstance(a, Move):
            actions.append(dict(kind="move", t0=a.t0, t1=a.t1, target=mp.inverse(np.asarray(a.target, float))))
        else:
            o = sc.objects[a.object - 1]
            nf = np.zeros(3)
            nf["xyz".index(o.axis)] = o.normal
            nl = mp.inverse_rate(nf)
            actions.append(dict(kind="push", t0=a.t0, t1=a.t1, normal=nl / np.linalg.norm(nl), profile=a.profile))
    op = operator_params(kh=sc.operator.kh, bh=sc.operator.bh, actions=actions, x0=x0,
                         gain=sc.operator.gain, vmax=sc.operator.vmax,
                         approach_speed=sc.operator.approach_speed, touch_force=sc.operator.touch_force,
                         response_time=sc.operator.response_time)
    e = sc.estimator
    est = wrls(forgetting=e.forgetting, p0=e.p0, k_prior=e.k_prior, b_prior=e.b_prior,
               position_scale=e.position_scale, velocity_scale=e.velocity_scale,
               force_threshold=e.force_threshold, p_max=e.p_max, gate_min_updates=e.gate_min_updates,
               gate_min_range=e.gate_min_range, gate_k_min=e.gate_k_min, gate_max_residual=e.gate_max_residual,
               gate_close_residual=e.gate_close_residual, gate_max_k_std=e.gate_max_k_std,
               gate_relaxed_k_std=e.gate_relaxed_k_std, gate_relax_updates=round(e.gate_relax_after / sc.dt),
               residual_window=e.residual_window, residual_force_floor=e.residual_force_floor,
               auto_reset_after=e.auto_reset_after if e.auto_reset_after > 0 else np.inf,
               gate_min_force_range=e.gate_min_force_range,
               offset_walk=(sc.dt / e.offset_memory) ** 2 if e.offset_memory > 0 else 0.0,
               update_inside=e.update_inside, retouch_prior=e.retouch_prior,
               gate_relax_ramp_updates=round(e.gate_relax_ramp / sc.dt),
               drift_dt=sc.dt if e.drift_rate_std > 0 and e.offset_memory > 0 else 0.0,
               drift_std=e.drift_rate_std)
    with blas_one_thread():  # OpenBLAS threads hang in expm's solve (teleadapt._threads)
        bw = butterworth(sc.filter.order, sc.filter.cutoff_hz, dt, method=sc.filter.method)
    lim = limiter(sc.limiter.x_max, sc.limiter.v_max)
    sel = selection_params(enter_force=sc.selection.enter_force, leave_force=sc.selection.leave_force,
                           learn_rate=sc.selection.learn_rate, exit_margin=sc.selection.exit_margin,
                           transfer_speed=sc.selection.transfer_speed, debounce=sc.selection.debounce,
                           noise_k=sc.selection.noise_k, noise_window=sc.selection.noise_window,
                           press_entry=sc.selection.press_entry, release_pull=sc.selection.release_pull,
                           max_force=sc.safety.max_force if sc.safety.max_force > 0 else np.inf,
                           safety_rate=sc.safety.rate, safety_k_floor=sc.safety.k_floor,
                           safety_speed=sc.safety.speed,
                           jerk_max=sc.safety.accel_jerk_max if sc.safety.accel_jerk_max > 0 else np.inf,
                           push_factor=sc.safety.push_factor, push_offset=sc.safety.push_offset,
                           approach_speed_max=sc.safety.approach_speed_max if sc.safety.approach_speed_max > 0
                           else np.inf, approach_zone=sc.safety.approach_zone,
                           landing_force=sc.safety.landing_force, landing_decel=sc.safety.landing_decel,
                           landing_time=servo_stop_time(sc.follower.gains.kp, sc.follower.gains.kv),
                           force_gain=sc.safety.force_gain, force_rate=sc.safety.force_rate,
                           force_damping=sc.safety.force_damping,
                           lead_margin=sc.safety.lead_margin if sc.safety.lead_margin > 0 else np.inf,
                           probe_noise_k=sc.selection.probe_noise_k, probe_force_min=sc.selection.probe_force_min,
                           probe_after=sc.selection.probe_after, probe_hz=sc.selection.probe_hz,
                           probe_speed_max=sc.selection.probe_speed_max)
    normal = np.zeros(3)
    has_object = np.zeros(3, np.bool_)
    for j in range(env.axis.shape[0]):
        ax = int(env.axis[j])
        if has_object[ax]:
            raise ValueError(f"objects: two objects act on axis {'xyz'[ax]}; the selection matrix needs one per axis")
        has_object[ax] = True
        normal[ax] = env.normal[j]
    ref = ReferenceParams(est=est, adm=admittance(dt), bw=bw, lim=lim, sel=sel, normal=normal, has_object=has_object,
                          transfer_min_time=float(sc.selection.transfer_min_time))
    nl_p, nl_s = _nn(sc.leader.compensator, l_nom, "leader", dt, nn_seed(sc.seed, "leader"))
    nf_p, nf_s = _nn(sc.follower.compensator, f_nom, "follower", dt, nn_seed(sc.seed, "follower"))
    P = LoopParams(
        dt=dt, substeps=sc.substeps,
        # eq. 11 fed forward on the leader would close an algebraic loop with eq. 29 (docs/deviations.md)
        leader=_side(sc.leader, l_nom, l_pl, nl_p, accel_ff=sc.leader.accel_feedforward, nn_target_in=0),
        follower=_side(sc.follower, f_nom, f_pl, nf_p, accel_ff=True, nn_target_in=1),
        op=op, external_intent=False,
        mapping=mapping_params(mp, sc.mapping.force_scale),
        fwd=_channel(sc, "forward"), bwd=_channel(sc, "backward"),
        env=env, sensor=sensor_params(sc.sensor.noise_std, bias=sc.sensor.bias, drift=sc.sensor.drift,
                                      tare=sc.sensor.tare, tare_time=sc.sensor.tare_time, tare_tau=sc.sensor.tare_tau,
                                      tare_band=sc.sensor.tare_band, tare_still_speed=sc.sensor.tare_still_speed,
                                      dt=dt), ref=ref,
        guard=GuardParams(max_joint_angle=float(sc.guard.max_joint_angle),
                          max_joint_speed=float(sc.guard.max_joint_speed)),
        tau_max_l=_torque_limit(sc.safety.leader_torque_max), tau_max_f=_torque_limit(sc.safety.follower_torque_max),
        force_max_l=float(sc.safety.leader_force_max) if sc.safety.leader_force_max > 0 else np.inf,
        force_cont_l=float(sc.safety.leader_force_continuous) if sc.safety.leader_force_continuous > 0 else np.inf,
        heat_c_l=min(1.0, dt / float(sc.safety.leader_heat_tau_s)),
        pc=passivity_params(sc.channel.passivity, sc.channel.tdpa_damping_ratio, sc.channel.tdpa_local_share,
                              sc.channel.tdpa_controller, sc.channel.tdpa_drift_s, sc.channel.tdpa_ports),
    )
    X_r0 = f_nom.fkine(qf0)
    state = make_state(P, ql0=ql0, qf0=qf0, op_state=operator_state(op), est_state=estimator_state(est, 0.0),
                       bw_state=butterworth_state(bw), adm_state=admittance_state(), nn_l=nl_s, nn_f=nf_s,
                       sensor_state=sensor_state(sc.seed), X_r0=X_r0, seed=sc.seed)
    n_ticks = int(round(sc.duration / dt))
    return Built(sc, P, state, n_ticks, mods, mp)


def servo_stop_time(kp, kv) -> float:
    """The follower servo's stopping distance per unit speed, s: the peak of the error
    ``e`` of ``e'' + kv e' + kp e = 0`` from ``e = 0, e' = 1`` (its reference stopping
    dead while the follower moves at 1 m/s), the largest over the joints."""
    worst = 0.0
    for p, v in zip(np.broadcast_to(np.asarray(kp, float), 3), np.broadcast_to(np.asarray(kv, float), 3)):
        if p <= 0.0:
            return np.inf
        w = np.sqrt(p)
        z = v / (2.0 * w)
        if z < 1.0:
            wd = w * np.sqrt(1.0 - z * z)
            tp = np.arctan2(wd, z * w) / wd
            peak = np.exp(-z * w * tp) * np.sin(wd * tp) / wd
        elif z == 1.0:
            peak = 1.0 / (w * np.e)
        else:
            r1, r2 = -z * w + w * np.sqrt(z * z - 1.0), -z * w - w * np.sqrt(z * z - 1.0)
            tp = np.log(r2 / r1) / (r1 - r2)
            peak = (np.exp(r1 * tp) - np.exp(r2 * tp)) / (r1 - r2)
        worst = max(worst, float(peak))
    return worst


def _torque_limit(v) -> np.ndarray:
    """Scenario torque limit (0: none) -> per-joint bound, N m (inf: none)."""
    a = _vec3(v)
    return np.where(a > 0, a, np.inf)


def nn_seed(seed: int, side: str) -> int:
    """Seed of a side's compensator weights: ``2 seed + 1`` (leader), ``2 seed + 2`` (follower)."""
    return 2 * int(seed) + (1 if side == "leader" else 2)


def records_to_trace(rec: np.ndarray, *, scenario: dict, meta: dict) -> Trace:
    """Record rows written by :func:`teleadapt.loop.advance` -> a :class:`Trace` (time first)."""
    idx = channel_index()
    signals, units, desc = {}, {}, {}
    for name, w, unit, d in CHANNELS:
        col = rec[:, idx[name]]
        signals[name] = col[:, 0].copy() if w == 1 else col.copy()
        units[name] = unit
        desc[name] = d
    order = ["t"] + [k for k in signals if k != "t"]
    return Trace({k: signals[k] for k in order}, units, desc, scenario, meta)


def run_built(b: Built, *, progress=None, chunk: int = 20_000) -> Trace:
    """Run a built scenario to its end and return the trace.

    ``progress(done_ticks, total_ticks)`` is called between compiled chunks if given.
    """
    every = b.scenario.record_every
    n_rows = (b.n_ticks + every - 1) // every
    rec = np.full((n_rows, N_REC), np.nan)
    pos = 0
    done = 0
    wall = 0.0
    advance(b.params, b.state, rec, 0, every, 0)  # compile or load from cache, untimed
    while done < b.n_ticks:
        n = min(chunk, b.n_ticks - done)
        t0 = time.perf_counter()
        pos = advance(b.params, b.state, rec, n, every, pos)
        wall += time.perf_counter() - t0
        done += n
        if progress is not None:
            progress(done, b.n_ticks)
        if b.state.flags[0]:
            break
    rec = rec[:pos]
    meta = {
        "ticks": int(b.state.tick[0]),
        "loop_wall_s": wall,
        "ticks_per_s": int(b.state.tick[0]) / wall if wall > 0 else float("nan"),
        "stopped_nonfinite": bool(b.state.flags[0]),
        "teleadapt": __version__,
        "dt": b.scenario.dt,
        "record_every": every,
    }
    return records_to_trace(rec, scenario=b.scenario.to_dict(), meta=meta)


def simulate(sc: Scenario, *, progress=None) -> Trace:
    """Build and run a scenario; the loop's compilation (first call only) is not timed."""
    b = build(sc)
    return run_built(b, progress=progress)
