"""The Python face of a DH arm: :class:`DHArm`.

A :class:`DHArm` is immutable: :meth:`DHArm.payload`, :meth:`DHArm.locked` and
:meth:`DHArm.with_friction` return new models. Its :attr:`DHArm.chain` is the packed
parameter tuple the compiled kernels of :mod:`teleadapt.robots.dh` take.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from functools import cached_property

import numpy as np

from teleadapt.robots import dh
from teleadapt.robots.ik import IK_NUMERIC, ik_solve, status_text

__all__ = ["DHArm", "IKResult"]


@dataclass(frozen=True)
class IKResult:
    """Outcome of :meth:`DHArm.ikine` with ``report=True``."""

    q: np.ndarray
    status: int

    @property
    def ok(self) -> bool:
        return self.status == 0

    @property
    def message(self) -> str:
        return status_text(self.status)


def _arr(x, shape, name):
    a = np.array(x, dtype=np.float64)
    if a.shape != shape:
        raise ValueError(f"{name}: expected shape {shape}, got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name}: must be finite")
    return a


@dataclass(frozen=True, eq=False)
class DHArm:
    """An ``n``-joint standard-DH arm with rigid-body dynamics (SI units throughout).

    Parameters
    ----------
    name : str
        Display name.
    d, a, alpha : (n,) array_like
        DH link offsets (m), lengths (m) and twists (rad), paper eq. 7.
    offset : (n,) array_like
        Constant added to each DH joint angle, rad.
    m : (n,) array_like
        Link masses, kg.
    r : (n, 3) array_like
        Centre of mass of each link in its DH frame, m.
    inertia : (n, 3, 3) array_like
        Inertia tensor about each centre of mass, in the link's DH frame, kg m^2.
    jm : (n,) array_like
        Reflected motor inertia ``G^2 Jm`` per user joint, kg m^2 (used when
        ``motor_inertia`` is true).
    qlim : (n, 2) array_like
        Joint ranges in user coordinates, rad.
    A, b : (n, n), (n,) array_like
        Joint map ``q_dh = A q + b`` from user to DH joint angles (identity and zero for a
        plain serial arm).
    coupled : (k, n) array_like, coupled_lim : (k, 2) array_like
        Extra joint ranges on linear combinations ``coupled @ q`` (for example the Omni's
        elbow angle relative to its upper arm, ``q3 - q2``).
    tool : (4, 4) array_like
        Flange pose in the last DH frame.
    gravity : (3,) array_like
        Gravity in the base frame, m/s^2 (default ``[0, 0, -9.81]``).
    viscous, coulomb_pos, coulomb_neg : (n,) array_like
        Joint friction, user coordinates: N m s/rad and N m (positive magnitudes for
        motion in the positive and negative direction).
    friction_smoothing : float
        ``tanh`` velocity scale of the Coulomb sign, rad/s.
    motor_inertia : bool
        Whether ``jm`` is added to the inertia matrix.
    ik_kind : int, ik_params : array_like
        Inverse kinematics solver (see :mod:`teleadapt.robots.ik`) and its parameters;
        ``IK_NUMERIC`` works for any 3-joint chain.
    joint_names : tuple of str
        Names of the user joints.
    """

    name: str
    d: np.ndarray
    a: np.ndarray
    alpha: np.ndarray
    offset: np.ndarray
    m: np.ndarray
    r: np.ndarray
    inertia_com: np.ndarray
    jm: np.ndarray
    qlim: np.ndarray
    A: np.ndarray
    b: np.ndarray
    tool: np.ndarray = field(default_factory=lambda: np.eye(4))
    gravity: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, -9.81]))
    viscous: np.ndarray | None = None
    coulomb_pos: np.ndarray | None = None
    coulomb_neg: np.ndarray | None = None
    friction_smoothing: float = 0.01
    motor_inertia: bool = True
    coupled: np.ndarray | None = None
    coupled_lim: np.ndarray | None = None
    ik_kind: int = IK_NUMERIC
    ik_params: np.ndarray = field(default_factory=lambda: np.zeros(1))
    joint_names: tuple[str, ...] = ()
    payload_mass: float = 0.0

    # ---------------------------------------------------------------- construction
    @classmethod
    def build(cls, *, name, d, a, alpha, m, r, inertia, qlim, offset=None, jm=None, A=None,
              b=None, **kw) -> "DHArm":
        """Validated constructor; see the class docstring for the arguments."""
        d = np.array(d, dtype=float)
        n = d.shape[0]
        if d.ndim != 1 or n < 1:
            raise ValueError("d: expected a 1-D array of link offsets")
        arm = cls(
            name=name,
            d=_arr(d, (n,), "d"),
            a=_arr(a, (n,), "a"),
            alpha=_arr(alpha, (n,), "alpha"),
            offset=_arr(np.zeros(n) if offset is None else offset, (n,), "offset"),
            m=_arr(m, (n,), "m"),
            r=_arr(r, (n, 3), "r"),
            inertia_com=_arr(inertia, (n, 3, 3), "inertia"),
            jm=_arr(np.zeros(n) if jm is None else jm, (n,), "jm"),
            qlim=_arr(qlim, (n, 2), "qlim"),
            A=_arr(np.eye(n) if A is None else A, (n, n), "A"),
            b=_arr(np.zeros(n) if b is None else b, (n,), "b"),
            **kw,
        )
        arm._validate()
        return arm

    def _validate(self):
        if np.any(self.m < 0):
            raise ValueError("m: link masses must be >= 0")
        if np.any(self.qlim[:, 0] > self.qlim[:, 1]):
            raise ValueError("qlim: each lower limit must not exceed its upper limit")
        for i, I in enumerate(self.inertia_com):
            if not np.allclose(I, I.T, atol=1e-12):
                raise ValueError(f"inertia[{i}]: must be symmetric")
            if np.linalg.eigvalsh(I).min() < -1e-12:
                raise ValueError(f"inertia[{i}]: must be positive semi-definite")
        if abs(np.linalg.det(self.A)) < 1e-12:
            raise ValueError("A: the joint map must be invertible")

    @property
    def n(self) -> int:
        """Number of joints."""
        return int(self.d.shape[0])

    def _fric(self, x):
        return np.zeros(self.n) if x is None else np.asarray(x, dtype=float)

    @cached_property
    def chain(self) -> dh.Chain:
        """The packed parameters for the compiled kernels."""
        return dh.Chain(
            d=self.d.copy(),
            a=self.a.copy(),
            alpha=self.alpha.copy(),
            offset=self.offset.copy(),
            m=self.m.copy(),
            r=np.ascontiguousarray(self.r),
            inertia=np.ascontiguousarray(self.inertia_com),
            jm=self.jm.copy() if self.motor_inertia else np.zeros(self.n),
            A=np.ascontiguousarray(self.A),
            b=self.b.copy(),
            tool=np.ascontiguousarray(self.tool, dtype=float),
            gravity=np.asarray(self.gravity, dtype=float).copy(),
            viscous=self._fric(self.viscous),
            coulomb_pos=self._fric(self.coulomb_pos),
            coulomb_neg=self._fric(self.coulomb_neg),
            friction_smoothing=float(self.friction_smoothing),
        )

    @cached_property
    def _work(self) -> dh.Work:
        return dh.make_work(self.n)

    @cached_property
    def limits(self):
        """``(qlim, coupled, coupled_lim)`` as the compiled IK and limit checks take them."""
        k = 0 if self.coupled is None else len(self.coupled)
        coupled = np.zeros((k, self.n)) if self.coupled is None else np.asarray(self.coupled, float)
        clim = np.zeros((k, 2)) if self.coupled_lim is None else np.asarray(self.coupled_lim, float)
        return np.ascontiguousarray(self.qlim), np.ascontiguousarray(coupled), np.ascontiguousarray(clim)

    # ---------------------------------------------------------------- checks
    def _q(self, q, name="q"):
        q = np.asarray(q, dtype=np.float64)
        if q.shape != (self.n,):
            raise ValueError(f"{name}: expected shape ({self.n},) for {self.name}, got {q.shape}")
        return np.ascontiguousarray(q)

    def within_limits(self, q, tol: float = 1e-9) -> bool:
        """Whether ``q`` lies inside the joint ranges (box and coupled)."""
        q = self._q(q)
        qlim, coupled, clim = self.limits
        if np.any(q < qlim[:, 0] - tol) or np.any(q > qlim[:, 1] + tol):
            return False
        if coupled.shape[0]:
            s = coupled @ q
            if np.any(s < clim[:, 0] - tol) or np.any(s > clim[:, 1] + tol):
                return False
        return True

    # ---------------------------------------------------------------- kinematics
    def fkine(self, q) -> np.ndarray:
        """Flange position in the base frame, m, shape (3,)."""
        out = np.empty(3)
        dh.fkine_into(self.chain, self._q(q), self._work, out)
        return out

    def fkine_all(self, q) -> np.ndarray:
        """Poses of the base and every DH frame, (n + 1, 4, 4); flange = ``T[-1] @ tool``."""
        dh.fkine_frames(self.chain, self._q(q), self._work)
        return self._work.T.copy()

    def jacob0(self, q) -> np.ndarray:
        """Translational Jacobian of the flange in the base frame, (3, n), m/rad."""
        J = np.empty((3, self.n))
        p = np.empty(3)
        dh.jacob0_into(self.chain, self._q(q), self._work, p, J)
        return J

    def jdot_qd(self, q, qd) -> np.ndarray:
        """Velocity-product acceleration ``Jdot(q, qd) qd`` of the flange, m/s^2, (3,)."""
        p = np.empty(3)
        a = np.empty(3)
        dh.tool_accel_into(self.chain, self._q(q), self._q(qd, "qd"), np.zeros(self.n), self._work, p, a)
        return a

    def ikine(self, p, q_near=None, *, report: bool = False):
        """Inverse kinematics of the flange position ``p`` (3-joint models only).

        The branch nearest ``q_near`` (default: the middle of the ranges) inside the joint
        ranges is returned. Targets outside the workspace or the ranges are clipped and
        reported (``report=True`` returns an :class:`IKResult` with the status), never NaN.
        """
        if self.n != 3:
            raise ValueError(
                f"ikine: {self.name} has {self.n} joints; inverse kinematics of the position is "
                "defined for the 3-joint positioning arm, e.g. puma560().locked(3)"
            )
        p = np.asarray(p, dtype=float)
        if p.shape != (3,) or not np.all(np.isfinite(p)):
            raise ValueError(f"ikine: p must be a finite (3,) position, got {p!r}")
        qn = self.qlim.mean(axis=1) if q_near is None else self._q(q_near, "q_near")
        qlim, coupled, clim = self.limits
        q = np.empty(3)
        status = ik_solve(self.ik_kind, self.ik_params, self.chain, self._work, p, qn, qlim,
                          coupled, clim, q, np.zeros((8, 3)))
        return IKResult(q, int(status)) if report else q

    # ---------------------------------------------------------------- dynamics
    def rne(self, q, qd, qdd, *, gravity: bool = True) -> np.ndarray:
        """Inverse dynamics ``M qdd + C qd + G`` (friction excluded), N m."""
        tau = np.empty(self.n)
        dh.rne_into(self.chain, self._q(q), self._q(qd, "qd"), self._q(qdd, "qdd"),
                    1.0 if gravity else 0.0, self._work, tau)
        return tau

    def inertia(self, q) -> np.ndarray:
        """Joint-space inertia matrix ``M(q)``, (n, n), kg m^2."""
        M = np.empty((self.n, self.n))
        dh.inertia_into(self.chain, self._q(q), self._work, M)
        return M

    def coriolis(self, q, qd) -> np.ndarray:
        """Coriolis and centrifugal torque ``C(q, qd) qd``, (n,), N m."""
        h = np.empty(self.n)
        dh.bias_into(self.chain, self._q(q), self._q(qd, "qd"), 0.0, self._work, h)
        return h

    def coriolis_matrix(self, q, qd) -> np.ndarray:
        """The Christoffel-symbol Coriolis matrix ``C(q, qd)``, (n, n).

        Built from the quadratic-form coefficients of ``C(q, qd) qd`` (unit and paired
        joint speeds), so that ``Mdot - 2 C`` is skew-symmetric.
        """
        q = self._q(q)
        qd = self._q(qd, "qd")
        n = self.n
        Csq = np.empty((n, n))
        for j in range(n):
            e = np.zeros(n)
            e[j] = 1.0
            Csq[:, j] = self.coriolis(q, e)
        C = Csq * qd[None, :]
        for j in range(n):
            for k in range(j + 1, n):
                e = np.zeros(n)
                e[j] = e[k] = 1.0
                g = 0.5 * (self.coriolis(q, e) - Csq[:, j] - Csq[:, k])
                C[:, j] += g * qd[k]
                C[:, k] += g * qd[j]
        return C

    def gravload(self, q) -> np.ndarray:
        """Torque that holds the arm still against gravity, (n,), N m."""
        h = np.empty(self.n)
        dh.bias_into(self.chain, self._q(q), np.zeros(self.n), 1.0, self._work, h)
        return h

    def friction(self, qd) -> np.ndarray:
        """Friction torque acting on the joints (opposes motion), (n,), N m."""
        out = np.empty(self.n)
        dh.friction_into(self.chain, self._q(qd, "qd"), out)
        return out

    def accel(self, q, qd, tau, *, friction: bool = True) -> np.ndarray:
        """Forward dynamics ``qdd = M^-1 (tau + tau_friction - C qd - G)``, rad/s^2."""
        q = self._q(q)
        qd = self._q(qd, "qd")
        tau = self._q(tau, "tau")
        M = np.empty((self.n, self.n))
        h = np.empty(self.n)
        dh.dynamics_into(self.chain, q, qd, self._work, M, h)
        rhs = tau - h + (self.friction(qd) if friction else 0.0)
        return np.linalg.solve(M, rhs)

    def com_positions(self, q) -> np.ndarray:
        """Centre of mass of every link in the base frame, (n, 3), m."""
        T = self.fkine_all(q)
        return np.einsum("nij,nj->ni", T[1:, :3, :3], self.r) + T[1:, :3, 3]

    def potential(self, q) -> float:
        """Gravitational potential energy ``-sum m_i g . p_ci``, J."""
        return float(-np.sum(self.m * (self.com_positions(q) @ np.asarray(self.gravity, float))))

    def kinetic(self, q, qd) -> float:
        """Kinetic energy ``qd^T M qd / 2``, J (motor inertia included when set)."""
        qd = self._q(qd, "qd")
        return float(0.5 * qd @ self.inertia(q) @ qd)

    # ---------------------------------------------------------------- variants
    def with_friction(self, viscous=0.0, coulomb=0.0, *, coulomb_neg=None,
                      smoothing: float | None = None) -> "DHArm":
        """A copy with joint friction ``-(viscous qd + coulomb sign(qd))`` (scalars or (n,))."""
        vis = np.broadcast_to(np.asarray(viscous, float), (self.n,)).copy()
        cp = np.broadcast_to(np.asarray(coulomb, float), (self.n,)).copy()
        cn = cp.copy() if coulomb_neg is None else np.broadcast_to(np.asarray(coulomb_neg, float), (self.n,)).copy()
        if np.any(vis < 0) or np.any(cp < 0) or np.any(cn < 0):
            raise ValueError("with_friction: viscous and Coulomb coefficients must be >= 0")
        s = self.friction_smoothing if smoothing is None else float(smoothing)
        if s <= 0:
            raise ValueError("with_friction: smoothing must be > 0 rad/s")
        return replace(self, viscous=vis, coulomb_pos=cp, coulomb_neg=cn, friction_smoothing=s)

    def without_motor_inertia(self) -> "DHArm":
        return replace(self, motor_inertia=False)

    def payload(self, mass: float) -> "DHArm":
        """A copy with a point mass (kg) at the flange origin, merged into the last link."""
        mass = float(mass)
        if not np.isfinite(mass) or mass < 0:
            raise ValueError(f"payload: mass must be a finite value >= 0 kg, got {mass}")
        if mass == 0:
            return self
        i = self.n - 1
        p = np.asarray(self.tool, float)[:3, 3]  # flange origin in the last DH frame
        m_new, r_new, I_new = _merge_bodies(self.m[i], self.r[i], self.inertia_com[i], mass, p, np.zeros((3, 3)))
        m = self.m.copy()
        r = self.r.copy()
        I = self.inertia_com.copy()
        m[i], r[i], I[i] = m_new, r_new, I_new
        return replace(self, m=m, r=r, inertia_com=I, payload_mass=self.payload_mass + mass,
                       name=f"{self.name} + {mass:g} kg payload")

    def locked(self, k: int) -> "DHArm":
        """A ``k``-joint model with joints ``k+1..n`` held at zero, riding along as rigid load.

        The locked links' masses and inertias are merged into link ``k``; the flange moves
        to the end of the locked links (``tool`` absorbs their zero-pose transforms).
        """
        n = self.n
        if not (1 <= k <= n):
            raise ValueError(f"locked: k must be between 1 and {n}, got {k}")
        if k == n:
            return self
        if not (np.allclose(self.A[k:, k:], np.eye(n - k)) and np.allclose(self.A[k:, :k], 0)
                and np.allclose(self.A[:k, k:], 0)):
            raise ValueError("locked: the trailing joints must map one-to-one onto DH joints")
        # pose of each locked frame j (> k) in frame k, at the locked joint values (user q = 0)
        T = np.eye(4)
        mk, rk, Ik = self.m[k - 1], self.r[k - 1].copy(), self.inertia_com[k - 1].copy()
        for j in range(k, n):
            T = T @ dh.link_transform(self.d[j], self.a[j], self.alpha[j], self.offset[j] + self.b[j])
            R, pj = T[:3, :3], T[:3, 3]
            mk, rk, Ik = _merge_bodies(mk, rk, Ik, self.m[j], R @ self.r[j] + pj, R @ self.inertia_com[j] @ R.T)
        m = self.m[:k].copy()
        r = self.r[:k].copy()
        I = self.inertia_com[:k].copy()
        m[k - 1], r[k - 1], I[k - 1] = mk, rk, Ik
        fr = {}
        for key in ("viscous", "coulomb_pos", "coulomb_neg"):
            v = getattr(self, key)
            fr[key] = None if v is None else np.asarray(v)[:k].copy()
        return replace(
            self,
            name=f"{self.name} (joints {k + 1}-{n} locked)",
            d=self.d[:k].copy(), a=self.a[:k].copy(), alpha=self.alpha[:k].copy(),
            offset=self.offset[:k].copy(), m=m, r=r, inertia_com=I, jm=self.jm[:k].copy(),
            qlim=self.qlim[:k].copy(), A=self.A[:k, :k].copy(), b=self.b[:k].copy(),
            tool=T @ np.asarray(self.tool, float),
            coupled=None if self.coupled is None else np.asarray(self.coupled)[:, :k].copy(),
            joint_names=tuple(self.joint_names[:k]),
            **fr,
        )

    def with_ik(self, kind: int, params) -> "DHArm":
        return replace(self, ik_kind=int(kind), ik_params=np.asarray(params, float))

    def describe(self) -> str:
        """A one-screen text summary of the model."""
        lines = [f"{self.name}: {self.n} joints, standard DH"]
        lines.append("  j      d [m]     a [m]  alpha [deg]   range [deg]        m [kg]")
        for i in range(self.n):
            lo, hi = np.degrees(self.qlim[i])
            lines.append(
                f"  {i + 1}  {self.d[i]:9.5f} {self.a[i]:9.5f}  {np.degrees(self.alpha[i]):9.1f}"
                f"   {lo:7.1f} .. {hi:6.1f}   {self.m[i]:8.4f}"
            )
        lines.append(f"  motor inertia: {'on' if self.motor_inertia else 'off'}; payload {self.payload_mass:g} kg")
        return "\n".join(lines)

    def __repr__(self) -> str:
        return f"DHArm({self.name!r}, n={self.n})"


def _merge_bodies(m1, r1, I1, m2, r2, I2):
    """Combine two rigid bodies (mass, centre of mass, inertia about it) in one frame."""
    m = m1 + m2
    if m <= 0:
        return 0.0, np.zeros(3), np.zeros((3, 3))
    r1 = np.asarray(r1, float)
    r2 = np.asarray(r2, float)
    c = (m1 * r1 + m2 * r2) / m

    def shift(mass, I, d):
        return I + mass * (np.dot(d, d) * np.eye(3) - np.outer(d, d))

    I = shift(m1, I1, r1 - c) + shift(m2, I2, r2 - c)
    return m, c, 0.5 * (I + I.T)
