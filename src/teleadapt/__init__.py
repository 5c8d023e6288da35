"""teleadapt: the online-admittance teleoperation paper as software.

Leader PHANTOM Omni, follower PUMA560, WRLS-adaptive admittance and neural compensators.
"""

__version__ = "0.1.0"

from teleadapt import _cache

_cache.ensure_fresh()
