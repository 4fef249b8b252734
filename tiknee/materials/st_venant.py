"""Isotropic St Venant-Kirchhoff solid: linear elasticity that stays right under large rotation.

S = lambda tr(E) I + 2 mu E with the Green-Lagrange strain E = (F^T F - I)/2, P = F S.
Chosen over a corotational law because it is hyperelastic (an exact energy, so the explicit
integrator's energy balance can be checked), frame-indifferent for any rotation, needs no polar
decomposition in the element loop, and equals Hooke's law to first order in strain. Its known
weakness, softening under compression beyond about 30 % strain, lies outside the strains of bone
and cartilage in the knee (a few percent to about 20 %).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import taichi as ti

from .isotropic import LameMaterial


@ti.func
def st_venant_pk1(F, a, p):
    """PK1 stress (3x3, MPa) for params p = (lambda, mu); a (fibre) is unused."""
    E = 0.5 * (F.transpose() @ F - ti.Matrix.identity(float, 3))
    S = p[0] * E.trace() * ti.Matrix.identity(float, 3) + 2.0 * p[1] * E
    return F @ S


@ti.func
def st_venant_energy(F, a, p):
    """Strain energy density (MPa) for params p = (lambda, mu)."""
    E = 0.5 * (F.transpose() @ F - ti.Matrix.identity(float, 3))
    return 0.5 * p[0] * E.trace() ** 2 + p[1] * (E * E).sum()


@dataclass(frozen=True)
class StVenantKirchhoff(LameMaterial):
    """Isotropic linear elastic (St Venant-Kirchhoff) material: E (MPa), nu, density (tonne/mm^3)."""

    ti_pk1 = staticmethod(st_venant_pk1)
    ti_energy = staticmethod(st_venant_energy)

    def pk1_np(self, F: np.ndarray, fibre: np.ndarray | None = None) -> np.ndarray:
        """NumPy twin of :func:`st_venant_pk1`; F (..., 3, 3) -> P (..., 3, 3)."""
        lam, mu = self.params()
        E = 0.5 * (np.swapaxes(F, -1, -2) @ F - np.eye(3))
        trE = np.trace(E, axis1=-2, axis2=-1)[..., None, None]
        return F @ (lam * trE * np.eye(3) + 2.0 * mu * E)

    def energy_np(self, F: np.ndarray, fibre: np.ndarray | None = None) -> np.ndarray:
        """NumPy twin of :func:`st_venant_energy`."""
        lam, mu = self.params()
        E = 0.5 * (np.swapaxes(F, -1, -2) @ F - np.eye(3))
        return 0.5 * lam * np.trace(E, axis1=-2, axis2=-1) ** 2 + mu * np.einsum("...ij,...ij->...", E, E)
