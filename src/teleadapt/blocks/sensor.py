"""The follower's force sensor (``F^_e`` of eq. 30, noise ``v ~ N(0, V_f)`` of eq. 34) and
the run's random generator.

The sensor adds white Gaussian noise of standard deviation ``noise_std`` to the force the
follower exerts on the objects. The noise comes from a generator that lives in the run's
state (xoshiro256**, Blackman and Vigna 2018, seeded by SplitMix64; normals by the
Box-Muller transform), so that a run's noise depends only on its scenario and seed: a
resumed state continues the same stream, two runs interleaved in one thread or run in
parallel threads do not disturb each other.

Inputs, outputs, state and parameters

=============  =====  ======  =======================================================
name           unit   kind    meaning
=============  =====  ======  =======================================================
``F_e``        N      input   force the follower exerts on the objects (eq. 4)
``F_em``       N      output  measured force
``rng``        -      state   (4,) uint64 xoshiro256** state
``spare``      -      state   (2,) [have a spare normal, its value] (Box-Muller)
``noise_std``  N      param   standard deviation of the noise (0: a perfect sensor)
``bias``       N      param   (3,) constant offset of the raw reading (issue 12)
``drift``      N/s    param   (3,) rate at which the offset grows (issue 12)
``tare_mode``  -      param   0 none, 1 tare once in free space at the start, 2 also track
                              the offset while the axis is free (see below)
``tare``       N      state   (5, 3): tare offset, start sum, start count, averaged raw
                              reading, the offset's lag per unit drift rate (s; the
                              reference re-tares an axis it releases by position,
                              :mod:`teleadapt.blocks.selection`, and zeroes that lag)
=============  =====  ======  =======================================================

Bias, drift and taring (issue 12). The raw reading is ``F_e + noise + bias + drift t``. The
sensor reports ``F_em = raw - offset``. With ``tare_mode = 1`` the offset is the mean raw
reading over the first ``tare_time`` seconds (the follower starts in free space), as a user
tares a wrist sensor before a session. With ``tare_mode = 2`` the offset then keeps following
the raw reading (first-order, time constant ``tare_tau``) on every axis that is free (no
contact registered, ``sel == 0``), where the follower does not move into its object
(``n Xd_f <= tare_still_speed``) and where the tared reading (averaged over 20 samples, so that noise does not
leave the band) stays within ``tare_band`` of zero: drift that grows while nothing is touched is taken out before it reads as a contact.
A contact is a force that grows with the follower's motion into the object, or grows faster
than the tracker: a drift of ``r`` N/s leaves a lag of ``r tare_tau`` (0.05 N/s, 2 s: 0.1 N).
The fifth row is the offset's lag behind a drift of unit rate, in seconds: it grows by ``dt``
each tick and, while the offset tracks, shrinks with it (``L <- (L + dt)(1 - dt / tare_tau)``;
``(N - 1) dt / 2`` after the start window's ``N`` samples, ``t`` with no taring). A drift of
``r`` N/s leaves exactly ``r L`` in the tared reading; the reference learns ``r`` from the
estimate's offset walk through a contact (:mod:`teleadapt.blocks.reference`).

Streams: the sensor's generator is seeded with ``seed_stream(seed, STREAM_SENSOR)``;
other blocks that need random numbers take other stream numbers.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit

__all__ = ["SensorParams", "SensorState", "sensor_params", "sensor_state", "sensor_step", "sensor_read", "rng_state",
           "rng_uniform", "rng_normal", "seed_stream", "STREAM_SENSOR"]

STREAM_SENSOR = 3
_BAND_WINDOW = 20.0  # samples of the raw reading's average that the tracked tare's band tests
_MASK = (1 << 64) - 1


class SensorParams(NamedTuple):
    noise_std: float  # N
    bias: np.ndarray = np.zeros(3)  # (3,) N
    drift: np.ndarray = np.zeros(3)  # (3,) N/s
    tare_mode: int = 0  # 0 none, 1 at the start, 2 start and track while free
    tare_time: float = 0.2  # s
    tare_tau: float = 2.0  # s
    tare_band: float = 0.3  # N
    tare_still_speed: float = 1.0e-3  # m/s
    dt: float = 0.001  # s


class SensorState(NamedTuple):
    rng: np.ndarray  # (4,) uint64
    spare: np.ndarray  # (2,) float64
    tare: np.ndarray = np.zeros((5, 3))  # offset, start sum, start count, raw, lag per unit drift rate; replaced per run


def _splitmix64(x: int) -> tuple[int, int]:
    x = (x + 0x9E3779B97F4A7C15) & _MASK
    z = x
    z = ((z ^ (z >> 30)) * 0xBF58476D1CE4E5B9) & _MASK
    z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) & _MASK
    return x, z ^ (z >> 31)


def seed_stream(seed: int, stream: int) -> int:
    """The 64-bit seed of random stream ``stream`` of a run seeded with ``seed``."""
    _, z = _splitmix64(((int(seed) & _MASK) * 0x9E3779B97F4A7C15 + int(stream)) & _MASK)
    return z


def rng_state(seed: int) -> np.ndarray:
    """A xoshiro256** state from a 64-bit seed (SplitMix64 expansion, never all zero)."""
    x = int(seed) & _MASK
    out = np.zeros(4, np.uint64)
    for i in range(4):
        x, z = _splitmix64(x)
        out[i] = z
    if not out.any():
        out[0] = 1
    return out


def sensor_params(noise_std: float = 0.0, *, bias=0.0, drift=0.0, tare: str = "none", tare_time: float = 0.2,
                  tare_tau: float = 2.0, tare_band: float = 0.3, tare_still_speed: float = 1.0e-3,
                  dt: float = 0.001) -> SensorParams:
    if not (np.isfinite(noise_std) and noise_std >= 0.0):
        raise ValueError(f"sensor.noise_std: must be a finite number >= 0 N, got {noise_std}")
    b = np.broadcast_to(np.asarray(bias, float), (3,)).copy()
    d = np.broadcast_to(np.asarray(drift, float), (3,)).copy()
    if not (np.all(np.isfinite(b)) and np.all(np.isfinite(d))):
        raise ValueError(f"sensor.bias / sensor.drift: must be finite, got {bias!r}, {drift!r}")
    modes = {"none": 0, "start": 1, "track": 2}
    if tare not in modes:
        raise ValueError(f"sensor.tare: must be one of {sorted(modes)}, got {tare!r}")
    for name, v in (("tare_time", tare_time), ("tare_tau", tare_tau), ("tare_band", tare_band), ("dt", dt)):
        if not (np.isfinite(v) and v > 0.0):
            raise ValueError(f"sensor.{name}: must be a finite number > 0, got {v}")
    return SensorParams(float(noise_std), b, d, modes[tare], float(tare_time), float(tare_tau), float(tare_band),
                        float(tare_still_speed), float(dt))


def sensor_state(seed: int) -> SensorState:
    """The sensor's generator for a run seeded with ``seed``."""
    return SensorState(rng_state(seed_stream(seed, STREAM_SENSOR)), np.zeros(2), np.zeros((5, 3)))


@njit(cache=True)
def _rotl(x, k):
    return (x << np.uint64(k)) | (x >> np.uint64(64 - k))


@njit(cache=True)
def rng_next(s):
    """Next 64-bit output of xoshiro256** (state ``s``, (4,) uint64, updated in place)."""
    result = _rotl(s[1] * np.uint64(5), 7) * np.uint64(9)
    t = s[1] << np.uint64(17)
    s[2] ^= s[0]
    s[3] ^= s[1]
    s[1] ^= s[2]
    s[0] ^= s[3]
    s[2] ^= t
    s[3] = _rotl(s[3], 45)
    return result


@njit(cache=True)
def rng_uniform(s):
    """A double in [0, 1) from the top 53 bits."""
    return np.float64(rng_next(s) >> np.uint64(11)) * (1.0 / 9007199254740992.0)


@njit(cache=True)
def rng_normal(s, spare):
    """A standard normal deviate (Box-Muller; the second of each pair is kept in ``spare``)."""
    if spare[0] > 0.0:
        spare[0] = 0.0
        return spare[1]
    u1 = 1.0 - rng_uniform(s)  # (0, 1]
    u2 = rng_uniform(s)
    r = np.sqrt(-2.0 * np.log(u1))
    th = 2.0 * np.pi * u2
    spare[0] = 1.0
    spare[1] = r * np.sin(th)
    return r * np.cos(th)


@njit(cache=True)
def sensor_step(p, s, F_e, F_em):
    """``F_em = F_e + noise + bias`` on the three axes (no drift, no taring: time 0)."""
    std = p.noise_std
    rng = s.rng
    spare = s.spare
    for i in range(3):
        noise = std * rng_normal(rng, spare) if std > 0.0 else 0.0
        F_em[i] = F_e[i] + noise + p.bias[i]


@njit(cache=True)
def sensor_read(p, rng, spare, tare, F_e, F_em, t, sel, Xd_f, normal):
    """The reading at time ``t``: raw ``F_e + noise + bias + drift t``, minus the tare offset.

    ``sel`` (selection state of the last tick), ``Xd_f`` and ``normal`` decide where the
    offset may follow the raw reading (``tare_mode = 2``, module docstring).
    """
    std = p.noise_std
    mode = p.tare_mode
    for i in range(3):
        noise = std * rng_normal(rng, spare) if std > 0.0 else 0.0
        raw = F_e[i] + noise + (p.bias[i] + p.drift[i] * t)
        if t == 0.0:
            tare[3, i] = raw
        else:
            tare[3, i] += (raw - tare[3, i]) * (1.0 / _BAND_WINDOW)  # average for the band test
        if mode > 0:
            if t < p.tare_time:
                tare[1, i] += raw
                tare[2, i] += 1.0
                tare[0, i] = tare[1, i] / tare[2, i]
                tare[4, i] = 0.5 * (tare[2, i] - 1.0) * p.dt
            elif mode == 2 and sel[i] == 0.0 and normal[i] * Xd_f[i] <= p.tare_still_speed \
                    and abs(tare[3, i] - tare[0, i]) < p.tare_band:
                tare[0, i] += (raw - tare[0, i]) * (p.dt / p.tare_tau)
                tare[4, i] = (tare[4, i] + p.dt) * (1.0 - p.dt / p.tare_tau)
            else:
                tare[4, i] += p.dt
            F_em[i] = raw - tare[0, i]
        else:
            tare[4, i] = t  # no taring: all the drift since the start is in the reading
            F_em[i] = raw
