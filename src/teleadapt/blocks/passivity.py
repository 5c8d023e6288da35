"""Time-domain passivity layer on the channel's network (Ryu, Kwon, Hannaford 2004; Artigas,
Ryu, Preusche, Hirzinger 2011: the time-domain passivity network; Artigas, Ryu, Preusche 2010:
position-modifying controllers of position-position architectures; docs/channel.md).

Two port choices (``ports``), both always observed:

* **end ports** (the default): the network is everything between the hand and the object, the
  channel, both controllers and both arms; its ports are the hand, ``(k S F_h) . Xd_l`` into the
  network (the operator's force as the channel forwards it, ``k R F_h``, against the leader's
  velocity as the mapping sends it, ``R S Xd_l``: eq. 9 scales motion by 2.8-4.3 and forwards
  force 1:1, and an unweighted budget starved the follower's push), and the object,
  ``-F_e,measured . Xd_f`` on the axes the contact logic holds in contact (the loop passes the
  masked force; a noisy reading in free space is no flow). Each tick the observer counts the
  work of the last tick's port force, held over the tick as the plant holds it, along the joint
  step the arm took: ``(sgn J^T F_p)_{n-1} . (q_n - q_{n-1})``. The hand and the object are
  passive; the arms' inertia and friction are inside, so a heavy follower moving in free space
  costs the network nothing, and what it owes the operator is what it gives the object;
* **actuator ports** (the first layer): the network is the channel with both controllers, its
  ports the arms' actuators, ``P = -(tau - h) . qd`` with ``h = C(q, qd) qd + g(q)`` the
  model's bias the controller adds (eq. 12/30). The follower's own acceleration and friction
  then leave the network, and a strict split starves it (docs/channel.md).

Observer: per port two monotone sums, ``E_in`` (``P > 0``) and ``E_out`` (``P < 0``),
``dE = P dt`` per tick. Each side sends the ``E_in`` of the layer's ports with its packets; the
other side sees it one (jittered, possibly lost: then held) delay late. Per side the budget:
a side may let out a share ``s`` of what entered on its own side and the rest of what entered
on the other side as it knows it,

    E_out(n) <= s E_in_local(n) + (1 - s) E_in_remote(received) [+ D(n) at the actuators].

Summed over both sides, ``E_out <= E_in`` (a received ``E_in`` is an older value of a growing
sum): the network is passive. At the actuators the observer sees the torque before the
controller changes it, so what the controller took (``D``) is credited; at the ends it sees the
flows after. With the end ports steps 1-3 act on the excess ``W`` of what was observed,
forecast by the last tick's outflow, and step 4 (:func:`port_guard`) on the model's prediction
of this tick's work.

Controllers (``position``), for an excess ``W > 0``, in this order until ``W`` is met:

1. the slip: the servo's spring torque ``s = M^ (K_p e + K_i int e)`` releases stored energy
   where ``S = s . qd > 0``; the joint target slips toward the arm by ``lam = min(1, W / (S dt))``
   of the error: the torque loses ``lam s``, and the slip is kept as an offset on the joint
   target (``e``, ``int e`` shrink by ``1 - lam`` for good), so the servo does not push back the
   next tick as it does against a damping;
2. the rest of the active torque, ``a = tau - h - M^ u_N + M^ K_v qd`` (the target's
   feedforward and velocity, ``J^T F``: all but the model's bias, the compensator's correction
   of it and the servo's damping of the arm's own velocity), scaled down this tick where
   ``A = a . qd > 0``;
3. joint damping ``tau -= alpha qd``, ``alpha = W / (dt |qd|^2)``, at most
   ``ratio * min_i M_ii / dt`` (an explicit damper reverses the velocity within a tick above 1
   and is unstable above 2; measured: 1 let a 500 Hz limit cycle grow, 2 unstable; 0.5).

4. the port guard (:func:`port_guard`, end ports): the model predicts the tick's joint step
   and the port's work; where it would exceed the side's budget the leader's target slips by
   the share that meets it, then the arm yields along the port's force, ``tau += g c``, at
   most until its step along ``c`` stops. With the model exact the ledger holds to rounding.

With the end ports the slip, which is for good, acts only in ticks where energy flows out at
the port, and only at the leader: the follower's controller is steps 2 and 3 (a heavy tool
whose weight the follower's model lacks sank with its slipping target, 150 mm into a 50 N/m
object at 63.5 N).

``controller = "damping"`` is step 3 alone (the first layer, with ``ratio`` 10). Every step
adds what it took to ``D``. At the first tick the offset takes the whole error: a servo that
starts away from its target (the leader, where the mapped follower is not) holds energy the
network never received. Drift compensation: in ticks with a budget the offset decays with the
time constant ``drift_s`` where the budget covers the energy that stores in the spring,
``dU = (M^ K_p e) . d_offset`` when positive, which is charged to the side (``R``). Off, the
observers still run (the trace shows the energies) and nothing is changed.

State ``pc`` (``N_PC``,): see the ``PC_*`` indices.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit

__all__ = ["PassivityParams", "passivity_params", "side_pc", "apply_target_offset", "PC_EIN_L", "PC_EOUT_L",
           "PC_EIN_F", "PC_EOUT_F", "PC_D_L", "PC_D_F", "PC_ALPHA_L", "PC_ALPHA_F", "PC_OFF_L", "PC_OFF_F", "PC_R_L",
           "PC_R_F", "PC_END_L", "PC_END_F", "PC_PREV_L", "PC_PREV_F", "N_PC", "port_guard", "CONTROLLERS", "PORTS"]

PC_EIN_L, PC_EOUT_L, PC_EIN_F, PC_EOUT_F, PC_D_L, PC_D_F, PC_ALPHA_L, PC_ALPHA_F = range(8)
PC_OFF_L, PC_OFF_F = 8, 11  # (3,) joint-target offsets of the position-modifying controller, rad
PC_R_L, PC_R_F = 14, 15  # energy its drift compensation has charged to the side's budget, J
PC_END_L, PC_END_F = 16, 18  # (E_in, E_out) of the end ports: the hand, the object
# per side, the last tick's: the end port's joint-space force (3,) and joint state (3,), whose
# held work over the tick's joint step the observer counts; the guard's predicted joint step
# (3,); 1 once these are set
PC_PREV_L, PC_PREV_F = 20, 30
N_PC = 40

#: ``channel.tdpa_controller``: what a side's passivity controller changes
CONTROLLERS = ("damping", "position")
#: ``channel.tdpa_ports``: where the network's ports are
PORTS = ("actuators", "ends")


class PassivityParams(NamedTuple):
    on: bool
    ratio: float  # largest damping as a fraction of min_i M_ii / dt
    share: float  # of a side's own input energy, what it may return itself
    position: bool = False  # position-modifying controller (slip of the joint target), damping as its fallback
    drift_s: float = 1.0  # time constant of the offset's return, s
    ends: bool = False  # ports at the network's ends (hand, object), the arms' rigid bodies and friction inside


def passivity_params(mode: str = "off", ratio: float = 0.5, share: float = 0.5, controller: str = "position",
                     drift_s: float = 1.0, ports: str = "ends") -> PassivityParams:
    if mode not in ("off", "tdpa"):
        raise ValueError(f"channel.passivity: got {mode!r}, allowed 'off' or 'tdpa'")
    if not (np.isfinite(ratio) and 0.0 < ratio <= 1000.0):
        raise ValueError(f"channel.tdpa_damping_ratio: must be in (0, 1000], got {ratio}")
    if not (np.isfinite(share) and 0.0 <= share <= 1.0):
        raise ValueError(f"channel.tdpa_local_share: must be a fraction in [0, 1], got {share}")
    if controller not in CONTROLLERS:
        raise ValueError(f"channel.tdpa_controller: got {controller!r}, allowed {' or '.join(map(repr, CONTROLLERS))}")
    if not (np.isfinite(drift_s) and 0.0 < drift_s <= 1.0e6):
        raise ValueError(f"channel.tdpa_drift_s: must be in (0, 1e6] s, got {drift_s}")
    if ports not in PORTS:
        raise ValueError(f"channel.tdpa_ports: got {ports!r}, allowed {' or '.join(map(repr, PORTS))}")
    return PassivityParams(mode == "tdpa", float(ratio), float(share), controller == "position", float(drift_s),
                           ports == "ends")


@njit(cache=True)
def apply_target_offset(pp, pc, i_off, q_t, q, first):
    """Add the position-modifying controller's offset to a side's fresh joint target.

    At the first tick the offset takes the whole error: a servo that starts away from its
    target holds energy the network never received (the leader starts where the mapped
    follower is not), and the layer lets it out only as the drift compensation can pay."""
    if pp.on and pp.position:
        if first:
            for i in range(3):
                pc[i_off + i] = q[i] - q_t[i]
        for i in range(3):
            q_t[i] += pc[i_off + i]


@njit(cache=True, inline="always")
def _take(tau, x0, x1, x2, X, W, dt, pc, i_d):
    """Take the share ``f = min(1, W / (X dt))`` of the torque part ``x`` (its power ``X > 0``)
    out of ``tau`` and credit it to ``D``; returns ``(f, W - f X dt)``."""
    f = W / (X * dt)
    if f > 1.0:
        f = 1.0
    tau[0] -= f * x0
    tau[1] -= f * x1
    tau[2] -= f * x2
    pc[i_d] += f * X * dt
    return f, W - f * X * dt


@njit(cache=True, inline="always")
def _spring_torque(M, kp, ki, e, ei):
    """The servo's spring torque ``s = M^ (K_p e + K_i int e)`` (step 1's and the guard's slip)."""
    p0 = kp[0] * e[0] + ki[0] * ei[0]
    p1 = kp[1] * e[1] + ki[1] * ei[1]
    p2 = kp[2] * e[2] + ki[2] * ei[2]
    return (M[0, 0] * p0 + M[0, 1] * p1 + M[0, 2] * p2, M[1, 0] * p0 + M[1, 1] * p1 + M[1, 2] * p2,
            M[2, 0] * p0 + M[2, 1] * p1 + M[2, 2] * p2)


@njit(cache=True, inline="always")
def _slip_target(pc, i_off, e, ei, lam):
    """The joint target slips toward the arm by ``lam`` of the error, for good (an offset)."""
    for i in range(3):
        pc[i_off + i] -= lam * e[i]
        e[i] *= 1.0 - lam
        ei[i] *= 1.0 - lam


@njit(cache=True)
def side_pc(pp, pc, i_act, i_end, i_d, i_off, i_r, i_prev, remote_in, tau, h, q, qd, M, e, ei, kp, kv, ki, uN, sgn, dt):
    """One side's observer and passivity controller; returns the damping added (N m s/rad).

    ``e``, ``ei`` (the servo's error and its integral), the gains and ``uN`` (the compensator's
    output) are read, and ``e``, ``ei`` shrunk, only by the position-modifying controller. The
    end port's last force and joint state are those :func:`port_guard` stored a tick ago; ``sgn``
    is +1 at the leader, -1 at the follower."""
    n = tau.shape[0]
    P = 0.0
    for i in range(n):
        P -= (tau[i] - h[i]) * qd[i]
    if P > 0.0:
        pc[i_act] += P * dt
    else:
        pc[i_act + 1] -= P * dt
    # the end port: the work of the last tick's port force, held over the tick (as the plant
    # holds it), along the joint step the arm took, ``c_{n-1} . (q_n - q_{n-1})``
    Pe = 0.0
    for i in range(3):
        Pe += pc[i_prev + i] * (q[i] - pc[i_prev + 3 + i])
    Pe /= dt
    if Pe > 0.0:
        pc[i_end] += Pe * dt
    else:
        pc[i_end + 1] -= Pe * dt
    if not pp.on:
        return 0.0
    if pp.ends:
        # the end ports see the flows after the controller has acted
        i_in = i_end
        W = pc[i_in + 1] - pp.share * pc[i_in] - (1.0 - pp.share) * remote_in + pc[i_r]
        if Pe < 0.0:
            # the controller acts on the next tick's flow: forecast it as this tick's outflow
            W -= Pe * dt
    else:
        # the actuator ports see the torque before the controller: credit what it took
        i_in = i_act
        W = pc[i_in + 1] - pp.share * pc[i_in] - (1.0 - pp.share) * remote_in + pc[i_r] - pc[i_d]
    W0 = W
    # the slip is for good: only while energy flows out at the port. Slipping on an old excess
    # while the arm moved benignly let a sagging follower's target slip, bounce by bounce, down
    # into the object (a 10 kg tool without its compensator: 772 N)
    # and never at the follower: its servo holds the arm up where the model lacks a load, and
    # the slip let a 10 kg tool without its compensator sink 150 mm into a 50 N/m object
    # (63.5 N sustained; the layer-on envelope 56 of 64 with it, 60 without)
    slip = not (pp.ends and Pe >= 0.0) and sgn > 0.0
    if pp.position:
        # 1. the slip: the servo's spring torque s = M^ (K_p e + K_i int e), its power S = s . qd
        s0, s1, s2 = _spring_torque(M, kp, ki, e, ei)
        S = s0 * qd[0] + s1 * qd[1] + s2 * qd[2]
        if slip and W > 0.0 and S > 0.0:
            lam, W = _take(tau, s0, s1, s2, S, W, dt, pc, i_d)
            _slip_target(pc, i_off, e, ei, lam)
        if W > 0.0:
            # 2. what the slip could not take: the rest of the controller's active torque,
            # a = tau - h - M^ u_N + M^ K_v qd (all but the model's bias, the compensator's
            # correction of it and the servo's damping of the arm's own velocity: the target's
            # feedforward and velocity, J^T F), scaled down this tick only. The compensators
            # hold what the models lack: with theirs scaled away, the perturbed leader dropped
            # and a 10 kg tool pressed its object with 61.7 N (4.9 N with them kept)
            d0 = kv[0] * qd[0] - uN[0]
            d1 = kv[1] * qd[1] - uN[1]
            d2 = kv[2] * qd[2] - uN[2]
            a0 = tau[0] - h[0] + M[0, 0] * d0 + M[0, 1] * d1 + M[0, 2] * d2
            a1 = tau[1] - h[1] + M[1, 0] * d0 + M[1, 1] * d1 + M[1, 2] * d2
            a2 = tau[2] - h[2] + M[2, 0] * d0 + M[2, 1] * d1 + M[2, 2] * d2
            A = a0 * qd[0] + a1 * qd[1] + a2 * qd[2]
            if A > 0.0:
                _, W = _take(tau, a0, a1, a2, A, W, dt, pc, i_d)
        if W0 < 0.0:
            # drift compensation: the offset returns where the budget pays for the spring's energy
            c = dt / pp.drift_s
            if c > 1.0:
                c = 1.0
            dU = 0.0
            any_off = False
            for i in range(3):
                o = pc[i_off + i]
                if o != 0.0:
                    any_off = True
                    # spring torque of the proportional part only: M^ (K_p e)
                    sp = M[i, 0] * kp[0] * e[0] + M[i, 1] * kp[1] * e[1] + M[i, 2] * kp[2] * e[2]
                    dU -= sp * c * o
            if any_off and dU < -W0:
                for i in range(3):
                    pc[i_off + i] -= c * pc[i_off + i]
                if dU > 0.0:
                    pc[i_r] += dU
    v2 = 0.0
    for i in range(n):
        v2 += qd[i] * qd[i]
    if W <= 0.0 or v2 <= 1e-300:
        return 0.0
    alpha = W / (dt * v2)
    mmin = M[0, 0]
    for i in range(1, n):
        if M[i, i] < mmin:
            mmin = M[i, i]
    amax = pp.ratio * mmin / dt
    if alpha > amax:
        alpha = amax
    pc[i_d] += alpha * v2 * dt
    for i in range(n):
        tau[i] -= alpha * qd[i]
    return alpha


@njit(cache=True)
def port_guard(pp, pc, i_end, i_d, i_r, i_prev, i_off, remote_in, tau, h, fric, q, qd, M, J, Fp, Fa, e, ei, kp, ki, S,
               fs, sgn, dt, kappa):
    """The end port's guarantee (step 4), then the port's force and joint state for the next
    tick's observer; returns the energy it took this tick (J).

    ``c = sgn J^T F_p`` is the port's force in joint space (``F_p`` the hand's force on the
    leader, ``sgn`` +1; the measured force on the object on the axes in contact, -1). The plant
    holds the torque and the port force over the tick, so the model predicts the tick's joint
    step, ``dq = dt qd + kappa dt^2 M^-1 (tau - h + fric + c)`` (``kappa = (S + 1) / (2 S)``
    for ``S`` semi-implicit Euler sub-steps), and the work the port will see, ``c . dq``.
    Where it would take the side's ledger below its budget, the least torque in the model's
    inertia metric that meets it, ``tau += g c``, is added: the arm yields along the port's
    force (at most it stops the joint step's share along ``c``). With the model exact and one
    sub-step the ledger then holds to rounding."""
    # the hand's port is counted as the follower sees the operator: the forwarded force
    # k R F_h against the mapped velocity R S Xd_l, i.e. (k S F_h) . Xd_l
    w0, w1, w2 = (fs * S[0], fs * S[1], fs * S[2]) if sgn > 0.0 else (1.0, 1.0, 1.0)
    c0 = sgn * (J[0, 0] * w0 * Fp[0] + J[1, 0] * w1 * Fp[1] + J[2, 0] * w2 * Fp[2])
    c1 = sgn * (J[0, 1] * w0 * Fp[0] + J[1, 1] * w1 * Fp[1] + J[2, 1] * w2 * Fp[2])
    c2 = sgn * (J[0, 2] * w0 * Fp[0] + J[1, 2] * w1 * Fp[1] + J[2, 2] * w2 * Fp[2])
    took = 0.0
    if pp.on and pp.ends:
        # the model's inverse inertia (symmetric 3 x 3, by cofactors)
        m00, m01, m02, m11, m12, m22 = M[0, 0], M[0, 1], M[0, 2], M[1, 1], M[1, 2], M[2, 2]
        i00 = m11 * m22 - m12 * m12
        i01 = m02 * m12 - m01 * m22
        i02 = m01 * m12 - m02 * m11
        i11 = m00 * m22 - m02 * m02
        i12 = m01 * m02 - m00 * m12
        i22 = m00 * m11 - m01 * m01
        det = m00 * i00 + m01 * i01 + m02 * i02
        if det > 0.0:
            # the external force on the arm as measured, sgn J^T F_a (all axes; the port counts
            # the axes in contact)
            f0 = sgn * (J[0, 0] * Fa[0] + J[1, 0] * Fa[1] + J[2, 0] * Fa[2])
            f1 = sgn * (J[0, 1] * Fa[0] + J[1, 1] * Fa[1] + J[2, 1] * Fa[2])
            f2 = sgn * (J[0, 2] * Fa[0] + J[1, 2] * Fa[1] + J[2, 2] * Fa[2])
            r0 = tau[0] - h[0] + fric[0] + f0
            r1 = tau[1] - h[1] + fric[1] + f1
            r2 = tau[2] - h[2] + fric[2] + f2
            k2 = kappa * dt * dt / det
            # what the model did not predict of the last step (a load it lacks, the true force
            # against the measured one) is taken to act again in this one
            u0, u1, u2 = 0.0, 0.0, 0.0
            if pc[i_prev + 9] > 0.0:
                u0 = q[0] - pc[i_prev + 3] - pc[i_prev + 6]
                u1 = q[1] - pc[i_prev + 4] - pc[i_prev + 7]
                u2 = q[2] - pc[i_prev + 5] - pc[i_prev + 8]
            d0 = dt * qd[0] + k2 * (i00 * r0 + i01 * r1 + i02 * r2) + u0
            d1 = dt * qd[1] + k2 * (i01 * r0 + i11 * r1 + i12 * r2) + u1
            d2 = dt * qd[2] + k2 * (i02 * r0 + i12 * r1 + i22 * r2) + u2
            Wp = c0 * d0 + c1 * d1 + c2 * d2  # the work the port will see this tick
            budget = pp.share * pc[i_end] + (1.0 - pp.share) * remote_in - pc[i_end + 1] - pc[i_r]
            short = -budget - Wp
            if short > -Wp:
                # a ledger already short (the model is not the plant) is not made good by
                # driving the arm along the force: at most the step along c stops
                short = -Wp
            if short > 0.0 and pp.position and sgn > 0.0:
                # first the slip (the leader's): the servo's spring torque s = M^ (K_p e + K_i int e)
                # loses lam s for good, so that neither the servo nor its compensator pushes back
                s0, s1, s2 = _spring_torque(M, kp, ki, e, ei)
                G = -k2 * (c0 * (i00 * s0 + i01 * s1 + i02 * s2) + c1 * (i01 * s0 + i11 * s1 + i12 * s2)
                           + c2 * (i02 * s0 + i12 * s1 + i22 * s2))
                if G > 0.0:
                    lam = short / G
                    if lam > 1.0:
                        lam = 1.0
                    tau[0] -= lam * s0
                    tau[1] -= lam * s1
                    tau[2] -= lam * s2
                    d0 -= lam * k2 * (i00 * s0 + i01 * s1 + i02 * s2)
                    d1 -= lam * k2 * (i01 * s0 + i11 * s1 + i12 * s2)
                    d2 -= lam * k2 * (i02 * s0 + i12 * s1 + i22 * s2)
                    _slip_target(pc, i_off, e, ei, lam)
                    pc[i_d] += lam * G
                    took += lam * G
                    short -= lam * G
            if short > 0.0:
                cmc = k2 * (c0 * (i00 * c0 + i01 * c1 + i02 * c2) + c1 * (i01 * c0 + i11 * c1 + i12 * c2)
                            + c2 * (i02 * c0 + i12 * c1 + i22 * c2))
                if cmc > 0.0:
                    g = short / cmc
                    tau[0] += g * c0
                    tau[1] += g * c1
                    tau[2] += g * c2
                    d0 += g * k2 * (i00 * c0 + i01 * c1 + i02 * c2)
                    d1 += g * k2 * (i01 * c0 + i11 * c1 + i12 * c2)
                    d2 += g * k2 * (i02 * c0 + i12 * c1 + i22 * c2)
                    took += short
                    pc[i_d] += short
            pc[i_prev + 6] = d0 - u0  # the model's own prediction
            pc[i_prev + 7] = d1 - u1
            pc[i_prev + 8] = d2 - u2
            pc[i_prev + 9] = 1.0
    pc[i_prev] = c0
    pc[i_prev + 1] = c1
    pc[i_prev + 2] = c2
    for i in range(3):
        pc[i_prev + 3 + i] = q[i]
    return took
