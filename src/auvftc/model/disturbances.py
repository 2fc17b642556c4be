"""Seeded disturbances (SPEC §1, thesis Ch. 2.3): current drift, process and
measurement noise.

Every random quantity draws from its own stream spawned from one seed
(numpy SeedSequence), so switching one disturbance off does not change the others
and the same seed always gives the same realisation. The streams are auvftc's own
(:mod:`auvftc.model.random`, SPEC §1 "Random streams": numpy's PCG64 with a ziggurat
whose tables the standalone C FMUs share), so a C plant draws the same numbers.
"""

from __future__ import annotations

import math

import numpy as np

from .random import Stream

#: Measurement noise standard deviations of SPEC §1: Rn = diag(std)^2 [m, m, rad, m/s, m/s, rad/s].
MEAS_STD_THESIS = (5e-2, 5e-2, 5e-2, 1e-2, 1e-2, 1e-2)

#: Names of the independent random streams, in spawn order (do not reorder: it fixes
#: which stream each disturbance gets for a given seed).
STREAMS = ("measurement", "drift", "process")


def streams(seed: int) -> dict[str, Stream]:
    """One independent stream per disturbance, all from ``seed``: stream k (in the order
    of STREAMS) is that of ``numpy.random.SeedSequence(seed).spawn(3)[k]``
    (:class:`auvftc.model.random.Stream`, PCG64 seeded as numpy.random.PCG64 is)."""
    children = np.random.SeedSequence(seed).spawn(len(STREAMS))
    return {name: Stream.from_seed_sequence(child) for name, child in zip(STREAMS, children)}


def drift_step(d_c: np.ndarray, sigma: float, bound: float, h: float,
               rng: Stream) -> np.ndarray:
    """One step of the bounded random-walk current drift force (eq. 2.19–2.20).

    d_c (3,) NED force [N, N, N·m] (third component 0); ``d_c_dot = omega_d`` with white
    omega_d of intensity sigma [N/sqrt(s)], so the increment over h [s] is
    N(0, sigma^2 h) per horizontal axis. The horizontal magnitude is then projected onto
    the disc of radius ``bound`` [N]. Always draws two normals from ``rng`` (the "drift"
    stream; even if sigma = 0) so the stream stays aligned across settings.
    """
    inc = rng.standard_normal(2) * (sigma * math.sqrt(h))
    out = np.array([d_c[0] + inc[0], d_c[1] + inc[1], 0.0])
    mag = math.hypot(out[0], out[1])
    if mag > bound:
        out[:2] *= bound / mag
    return out


def measurement(x: np.ndarray, std: np.ndarray, rng: Stream) -> np.ndarray:
    """y = x + n, n ~ N(0, diag(std)^2) (SPEC §1); x, std (6,). Draws x.size normals from
    ``rng`` (the "measurement" stream), also where std is 0."""
    return x + rng.standard_normal(x.shape[0]) * std


def process_force(std: np.ndarray, rng: Stream) -> np.ndarray:
    """A body-frame process force sample w (3,) ~ N(0, diag(std)^2) [N, N, N·m],
    held over one communication step; draws three normals from ``rng`` (the "process"
    stream), also where std is 0."""
    return rng.standard_normal(3) * std
