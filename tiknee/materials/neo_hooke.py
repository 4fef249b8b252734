"""Compressible neo-Hookean solid in the Abaqus form.

W = C10 (I1bar - 3) + (J - 1)^2 / D1, with I1bar = J^(-2/3) tr(F^T F) (Abaqus Theory Manual,
"Hyperelastic material behavior"; Mootanah et al. 2014 Eqs. 1-4 for C10 and D1 from E and nu).
First Piola-Kirchhoff stress:
P = 2 C10 J^(-2/3) (F - I1/3 F^-T) + (2/D1) J (J - 1) F^-T.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import taichi as ti

from .checks import require_poisson, require_positive
from .conversions import bulk_shear_from_e_nu, c10_d1_from_e_nu
from .ti_math import cofactor, inv_cbrt


@ti.func
def neo_hooke_pk1(F, a, p):
    """PK1 stress (3x3, MPa) for params p = (C10, D1); a (fibre) is unused.

    With cof(F) = J F^-T and y = J^(-1/3) (so 1/J = y^3, no division):
    P = A F + B cof, A = 2 C10 y^2, B = (2/D1)(J - 1) - A I1 y^3 / 3.
    """
    c10 = p[0]
    d1 = p[1]
    C = cofactor(F)
    J = (F[0, 0] * C[0, 0] + F[0, 1] * C[0, 1] + F[0, 2] * C[0, 2])
    I1 = (F * F).sum()
    y = inv_cbrt(J)
    A = 2.0 * c10 * (y * y)
    B = (2.0 / d1) * (J - 1.0) - (A * I1 * (1.0 / 3.0)) * (y * y * y)
    return A * F + B * C


@ti.func
def neo_hooke_energy(F, a, p):
    """Strain energy density (MPa = mJ/mm^3) for params p = (C10, D1)."""
    J = F.determinant()
    I1 = (F * F).sum()
    y = inv_cbrt(J)
    return p[0] * ((y * y) * I1 - 3.0) + (J - 1.0) ** 2 / p[1]


@dataclass(frozen=True)
class NeoHookean:
    """Abaqus compressible neo-Hookean material given by E (MPa), nu and density (tonne/mm^3)."""

    E: float
    nu: float
    density: float

    needs_fibre = False
    n_params = 2
    ti_pk1 = staticmethod(neo_hooke_pk1)
    ti_energy = staticmethod(neo_hooke_energy)

    def __post_init__(self) -> None:
        require_positive("NeoHookean", E=self.E, density=self.density)
        require_poisson("NeoHookean", "nu", self.nu)

    def params(self) -> np.ndarray:
        """Kernel parameters (C10 in MPa, D1 in 1/MPa), shape (2,)."""
        return np.array(c10_d1_from_e_nu(self.E, self.nu))

    def p_wave_modulus(self) -> float:
        """Small-strain P-wave modulus K0 + 4/3 mu0 (MPa) for the stable time step."""
        K0, mu0 = bulk_shear_from_e_nu(self.E, self.nu)
        return K0 + 4.0 * mu0 / 3.0

    def pk1_np(self, F: np.ndarray, fibre: np.ndarray | None = None) -> np.ndarray:
        """NumPy twin of :func:`neo_hooke_pk1`; F (..., 3, 3) -> P (..., 3, 3)."""
        c10, d1 = self.params()
        J = np.linalg.det(F)[..., None, None]
        FinvT = np.swapaxes(np.linalg.inv(F), -1, -2)
        I1 = np.einsum("...ij,...ij->...", F, F)[..., None, None]
        return 2.0 * c10 * J ** (-2.0 / 3.0) * (F - I1 / 3.0 * FinvT) + (2.0 / d1) * J * (J - 1.0) * FinvT

    def energy_np(self, F: np.ndarray, fibre: np.ndarray | None = None) -> np.ndarray:
        """NumPy twin of :func:`neo_hooke_energy`; F (..., 3, 3) -> W (...)."""
        c10, d1 = self.params()
        J = np.linalg.det(F)
        I1 = np.einsum("...ij,...ij->...", F, F)
        return c10 * (J ** (-2.0 / 3.0) * I1 - 3.0) + (J - 1.0) ** 2 / d1
