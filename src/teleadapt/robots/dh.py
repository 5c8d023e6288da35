"""Standard Denavit-Hartenberg serial chains: kinematics and rigid-body dynamics.

The numeric core is a set of small numba kernels over a packed, immutable
:class:`Chain` (parameters) and a preallocated :class:`Work` (scratch state),
so that one control tick can evaluate kinematics and dynamics of both arms
without allocating. :class:`DHArm` is the typed Python face over them, with the
names robot people know (``fkine``, ``jacob0``, ``inertia``, ``coriolis``,
``gravload``, ``rne``, ``qlim``), after Corke's Robotics Toolbox.

Conventions
-----------
* Standard DH (Craig's "distal" convention as used by Corke, paper eq. 7):
  ``T_i = Rz(theta_i) Tz(d_i) Tx(a_i) Rx(alpha_i)`` with ``theta_i = q_dh_i + offset_i``.
* *User* joint coordinates ``q`` may differ from the DH joint angles by a constant
  linear map ``q_dh = A q + b``. This is how the PHANTOM Omni's parallel drive (its
  third joint measured absolutely, not relative to the upper arm) is modelled
  exactly: ``M_q = A^T M_dh A``, ``tau_q = A^T tau_dh``, ``J_q = J_dh A``.
* Torques follow ``tau = M(q) qdd + C(q, qd) qd + G(q)`` (the torque needed for a
  motion), so ``gravload`` is the torque that holds the arm still. Reflected motor
  inertia ``G^2 Jm`` acts on the user coordinates (that is where the motors are).
* Gravity is ``[0, 0, -9.81]`` m/s^2 in the base frame unless the chain says otherwise.
* Recursive Newton-Euler after Luh, Walker and Paul (1980), written in link frames.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit

__all__ = [
    "Chain",
    "Work",
    "DHArm",
    "make_work",
    "link_transform",
    "fkine_frames",
    "fkine_into",
    "jacob0_into",
    "kinematics_pass",
    "rne_into",
    "inertia_into",
    "bias_into",
    "dynamics_into",
    "friction_into",
    "tool_accel_into",
    "solve_spd_into",
]


class Chain(NamedTuple):
    """Packed parameters of an ``n``-joint standard-DH chain (all SI units).

    Attributes
    ----------
    d, a, alpha, offset : (n,) float64
        DH link offsets (m), lengths (m), twists (rad) and joint-angle offsets (rad).
    m : (n,) float64
        Link masses, kg.
    r : (n, 3) float64
        Centre of mass of each link in its own DH frame, m.
    inertia : (n, 3, 3) float64
        Inertia tensor of each link about its centre of mass, in its DH frame, kg m^2.
    jm : (n,) float64
        Reflected motor inertia ``G^2 Jm`` on each *user* coordinate, kg m^2 (zeros when off).
    A, b : (n, n), (n,) float64
        Joint map ``q_dh = A q + b`` from user to DH coordinates.
    tool : (4, 4) float64
        Homogeneous transform from the last DH frame to the flange.
    gravity : (3,) float64
        Gravity acceleration in the base frame, m/s^2.
    viscous, coulomb_pos, coulomb_neg : (n,) float64
        Joint friction (user coordinates): viscous N m s/rad, Coulomb N m for positive
        and negative velocity (both given as positive magnitudes).
    friction_smoothing : float
        Velocity scale (rad/s) of the ``tanh`` that smooths the Coulomb sign near zero.
    """

    d: np.ndarray
    a: np.ndarray
    alpha: np.ndarray
    offset: np.ndarray
    m: np.ndarray
    r: np.ndarray
    inertia: np.ndarray
    jm: np.ndarray
    A: np.ndarray
    b: np.ndarray
    tool: np.ndarray
    gravity: np.ndarray
    viscous: np.ndarray
    coulomb_pos: np.ndarray
    coulomb_neg: np.ndarray
    friction_smoothing: float


class Work(NamedTuple):
    """Preallocated scratch arrays for one chain; never shared between threads."""

    R: np.ndarray  # (n, 3, 3) rotation of frame i in frame i-1
    pstar: np.ndarray  # (n, 3) origin of frame i from frame i-1, in frame i
    T: np.ndarray  # (n + 1, 4, 4) frame i in the base frame (T[0] = identity)
    qdh: np.ndarray  # (n,)
    qddh: np.ndarray  # (n,)
    qdddh: np.ndarray  # (n,)
    w: np.ndarray  # (n, 3) angular velocity of link i, frame i
    wd: np.ndarray  # (n, 3) angular acceleration
    vd: np.ndarray  # (n, 3) linear acceleration of the origin of frame i
    F: np.ndarray  # (n, 3) inertial force at the centre of mass
    N: np.ndarray  # (n, 3) inertial moment
    tau_dh: np.ndarray  # (n,)
    col: np.ndarray  # (n,) scratch vector
    col2: np.ndarray  # (n,) scratch vector
    Jdh: np.ndarray  # (3, n)
    L: np.ndarray  # (n, n) Cholesky factor scratch


def make_work(n: int) -> Work:
    """Allocate the scratch arrays for an ``n``-joint chain."""
    T = np.zeros((n + 1, 4, 4))
    T[0] = np.eye(4)
    return Work(
        R=np.zeros((n, 3, 3)),
        pstar=np.zeros((n, 3)),
        T=T,
        qdh=np.zeros(n),
        qddh=np.zeros(n),
        qdddh=np.zeros(n),
        w=np.zeros((n, 3)),
        wd=np.zeros((n, 3)),
        vd=np.zeros((n, 3)),
        F=np.zeros((n, 3)),
        N=np.zeros((n, 3)),
        tau_dh=np.zeros(n),
        col=np.zeros(n),
        col2=np.zeros(n),
        Jdh=np.zeros((3, n)),
        L=np.zeros((n, n)),
    )


# --------------------------------------------------------------------------------------
# kernels
# --------------------------------------------------------------------------------------


def link_transform(d: float, a: float, alpha: float, theta: float) -> np.ndarray:
    """Standard DH link transform, paper eq. 7 (numpy, for tests and set-up code)."""
    ct, st, ca, sa = np.cos(theta), np.sin(theta), np.cos(alpha), np.sin(alpha)
    return np.array(
        [
            [ct, -st * ca, st * sa, a * ct],
            [st, ct * ca, -ct * sa, a * st],
            [0.0, sa, ca, d],
            [0.0, 0.0, 0.0, 1.0],
        ]
    )


@njit(cache=True, inline="always")
def _to_dh(ch, q, out):
    n = q.shape[0]
    for i in range(n):
        s = ch.b[i]
        for j in range(n):
            s += ch.A[i, j] * q[j]
        out[i] = s


@njit(cache=True, inline="always")
def _to_dh_rate(ch, qd, out):
    n = qd.shape[0]
    for i in range(n):
        s = 0.0
        for j in range(n):
            s += ch.A[i, j] * qd[j]
        out[i] = s


@njit(cache=True)
def kinematics_pass(ch, q, wk):
    """Link rotations, origin offsets and base-frame poses at ``q`` (fills ``wk``)."""
    n = q.shape[0]
    _to_dh(ch, q, wk.qdh)
    for i in range(n):
        th = wk.qdh[i] + ch.offset[i]
        ct = np.cos(th)
        st = np.sin(th)
        ca = np.cos(ch.alpha[i])
        sa = np.sin(ch.alpha[i])
        R = wk.R[i]
        R[0, 0] = ct
        R[0, 1] = -st * ca
        R[0, 2] = st * sa
        R[1, 0] = st
        R[1, 1] = ct * ca
        R[1, 2] = -ct * sa
        R[2, 0] = 0.0
        R[2, 1] = sa
        R[2, 2] = ca
        wk.pstar[i, 0] = ch.a[i]
        wk.pstar[i, 1] = ch.d[i] * sa
        wk.pstar[i, 2] = ch.d[i] * ca
        # T[i+1] = T[i] @ A_i ; A_i = [R, (a ct, a st, d)]
        px = ch.a[i] * ct
        py = ch.a[i] * st
        pz = ch.d[i]
        Tp = wk.T[i]
        Tn = wk.T[i + 1]
        for r in range(3):
            for c in range(3):
                Tn[r, c] = Tp[r, 0] * R[0, c] + Tp[r, 1] * R[1, c] + Tp[r, 2] * R[2, c]
            Tn[r, 3] = Tp[r, 0] * px + Tp[r, 1] * py + Tp[r, 2] * pz + Tp[r, 3]
        Tn[3, 0] = 0.0
        Tn[3, 1] = 0.0
        Tn[3, 2] = 0.0
        Tn[3, 3] = 1.0


@njit(cache=True)
def fkine_frames(ch, q, wk):
    """Fill ``wk.T`` with every DH frame in the base frame; returns nothing."""
    kinematics_pass(ch, q, wk)


@njit(cache=True, inline="always")
def _flange_from_T(ch, Tn, out):
    for r in range(3):
        out[r] = (
            Tn[r, 0] * ch.tool[0, 3] + Tn[r, 1] * ch.tool[1, 3] + Tn[r, 2] * ch.tool[2, 3] + Tn[r, 3]
        )


@njit(cache=True)
def fkine_into(ch, q, wk, out):
    """Flange position in the base frame, m (written into ``out``, shape (3,))."""
    kinematics_pass(ch, q, wk)
    n = q.shape[0]
    _flange_from_T(ch, wk.T[n], out)


@njit(cache=True)
def jacob0_into(ch, q, wk, p, J):
    """Translational Jacobian of the flange in the base frame, user coordinates.

    Also writes the flange position into ``p``. ``J`` has shape (3, n).
    """
    kinematics_pass(ch, q, wk)
    n = q.shape[0]
    _flange_from_T(ch, wk.T[n], p)
    for i in range(n):
        Ti = wk.T[i]
        zx = Ti[0, 2]
        zy = Ti[1, 2]
        zz = Ti[2, 2]
        dx = p[0] - Ti[0, 3]
        dy = p[1] - Ti[1, 3]
        dz = p[2] - Ti[2, 3]
        wk.Jdh[0, i] = zy * dz - zz * dy
        wk.Jdh[1, i] = zz * dx - zx * dz
        wk.Jdh[2, i] = zx * dy - zy * dx
    for r in range(3):
        for j in range(n):
            s = 0.0
            for k in range(n):
                s += wk.Jdh[r, k] * ch.A[k, j]
            J[r, j] = s


@njit(cache=True)
def _forward(ch, qd, qdd, gscale, wk):
    """Forward Newton-Euler recursion (needs ``kinematics_pass`` first)."""
    n = qd.shape[0]
    _to_dh_rate(ch, qd, wk.qddh)
    _to_dh_rate(ch, qdd, wk.qdddh)
    # previous link's quantities, base: at rest, accelerating upward against gravity
    pwx = 0.0
    pwy = 0.0
    pwz = 0.0
    pdx = 0.0
    pdy = 0.0
    pdz = 0.0
    pvx = -gscale * ch.gravity[0]
    pvy = -gscale * ch.gravity[1]
    pvz = -gscale * ch.gravity[2]
    for i in range(n):
        R = wk.R[i]
        qdi = wk.qddh[i]
        qddi = wk.qdddh[i]
        # w_i = R^T (w_{i-1} + z0 qd_i)
        ax = pwx
        ay = pwy
        az = pwz + qdi
        wx = R[0, 0] * ax + R[1, 0] * ay + R[2, 0] * az
        wy = R[0, 1] * ax + R[1, 1] * ay + R[2, 1] * az
        wz = R[0, 2] * ax + R[1, 2] * ay + R[2, 2] * az
        # wd_i = R^T (wd_{i-1} + z0 qdd_i + w_{i-1} x z0 qd_i)
        bx = pdx + pwy * qdi
        by = pdy - pwx * qdi
        bz = pdz + qddi
        dx = R[0, 0] * bx + R[1, 0] * by + R[2, 0] * bz
        dy = R[0, 1] * bx + R[1, 1] * by + R[2, 1] * bz
        dz = R[0, 2] * bx + R[1, 2] * by + R[2, 2] * bz
        # vd_i = wd_i x p* + w_i x (w_i x p*) + R^T vd_{i-1}
        px = wk.pstar[i, 0]
        py = wk.pstar[i, 1]
        pz = wk.pstar[i, 2]
        cx = wy * pz - wz * py
        cy = wz * px - wx * pz
        cz = wx * py - wy * px
        vx = dy * pz - dz * py + (wy * cz - wz * cy)
        vy = dz * px - dx * pz + (wz * cx - wx * cz)
        vz = dx * py - dy * px + (wx * cy - wy * cx)
        vx += R[0, 0] * pvx + R[1, 0] * pvy + R[2, 0] * pvz
        vy += R[0, 1] * pvx + R[1, 1] * pvy + R[2, 1] * pvz
        vz += R[0, 2] * pvx + R[1, 2] * pvy + R[2, 2] * pvz
        # centre of mass acceleration and inertial wrench
        rx = ch.r[i, 0]
        ry = ch.r[i, 1]
        rz = ch.r[i, 2]
        ex = wy * rz - wz * ry
        ey = wz * rx - wx * rz
        ez = wx * ry - wy * rx
        acx = dy * rz - dz * ry + (wy * ez - wz * ey) + vx
        acy = dz * rx - dx * rz + (wz * ex - wx * ez) + vy
        acz = dx * ry - dy * rx + (wx * ey - wy * ex) + vz
        mi = ch.m[i]
        wk.F[i, 0] = mi * acx
        wk.F[i, 1] = mi * acy
        wk.F[i, 2] = mi * acz
        I = ch.inertia[i]
        Iwx = I[0, 0] * wx + I[0, 1] * wy + I[0, 2] * wz
        Iwy = I[1, 0] * wx + I[1, 1] * wy + I[1, 2] * wz
        Iwz = I[2, 0] * wx + I[2, 1] * wy + I[2, 2] * wz
        wk.N[i, 0] = I[0, 0] * dx + I[0, 1] * dy + I[0, 2] * dz + (wy * Iwz - wz * Iwy)
        wk.N[i, 1] = I[1, 0] * dx + I[1, 1] * dy + I[1, 2] * dz + (wz * Iwx - wx * Iwz)
        wk.N[i, 2] = I[2, 0] * dx + I[2, 1] * dy + I[2, 2] * dz + (wx * Iwy - wy * Iwx)
        wk.w[i, 0] = wx
        wk.w[i, 1] = wy
        wk.w[i, 2] = wz
        wk.wd[i, 0] = dx
        wk.wd[i, 1] = dy
        wk.wd[i, 2] = dz
        wk.vd[i, 0] = vx
        wk.vd[i, 1] = vy
        wk.vd[i, 2] = vz
        pwx, pwy, pwz = wx, wy, wz
        pdx, pdy, pdz = dx, dy, dz
        pvx, pvy, pvz = vx, vy, vz


@njit(cache=True)
def _backward(ch, qdd, wk, tau):
    """Backward recursion: joint torques in user coordinates, motor inertia added."""
    n = qdd.shape[0]
    fx = 0.0
    fy = 0.0
    fz = 0.0
    nx = 0.0
    ny = 0.0
    nz = 0.0
    for i in range(n - 1, -1, -1):
        # f, n currently hold link i+1's values in frame i+1; bring them to frame i
        if i < n - 1:
            R = wk.R[i + 1]
            gx = R[0, 0] * fx + R[0, 1] * fy + R[0, 2] * fz
            gy = R[1, 0] * fx + R[1, 1] * fy + R[1, 2] * fz
            gz = R[2, 0] * fx + R[2, 1] * fy + R[2, 2] * fz
            hx = R[0, 0] * nx + R[0, 1] * ny + R[0, 2] * nz
            hy = R[1, 0] * nx + R[1, 1] * ny + R[1, 2] * nz
            hz = R[2, 0] * nx + R[2, 1] * ny + R[2, 2] * nz
        else:
            gx = 0.0
            gy = 0.0
            gz = 0.0
            hx = 0.0
            hy = 0.0
            hz = 0.0
        px = wk.pstar[i, 0]
        py = wk.pstar[i, 1]
        pz = wk.pstar[i, 2]
        Fx = wk.F[i, 0]
        Fy = wk.F[i, 1]
        Fz = wk.F[i, 2]
        sx = px + ch.r[i, 0]
        sy = py + ch.r[i, 1]
        sz = pz + ch.r[i, 2]
        # n_i = R n_{i+1} + p* x (R f_{i+1}) + (p* + r) x F + N
        nx = hx + (py * gz - pz * gy) + (sy * Fz - sz * Fy) + wk.N[i, 0]
        ny = hy + (pz * gx - px * gz) + (sz * Fx - sx * Fz) + wk.N[i, 1]
        nz = hz + (px * gy - py * gx) + (sx * Fy - sy * Fx) + wk.N[i, 2]
        fx = gx + Fx
        fy = gy + Fy
        fz = gz + Fz
        # joint axis z_{i-1} expressed in frame i is the third row of R_i
        Ri = wk.R[i]
        wk.tau_dh[i] = nx * Ri[2, 0] + ny * Ri[2, 1] + nz * Ri[2, 2]
    for j in range(n):
        s = 0.0
        for k in range(n):
            s += ch.A[k, j] * wk.tau_dh[k]
        tau[j] = s + ch.jm[j] * qdd[j]


@njit(cache=True)
def rne_into(ch, q, qd, qdd, gscale, wk, tau):
    """Inverse dynamics ``tau = M qdd + C qd + gscale * G`` (no friction), user coordinates."""
    kinematics_pass(ch, q, wk)
    _forward(ch, qd, qdd, gscale, wk)
    _backward(ch, qdd, wk, tau)


@njit(cache=True)
def _inertia_after_kin(ch, wk, M):
    n = M.shape[0]
    for j in range(n):
        for k in range(n):
            wk.col[k] = 0.0
            wk.col2[k] = 0.0
        wk.col2[j] = 1.0
        _forward(ch, wk.col, wk.col2, 0.0, wk)
        _backward(ch, wk.col2, wk, wk.col)
        for k in range(n):
            M[k, j] = wk.col[k]
    # exact symmetry (the columns agree to rounding)
    for j in range(n):
        for k in range(j + 1, n):
            s = 0.5 * (M[j, k] + M[k, j])
            M[j, k] = s
            M[k, j] = s


@njit(cache=True)
def inertia_into(ch, q, wk, M):
    """Joint-space inertia matrix ``M(q)`` (n, n), motor inertia included when set."""
    kinematics_pass(ch, q, wk)
    _inertia_after_kin(ch, wk, M)


@njit(cache=True)
def bias_into(ch, q, qd, gscale, wk, h):
    """``h = C(q, qd) qd + gscale * G(q)``, n-vector."""
    kinematics_pass(ch, q, wk)
    n = q.shape[0]
    for k in range(n):
        wk.col2[k] = 0.0
    _forward(ch, qd, wk.col2, gscale, wk)
    _backward(ch, wk.col2, wk, h)


@njit(cache=True)
def dynamics_into(ch, q, qd, wk, M, h):
    """Inertia matrix and bias ``h = C qd + G`` at one configuration (one kinematic pass)."""
    kinematics_pass(ch, q, wk)
    _inertia_after_kin(ch, wk, M)
    n = q.shape[0]
    for k in range(n):
        wk.col2[k] = 0.0
    _forward(ch, qd, wk.col2, 1.0, wk)
    _backward(ch, wk.col2, wk, h)


@njit(cache=True, inline="always")
def _smooth_sign(x, eps):
    return np.tanh(x / eps)


@njit(cache=True)
def friction_into(ch, qd, out):
    """Friction torque acting on the joints (opposes motion), user coordinates.

    ``tau_fric = -(B qd + Tc(+/-) tanh(qd / eps))``: viscous plus Coulomb with the sign
    smoothed over ``eps = friction_smoothing`` rad/s.
    """
    n = qd.shape[0]
    eps = ch.friction_smoothing
    for i in range(n):
        s = _smooth_sign(qd[i], eps)
        c = ch.coulomb_pos[i] if s >= 0.0 else ch.coulomb_neg[i]
        out[i] = -(ch.viscous[i] * qd[i] + c * s)


@njit(cache=True)
def tool_accel_into(ch, q, qd, qdd, wk, p, a):
    """Flange position ``p`` and linear acceleration ``a = J qdd + Jdot qd`` (base frame).

    With ``qdd = 0`` this is the velocity-product term ``Jdot(q, qd) qd`` needed to turn
    Cartesian accelerations into joint accelerations.
    """
    kinematics_pass(ch, q, wk)
    _forward(ch, qd, qdd, 0.0, wk)
    n = q.shape[0]
    _flange_from_T(ch, wk.T[n], p)
    i = n - 1
    tx = ch.tool[0, 3]
    ty = ch.tool[1, 3]
    tz = ch.tool[2, 3]
    wx = wk.w[i, 0]
    wy = wk.w[i, 1]
    wz = wk.w[i, 2]
    dx = wk.wd[i, 0]
    dy = wk.wd[i, 1]
    dz = wk.wd[i, 2]
    cx = wy * tz - wz * ty
    cy = wz * tx - wx * tz
    cz = wx * ty - wy * tx
    ax = dy * tz - dz * ty + (wy * cz - wz * cy) + wk.vd[i, 0]
    ay = dz * tx - dx * tz + (wz * cx - wx * cz) + wk.vd[i, 1]
    az = dx * ty - dy * tx + (wx * cy - wy * cx) + wk.vd[i, 2]
    Tn = wk.T[n]
    for r in range(3):
        a[r] = Tn[r, 0] * ax + Tn[r, 1] * ay + Tn[r, 2] * az


@njit(cache=True)
def solve_spd_into(M, rhs, L, out):
    """Solve ``M x = rhs`` for symmetric positive-definite ``M`` by Cholesky, in place.

    Returns False (and leaves ``out`` untouched) if ``M`` is not positive definite.
    """
    n = M.shape[0]
    for i in range(n):
        for j in range(i + 1):
            s = M[i, j]
            for k in range(j):
                s -= L[i, k] * L[j, k]
            if i == j:
                if s <= 0.0:
                    return False
                L[i, i] = np.sqrt(s)
            else:
                L[i, j] = s / L[j, j]
    # forward then back substitution, using out as the intermediate
    for i in range(n):
        s = rhs[i]
        for k in range(i):
            s -= L[i, k] * out[k]
        out[i] = s / L[i, i]
    for i in range(n - 1, -1, -1):
        s = out[i]
        for k in range(i + 1, n):
            s -= L[k, i] * out[k]
        out[i] = s / L[i, i]
    return True
