"""Small-strain (geometrically linear) isotropic elasticity: Abaqus' NLGEOM=OFF, for verification.

P = lambda tr(eps) I + 2 mu eps with eps = sym(F) - I. Not frame-indifferent (a rigid rotation
gives stress), so use it only where linear theory is the reference: Hertz contact at strains
where St Venant-Kirchhoff and neo-Hookean already depart from Hooke's law (a 100 N sphere on a
25 MPa block reaches about 13 % strain, where St Venant-Kirchhoff is some 20 % softer in
compression than the linear law Hertz assumes).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import taichi as ti

from .isotropic import LameMaterial


@ti.func
def linear_pk1(F, a, p):
    eps = 0.5 * (F + F.transpose()) - ti.Matrix.identity(float, 3)
    return p[0] * eps.trace() * ti.Matrix.identity(float, 3) + 2.0 * p[1] * eps


@ti.func
def linear_energy(F, a, p):
    eps = 0.5 * (F + F.transpose()) - ti.Matrix.identity(float, 3)
    return 0.5 * p[0] * eps.trace() ** 2 + p[1] * (eps * eps).sum()


@dataclass(frozen=True)
class LinearElastic(LameMaterial):
    """Small-strain isotropic elasticity: E (MPa), nu, density (tonne/mm^3). Verification only."""

    ti_pk1 = staticmethod(linear_pk1)
    ti_energy = staticmethod(linear_energy)

    def pk1_np(self, F: np.ndarray, fibre: np.ndarray | None = None) -> np.ndarray:
        lam, mu = self.params()
        eps = 0.5 * (F + np.swapaxes(F, -1, -2)) - np.eye(3)
        return lam * np.trace(eps, axis1=-2, axis2=-1)[..., None, None] * np.eye(3) + 2.0 * mu * eps

    def energy_np(self, F: np.ndarray, fibre: np.ndarray | None = None) -> np.ndarray:
        lam, mu = self.params()
        eps = 0.5 * (F + np.swapaxes(F, -1, -2)) - np.eye(3)
        return 0.5 * lam * np.trace(eps, axis1=-2, axis2=-1) ** 2 + mu * np.einsum("...ij,...ij->...", eps, eps)
