"""The leader: SensAble PHANTOM Omni (Geomagic Touch), its three actuated joints.

Kinematics (``shared/reference/omni_params.json``): ``L1 = L2 = 0.135`` m after
Jarillo-Silva et al. (CERMA 2009). The third joint is *absolute* (parallel drive): ``q3``
is the forearm angle from the downward vertical, not relative to the upper arm. The
model is an exact serial chain in DH angles ``q_dh = A q + b`` with
``q_dh3 = q3 - q2 - pi/2``; dynamics are transformed with the constant map.

Frames:

* *device frame* (OpenHaptics style, paper eq. 6): x right, y up, z toward the user,
  origin ``L3`` below and ``L4`` in front of the shoulder;
* *corrected frame* (paper eq. 5): axes aligned with the PUMA560 base (x forward along
  the arm's reach, z up), origin at the shoulder (joint 1 and 2 axes). ``fkine`` works
  here, and so do the workspace mapping and the loop.

Inertial parameters: no trustworthy published set exists for the Omni; these are
physically plausible values from link masses and geometry (see ``docs/model.md``), checked
against the order of magnitude of an identified 2-DOF Omni model (shoulder inertia about
1.9e-3 kg m^2). Replace them with :func:`omni` arguments.
"""

from __future__ import annotations

import numpy as np

from teleadapt.robots.arm import DHArm
from teleadapt.robots.ik import IK_OMNI

__all__ = [
    "omni",
    "OMNI_L1",
    "OMNI_L2",
    "OMNI_L3",
    "OMNI_L4",
    "OMNI_QLIM",
    "OMNI_ELBOW_REL_LIM",
    "device_position",
    "device_to_corrected",
    "corrected_to_device",
]

OMNI_L1 = 0.135
OMNI_L2 = 0.135
OMNI_L3 = 0.025
OMNI_L4 = 0.170

#: Joint ranges, rad: waist, shoulder (WPI-AIM ros_geomagic URDF), and the absolute q3
#: range that those and the relative elbow range imply.
OMNI_QLIM = np.array([[-0.98, 0.98], [0.0, 1.75], [-0.81, 1.75 + 1.25]])
#: Elbow range relative to the upper arm, ``q3 - q2``, rad (URDF elbow joint).
OMNI_ELBOW_REL_LIM = np.array([-0.81, 1.25])

#: Plausible inertial parameters (see docs/model.md): turret, upper arm, forearm with
#: gimbal and stylus. Masses kg; centres of mass in each DH frame, m; inertia about the
#: centre of mass [Ixx, Iyy, Izz], kg m^2; reflected motor and capstan inertia, kg m^2.
OMNI_MASS = (0.20, 0.05, 0.075)
OMNI_COM = ((0.0, -0.03, 0.0), (-OMNI_L1 / 2, 0.0, 0.0), (-0.035, 0.0, 0.0))
OMNI_INERTIA = ((1.5e-4, 1.5e-4, 1.5e-4), (1.0e-6, 7.6e-5, 7.6e-5), (2.0e-5, 8.0e-5, 8.0e-5))
OMNI_JM = (5.0e-4, 2.5e-4, 2.5e-4)

IK_MARGIN = 1e-9

#: rotation part of eq. 5, Rz(pi/2) Rx(pi/2): device axes -> corrected axes
_R_EQ5 = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])


def omni(
    *,
    motor_inertia: bool = True,
    mass=OMNI_MASS,
    com=OMNI_COM,
    inertia=OMNI_INERTIA,
    jm=OMNI_JM,
    L1: float = OMNI_L1,
    L2: float = OMNI_L2,
) -> DHArm:
    """The PHANTOM Omni's three actuated joints in the corrected frame (eq. 5).

    Joint coordinates: ``q1`` waist yaw, ``q2`` upper-arm elevation (up positive),
    ``q3`` absolute forearm angle from the downward vertical. At ``q = 0`` the upper arm
    is horizontal and the forearm hangs down (an "L"); the tip is at ``(L1, 0, -L2)``.

    Parameters
    ----------
    motor_inertia : bool
        Add the reflected motor and capstan inertia ``jm`` (default on).
    mass, com, inertia, jm
        Replace the plausible inertial parameters (see the module docstring).
    L1, L2 : float
        Upper-arm and forearm lengths, m.
    """
    inertia = np.array([np.diag(x) for x in inertia])
    return DHArm.build(
        name="PHANTOM Omni",
        d=[0.0, 0.0, 0.0],
        a=[0.0, L1, L2],
        alpha=[np.pi / 2, 0.0, 0.0],
        m=mass,
        r=com,
        inertia=inertia,
        jm=jm,
        qlim=OMNI_QLIM,
        A=[[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, -1.0, 1.0]],
        b=[0.0, 0.0, -np.pi / 2],
        coupled=np.array([[0.0, -1.0, 1.0]]),
        coupled_lim=OMNI_ELBOW_REL_LIM[None, :].copy(),
        motor_inertia=motor_inertia,
        ik_kind=IK_OMNI,
        ik_params=np.array([L1, L2, IK_MARGIN]),
        joint_names=("waist", "shoulder", "elbow (absolute)"),
    )


def device_position(q, *, L1=OMNI_L1, L2=OMNI_L2, L3=OMNI_L3, L4=OMNI_L4) -> np.ndarray:
    """Stylus-gimbal position in the Omni's own device frame (eq. 6), m.

    ``p = (s1 R, L3 + L1 s2 - L2 c3, -L4 + c1 R)`` with ``R = L1 c2 + L2 s3`` (x right, y up,
    z toward the user; q1 positive toward +x).
    """
    q = np.asarray(q, dtype=float)
    c1, s1 = np.cos(q[..., 0]), np.sin(q[..., 0])
    R = L1 * np.cos(q[..., 1]) + L2 * np.sin(q[..., 2])
    return np.stack([s1 * R, L3 + L1 * np.sin(q[..., 1]) - L2 * np.cos(q[..., 2]), -L4 + c1 * R], axis=-1)


def device_to_corrected(p_device, *, L3=OMNI_L3, L4=OMNI_L4) -> np.ndarray:
    """Eq. 5: device frame -> frame aligned with the PUMA560 base, origin at the shoulder.

    ``p' = Rz(pi/2) Rx(pi/2) (p + (0, -L3, L4))``. The paper prints the shift as
    ``Tr_z(L4) Tr_x(L3)``; with Silva's device frame the offsets sit on y and z, so the
    shift that puts the origin on the shoulder is used (see docs/model.md).
    """
    p = np.asarray(p_device, dtype=float) + np.array([0.0, -L3, L4])
    return p @ _R_EQ5.T


def corrected_to_device(p_corrected, *, L3=OMNI_L3, L4=OMNI_L4) -> np.ndarray:
    """Inverse of :func:`device_to_corrected`."""
    p = np.asarray(p_corrected, dtype=float) @ _R_EQ5
    return p - np.array([0.0, -L3, L4])
