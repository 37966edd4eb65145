"""The resolution of every value in metres (and every rotation) the generator writes.

Positions are rounded to :data:`POSITION_QUANTUM_M` where the world state is sampled (the
ego's and the pedestrians' positions at any time) and where an annotation is made, before
anything is written or rendered from them. A value computed through another CPU code path
(vectorised ``sin``, fused multiply-adds) differs from ours in its last bits only, about
1e-14 m, so it rounds to the same multiple of 0.1 mm except with a probability of about
1e-10 per value: the tables, and so the dataset fingerprint, are the same on every machine.
Written rotations (unit quaternions) are rounded to :data:`QUATERNION_QUANTUM` per component
for the same reason; 1e-8 is 2e-8 rad, far below anything a camera resolves.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from benchmark.protocol import NDArrayF64

POSITION_QUANTUM_M = 1e-4
QUATERNION_QUANTUM = 1e-8
# Rounding x * steps and dividing by the whole number of steps gives the double nearest to
# k quanta, which JSON writes in its shortest decimal form (283.5554, not 283.55540000000002).
_STEPS_PER_M = round(1 / POSITION_QUANTUM_M)
_STEPS_PER_UNIT = round(1 / QUATERNION_QUANTUM)


def quantise_m(values: ArrayLike) -> NDArrayF64:
    """Metres -> the nearest multiples of :data:`POSITION_QUANTUM_M` (any shape)."""
    return np.round(np.asarray(values, dtype=np.float64) * _STEPS_PER_M) / _STEPS_PER_M


def quantise_quaternion(quaternion: ArrayLike) -> list[float]:
    """A (4,) quaternion as written: each component to :data:`QUATERNION_QUANTUM`."""
    q = np.asarray(quaternion, dtype=np.float64)
    return [float(v) for v in np.round(q * _STEPS_PER_UNIT) / _STEPS_PER_UNIT]
