"""Damping schemes for dynamic relaxation, each a small class with an on-device update.

Every scheme has ``dt_fraction``, the fraction of the model's stable step it runs at, and sets, once
per step, the mass-proportional damping coefficient c (1/s) used by the central-difference update
v+ = ((1 - c dt/2) v- + dt M^-1 r) / (1 + c dt/2), and may ask for the velocities to be reset.
``sums`` holds per-step sums (see :mod:`tiknee.solver.kernels`).
"""


from dataclasses import dataclass

import taichi as ti

from .launch import kernel
from .kernels import Sum
from .types import REAL


@dataclass(frozen=True)
class FixedDamping:
    """Constant mass-proportional damping c (1/s); critical for a mode of circular frequency c/2."""

    c: float

    name = "fixed"
    dt_fraction = 1.0

    def update(self, sums, dt: float) -> None:
        _fixed(sums, self.c)


@dataclass(frozen=True)
class AdaptiveDamping:
    """Adaptive dynamic relaxation: c = 2 omega0, omega0^2 the Rayleigh quotient of the step's motion.

    omega0^2 = (du . df) / (du . M du) with du = dt v the last displacement increment and df the
    change of internal force it caused (the secant stiffness along the motion; Underwood 1983,
    "Dynamic relaxation", in Computational Methods for Transient Analysis, Eq. 60, in its
    global Rayleigh-quotient form). As the fast modes die out the motion is dominated by the
    slowest mode, so c tends to critical damping of the lowest mode without tuning. While the
    motion gives no positive estimate the previous value is kept.
    """

    name = "adaptive"
    dt_fraction = 1.0

    def update(self, sums, dt: float) -> None:
        _adaptive(sums, dt)


@dataclass(frozen=True)
class KineticDamping:
    """Kinetic damping (Cundall 1976; Topping and Khan 1996): no viscosity; all velocities are set to
    zero whenever the total kinetic energy passes a peak.

    The restart after a reset is a half step from rest, v+ = (dt/2) M^-1 r (Topping and Khan 1996),
    which keeps every reset pattern stable below the central-difference limit; a full step from
    rest is not (resets every second step would multiply a mode's error by 1 - 3a + a^2,
    a = (omega dt)^2, unstable for 1 < a < 2).
    """

    name = "kinetic"
    dt_fraction = 1.0

    def update(self, sums, dt: float) -> None:
        _kinetic(sums)


@kernel
def _fixed(sums: REAL, c: float):
    sums[Sum.C] = c
    sums[Sum.RESET] = 0.0


@kernel
def _adaptive(sums: REAL, dt: float):
    mv2 = sums[Sum.MV2]
    vdf = sums[Sum.VDF]
    if mv2 > 0.0 and vdf > 0.0:
        sums[Sum.C] = ti.min(2.0 * ti.sqrt(vdf / (dt * mv2)), 2.0 / dt)
    sums[Sum.RESET] = 0.0


@kernel
def _kinetic(sums: REAL):
    sums[Sum.C] = 0.0
    ke = sums[Sum.KE]
    sums[Sum.RESET] = 0.0
    if ke < sums[Sum.KE_PREV]:
        sums[Sum.RESET] = 1.0
        sums[Sum.KE_PREV] = 0.0
    else:
        sums[Sum.KE_PREV] = ke
