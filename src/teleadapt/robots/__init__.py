"""Robot models: a general standard-DH chain and the paper's two arms.

>>> from teleadapt.robots import puma560, omni
>>> arm = puma560().locked(3)
"""

from teleadapt.robots.arm import DHArm, IKResult
from teleadapt.robots.ik import IK_JOINT_LIMIT, IK_OK, IK_UNREACHABLE, status_text
from teleadapt.robots.omni import omni
from teleadapt.robots.puma560 import puma560

__all__ = ["DHArm", "IKResult", "puma560", "omni", "IK_OK", "IK_UNREACHABLE", "IK_JOINT_LIMIT", "status_text"]
