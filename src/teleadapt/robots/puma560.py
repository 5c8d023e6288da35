"""The follower: Unimation PUMA560 (paper section 2.3, table 1).

Kinematics are the paper's table 1 (standard DH with ``d1 = 0``: the base frame sits at
the shoulder). Dynamics are the Armstrong (1986) parameters in Corke's standard-DH form,
as in robotics-toolbox-python ``models/DH/Puma560.py`` and MATLAB ``mdl_puma560.m``
(Corke & Armstrong-Helouvry, "A search for consensus among model parameters reported
for the PUMA 560 robot", ICRA 1994). The table is copied in
``shared/reference/puma560_params.json`` with its sources.
"""

from __future__ import annotations

import numpy as np

from teleadapt.robots.arm import DHArm
from teleadapt.robots.ik import IK_PUMA3

__all__ = ["puma560", "PUMA560_TABLE1", "QN", "QZ", "QR", "QS", "IK_MARGIN"]

_DEG = np.pi / 180.0

#: Paper table 1: (d, a, alpha, range in degrees)
PUMA560_TABLE1 = (
    (0.0, 0.0, np.pi / 2, (-160.0, 160.0)),
    (0.0, 0.4318, 0.0, (-225.0, 45.0)),
    (0.15005, 0.0203, -np.pi / 2, (-45.0, 255.0)),
    (0.4318, 0.0, np.pi / 2, (-110.0, 170.0)),
    (0.0, 0.0, -np.pi / 2, (-100.0, 100.0)),
    (0.0, 0.0, 0.0, (-266.0, 266.0)),
)

# Armstrong/Corke dynamics: mass kg, centre of mass in the link frame m,
# inertia about it [Ixx, Iyy, Izz] kg m^2 (products zero), motor inertia Jm kg m^2, gear G
_MASS = (0.0, 17.4, 4.8, 0.82, 0.34, 0.09)
_COM = (
    (0.0, 0.0, 0.0),
    (-0.3638, 0.006, 0.2275),
    (-0.0203, -0.0141, 0.070),
    (0.0, 0.019, 0.0),
    (0.0, 0.0, 0.0),
    (0.0, 0.0, 0.032),
)
_INERTIA = (
    (0.0, 0.35, 0.0),
    (0.13, 0.524, 0.539),
    (0.066, 0.086, 0.0125),
    (1.8e-3, 1.3e-3, 1.8e-3),
    (0.3e-3, 0.4e-3, 0.3e-3),
    (0.15e-3, 0.15e-3, 0.04e-3),
)
_JM = (200e-6, 200e-6, 200e-6, 33e-6, 33e-6, 33e-6)
_GEAR = (-62.6111, 107.815, -53.7063, 76.0364, 71.923, 76.686)
#: motor-side viscous friction B (N m s/rad) and Coulomb friction Tc+ / Tc- (N m)
MOTOR_VISCOUS = (1.48e-3, 0.817e-3, 1.38e-3, 71.2e-6, 82.6e-6, 36.7e-6)
MOTOR_COULOMB = (
    (0.395, -0.435),
    (0.126, -0.071),
    (0.132, -0.105),
    (11.2e-3, -16.9e-3),
    (9.26e-3, -14.5e-3),
    (3.96e-3, -10.5e-3),
)

#: named configurations (rad), after the toolbox
QZ = np.zeros(6)
QR = np.array([0.0, np.pi / 2, -np.pi / 2, 0.0, 0.0, 0.0])
QS = np.array([0.0, 0.0, -np.pi / 2, 0.0, 0.0, 0.0])
QN = np.array([0.0, np.pi / 4, np.pi, 0.0, np.pi / 4, 0.0])

#: relative tolerance at the fully stretched/folded shells (numerical only; singularity
#: guards live in the loop)
IK_MARGIN = 1e-9


def gear_ratios() -> np.ndarray:
    return np.array(_GEAR)


def toolbox_friction():
    """Link-side friction of the Armstrong/Corke model: ``(viscous, coulomb+, coulomb-)``.

    ``viscous = G^2 B``, ``coulomb+ = |G| Tc+``, ``coulomb- = |G| |Tc-|``.
    """
    G = np.array(_GEAR)
    B = np.array(MOTOR_VISCOUS)
    Tc = np.array(MOTOR_COULOMB)
    return G**2 * B, np.abs(G) * Tc[:, 0], np.abs(G) * np.abs(Tc[:, 1])


def puma560(*, motor_inertia: bool = True) -> DHArm:
    """The PUMA560: 6 joints, paper table 1 kinematics (d1 = 0), Armstrong/Corke dynamics.

    Parameters
    ----------
    motor_inertia : bool
        Add the reflected motor inertia ``G^2 Jm`` to the joint-space inertia (default on,
        as the toolbox does).

    Returns
    -------
    DHArm
        No friction (add it with :meth:`DHArm.with_friction`). ``.locked(3)`` is the
        paper's positioning arm with the analytic inverse kinematics.
    """
    d = [row[0] for row in PUMA560_TABLE1]
    a = [row[1] for row in PUMA560_TABLE1]
    alpha = [row[2] for row in PUMA560_TABLE1]
    qlim = np.array([row[3] for row in PUMA560_TABLE1]) * _DEG
    inertia = np.array([np.diag(x) for x in _INERTIA])
    jm = np.array(_GEAR) ** 2 * np.array(_JM)
    return DHArm.build(
        name="PUMA560",
        d=d,
        a=a,
        alpha=alpha,
        m=_MASS,
        r=_COM,
        inertia=inertia,
        jm=jm,
        qlim=qlim,
        motor_inertia=motor_inertia,
        ik_kind=IK_PUMA3,
        # wrist centre geometry: a2, a3, d3, d4, reach margin
        ik_params=np.array([a[1], a[2], d[2], d[3], IK_MARGIN]),
        joint_names=("waist", "shoulder", "elbow", "wrist roll", "wrist pitch", "wrist yaw"),
    )
