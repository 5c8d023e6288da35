"""Time-domain passivity layer on the channel's power ports (Ryu, Kwon, Hannaford 2004;
Artigas, Ryu, Preusche, Hirzinger 2011: the time-domain passivity network; docs/channel.md).

The network is the channel with both controllers (the follower's reference, admittance
included, and both joint controllers with their compensators); it is terminated on each
side by a robot, then the hand or the object, which are passive. Its ports are the two
robots' actuators, in joint space, with the robot's own gravity and Coriolis terms (the
model-based ``h`` the controller adds, eq. 12/30) left to the robot:

* power into the network at a side ``P = -(tau - h) . qd`` (W): the robot moving against
  its controller gives energy to the network, the controller driving the robot takes it;
  ``tau`` is the controller's torque before the passivity controller adds its damping.

(A Cartesian port ``F . Xd`` with the force the controller renders at the tip is the same
power, ``J^-T tau . J qd``; the follower's object port alone would not see the follower
oscillating in free space, and a port with gravity would charge the follower's lifts
to the operator.)

Observer: per port two monotone sums, ``E_in`` (``P > 0``) and ``E_out`` (``P < 0``),
``dE = P dt`` per tick. Each side sends its ``E_in`` with its packets; the other side sees
it one (jittered, possibly lost: then held) delay late. Controller, per side: a side may let
out a share ``s`` of what entered on its own side, the rest of what entered on the other
side as it knows it, and what it dissipated itself:

    E_out(n) <= s E_in_local(n) + (1 - s) E_in_remote(received) + D(n).

Summed over both sides, ``E_out <= E_in + D`` (a received ``E_in`` is an older value of a
growing sum): the network with its controllers is passive. ``s = 0`` is the strict split of
the time-domain passivity network (each side spends only what entered on the other). When
the inequality would break by ``W``, the side adds the joint damping ``tau -= alpha qd``
(impedance causality on both sides: velocity in, torque out) with
``alpha = W / (dt |qd|^2)``, at most ``ratio * min_i M_ii / dt`` (a bound on the explicit
damping; measured, 0.5 leaves the delay-unstable cases unbounded and 10 to 200 give the same
runs: the controller dissipates only ``W``), and ``D += alpha |qd|^2 dt``. Off, the observers still run (the trace shows the energies) and
nothing is changed.

**Position-modifying controller** (``controller = "position"``; after Artigas, Ryu, Preusche
2010, the admittance-type passivity controller of position-position architectures, which
modifies the position command instead of the actuator's torque): the part of the torque that
is the servo's spring, ``s = M^ (K_p e + K_i int e)``, is what releases stored energy into
the robot. Where ``W > 0`` and the spring does work on the robot (``S = s . qd > 0``), the
side lets its joint target slip toward the robot by a fraction ``lam = min(1, W / (S dt))``
of the error: the torque loses ``lam s`` this tick (``D += lam S dt``), and the slip is kept
as an offset on the joint target (``e``, ``int e`` shrink by ``1 - lam`` for good), so the
servo does not push back the next tick as it does against a damping. What the slip cannot
dissipate (``S`` too small) the joint damping above takes. Drift compensation: the offset
decays with the time constant ``drift_s`` only in ticks where the side's budget covers the
energy the decay stores in the spring, ``dU = (M^ K_p e) . d_offset`` when positive; ``dU``
is charged to the side's budget (``R``), so a return is paid from energy that entered.

State ``pc`` (``N_PC``,): see the ``PC_*`` indices.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit

__all__ = ["PassivityParams", "passivity_params", "side_pc", "apply_target_offset", "PC_EIN_L", "PC_EOUT_L",
           "PC_EIN_F", "PC_EOUT_F", "PC_D_L", "PC_D_F", "PC_ALPHA_L", "PC_ALPHA_F", "PC_OFF_L", "PC_OFF_F", "PC_R_L",
           "PC_R_F", "PC_END_L", "PC_END_F", "N_PC", "CONTROLLERS", "PORTS"]

PC_EIN_L, PC_EOUT_L, PC_EIN_F, PC_EOUT_F, PC_D_L, PC_D_F, PC_ALPHA_L, PC_ALPHA_F = range(8)
PC_OFF_L, PC_OFF_F = 8, 11  # (3,) joint-target offsets of the position-modifying controller, rad
PC_R_L, PC_R_F = 14, 15  # energy its drift compensation has charged to the side's budget, J
PC_END_L, PC_END_F = 16, 18  # (E_in, E_out) of the end ports: the hand, the object
N_PC = 20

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


def passivity_params(mode: str = "off", ratio: float = 1.0, share: float = 0.5, controller: str = "position",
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


@njit(cache=True)
def side_pc(pp, pc, i_act, i_end, i_d, i_off, i_r, remote_in, tau, h, qd, M, e, ei, kp, kv, ki, Fp, Vp, sgn, dt):
    """One side's observer and passivity controller; returns the damping added (N m s/rad).

    ``e``, ``ei`` (the servo's error and its integral) and ``kp``, ``ki`` are read, and ``e``,
    ``ei`` shrunk, only by the position-modifying controller."""
    n = tau.shape[0]
    P = 0.0
    for i in range(n):
        P -= (tau[i] - h[i]) * qd[i]
    if P > 0.0:
        pc[i_act] += P * dt
    else:
        pc[i_act + 1] -= P * dt
    # the end port: the force on the hand or the object and the tip's velocity
    Pe = 0.0
    for i in range(3):
        Pe += Fp[i] * Vp[i]
    Pe *= sgn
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
    if pp.position:
        W0 = W
        # 1. the slip: the servo's spring torque s = M^ (K_p e + K_i int e), its power S = s . qd
        p0 = kp[0] * e[0] + ki[0] * ei[0]
        p1 = kp[1] * e[1] + ki[1] * ei[1]
        p2 = kp[2] * e[2] + ki[2] * ei[2]
        s0 = M[0, 0] * p0 + M[0, 1] * p1 + M[0, 2] * p2
        s1 = M[1, 0] * p0 + M[1, 1] * p1 + M[1, 2] * p2
        s2 = M[2, 0] * p0 + M[2, 1] * p1 + M[2, 2] * p2
        S = s0 * qd[0] + s1 * qd[1] + s2 * qd[2]
        if W > 0.0 and S > 0.0:
            lam = W / (S * dt)
            if lam > 1.0:
                lam = 1.0
            tau[0] -= lam * s0
            tau[1] -= lam * s1
            tau[2] -= lam * s2
            for i in range(3):
                pc[i_off + i] -= lam * e[i]
                e[i] *= 1.0 - lam
                ei[i] *= 1.0 - lam
            pc[i_d] += lam * S * dt
            W -= lam * S * dt
        if W > 0.0:
            # 2. what the slip could not take: the rest of the controller's active torque,
            # a = tau - h + M^ K_v qd (all but the model's bias and the servo's damping of the
            # arm's own velocity: feedforward, compensator, J^T F), scaled down this tick only
            d0 = kv[0] * qd[0]
            d1 = kv[1] * qd[1]
            d2 = kv[2] * qd[2]
            a0 = tau[0] - h[0] + M[0, 0] * d0 + M[0, 1] * d1 + M[0, 2] * d2
            a1 = tau[1] - h[1] + M[1, 0] * d0 + M[1, 1] * d1 + M[1, 2] * d2
            a2 = tau[2] - h[2] + M[2, 0] * d0 + M[2, 1] * d1 + M[2, 2] * d2
            A = a0 * qd[0] + a1 * qd[1] + a2 * qd[2]
            if A > 0.0:
                mu = W / (A * dt)
                if mu > 1.0:
                    mu = 1.0
                tau[0] -= mu * a0
                tau[1] -= mu * a1
                tau[2] -= mu * a2
                pc[i_d] += mu * A * dt
                W -= mu * A * dt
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
