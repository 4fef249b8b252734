"""Transversely isotropic St Venant-Kirchhoff solid with a per-element fibre axis (the meniscus).

Linear elastic in the Green-Lagrange strain, so exact under large rotation. With fibre direction
a (unit, reference configuration) the invariant form of Bonet and Burton (1998, Comput. Methods
Appl. Mech. Engrg. 162:151-164, Eq. 23 at small strain) gives
S = lam tr(E) I + 2 mu_t E + alpha [(a.Ea) I + tr(E) a(x)a] + 2 (mu_l - mu_t)(a(x)Ea + Ea(x)a)
    + beta (a.Ea) a(x)a,
W = lam/2 tr(E)^2 + mu_t E:E + alpha tr(E)(a.Ea) + 2 (mu_l - mu_t)(Ea.Ea) + beta/2 (a.Ea)^2,
with the five constants from the engineering ones by
:func:`tiknee.materials.conversions.ti_invariant_constants_from_engineering`.
Defaults are the meniscus of Mootanah et al. 2014, Table 3.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import taichi as ti

from .checks import require_poisson, require_positive
from .conversions import ti_invariant_constants_from_engineering, transverse_isotropic_compliance

_KEYS = ("lam", "mu_t", "mu_l", "alpha", "beta")


@ti.func
def _ti_stress_from_strain(E, a, p):
    lam, mu_t, mu_l, alpha, beta = p[0], p[1], p[2], p[3], p[4]
    eye = ti.Matrix.identity(float, 3)
    Ea = E @ a
    aEa = a.dot(Ea)
    trE = E.trace()
    aa = a.outer_product(a)
    return (lam * trE * eye + 2.0 * mu_t * E + alpha * (aEa * eye + trE * aa)
            + 2.0 * (mu_l - mu_t) * (a.outer_product(Ea) + Ea.outer_product(a)) + beta * aEa * aa)


@ti.func
def trans_iso_pk1(F, a, p):
    """PK1 stress (3x3, MPa); a the unit fibre axis (reference), p = (lam, mu_t, mu_l, alpha, beta)."""
    E = 0.5 * (F.transpose() @ F - ti.Matrix.identity(float, 3))
    return F @ _ti_stress_from_strain(E, a, p)


@ti.func
def trans_iso_energy(F, a, p):
    """Strain energy density (MPa)."""
    E = 0.5 * (F.transpose() @ F - ti.Matrix.identity(float, 3))
    Ea = E @ a
    aEa = a.dot(Ea)
    trE = E.trace()
    return (0.5 * p[0] * trE ** 2 + p[1] * (E * E).sum() + p[3] * trE * aEa
            + 2.0 * (p[2] - p[1]) * Ea.dot(Ea) + 0.5 * p[4] * aEa ** 2)


@dataclass(frozen=True)
class TransverselyIsotropic:
    """Transversely isotropic linear elastic (St Venant-Kirchhoff) material.

    E1 (MPa) along the fibre, E2 = E3 across it, G12 = G13 and G23 (MPa), nu12 = nu13 and nu23,
    density in tonne/mm^3. The fibre axis is given per element when the model is built.

    Transverse isotropy ties G23 to E2 / (2 (1 + nu23)); published constants give it rounded
    (the paper's 8.33 for 8.333 MPa). G23 is taken as given (the transverse shear modulus, exact)
    and the transverse Young's modulus follows from it (here E2 within 0.03 %); a G23 more than
    1 % off the isotropic value is refused as a mistake, not a rounding.
    """

    density: float
    E1: float = 120.0
    E2: float = 20.0
    G12: float = 57.7
    G23: float = 8.33
    nu12: float = 0.3
    nu23: float = 0.2

    needs_fibre = True
    n_params = 5
    ti_pk1 = staticmethod(trans_iso_pk1)
    ti_energy = staticmethod(trans_iso_energy)

    def __post_init__(self) -> None:
        require_positive("TransverselyIsotropic", density=self.density, E1=self.E1, E2=self.E2,
                         G12=self.G12, G23=self.G23)
        require_poisson("TransverselyIsotropic", "nu12", self.nu12, upper=1.0)
        require_poisson("TransverselyIsotropic", "nu23", self.nu23, upper=1.0)
        g23_iso = self.E2 / (2.0 * (1.0 + self.nu23))
        if abs(self.G23 / g23_iso - 1.0) > 1e-2:
            raise ValueError(f"TransverselyIsotropic: G23 = {self.G23} MPa, but transverse isotropy requires "
                             f"G23 = E2 / (2 (1 + nu23)) = {g23_iso:.6g} MPa (E2 = {self.E2}, nu23 = {self.nu23})")
        ti_invariant_constants_from_engineering(*self._engineering())  # raises if unstable

    def _engineering(self) -> tuple[float, ...]:
        return (self.E1, self.E2, self.G12, self.G23, self.nu12, self.nu23)

    def params(self) -> np.ndarray:
        """Kernel parameters (lam, mu_t, mu_l, alpha, beta) in MPa, shape (5,)."""
        c = ti_invariant_constants_from_engineering(*self._engineering())
        return np.array([c[k] for k in _KEYS])

    def p_wave_modulus(self) -> float:
        """Largest eigenvalue of the Voigt stiffness (MPa): an upper bound of every P-wave modulus."""
        C = np.linalg.inv(transverse_isotropic_compliance(*self._engineering()))
        return float(np.linalg.eigvalsh(C).max())

    def _stress_np(self, E: np.ndarray, a: np.ndarray) -> np.ndarray:
        lam, mu_t, mu_l, alpha, beta = self.params()
        Ea = np.einsum("...ij,...j->...i", E, a)
        aEa = np.einsum("...i,...i->...", a, Ea)[..., None, None]
        trE = np.trace(E, axis1=-2, axis2=-1)[..., None, None]
        aa = np.einsum("...i,...j->...ij", a, a)
        sym = np.einsum("...i,...j->...ij", a, Ea)
        return (lam * trE * np.eye(3) + 2.0 * mu_t * E + alpha * (aEa * np.eye(3) + trE * aa)
                + 2.0 * (mu_l - mu_t) * (sym + np.swapaxes(sym, -1, -2)) + beta * aEa * aa)

    def pk1_np(self, F: np.ndarray, fibre: np.ndarray) -> np.ndarray:
        """NumPy twin of :func:`trans_iso_pk1`; F (..., 3, 3), fibre (..., 3) -> P (..., 3, 3)."""
        E = 0.5 * (np.swapaxes(F, -1, -2) @ F - np.eye(3))
        return F @ self._stress_np(E, np.broadcast_to(fibre, F.shape[:-1]))

    def energy_np(self, F: np.ndarray, fibre: np.ndarray) -> np.ndarray:
        """NumPy twin of :func:`trans_iso_energy`."""
        lam, mu_t, mu_l, alpha, beta = self.params()
        a = np.broadcast_to(fibre, F.shape[:-1])
        E = 0.5 * (np.swapaxes(F, -1, -2) @ F - np.eye(3))
        Ea = np.einsum("...ij,...j->...i", E, a)
        aEa = np.einsum("...i,...i->...", a, Ea)
        trE = np.trace(E, axis1=-2, axis2=-1)
        return (0.5 * lam * trE ** 2 + mu_t * np.einsum("...ij,...ij->...", E, E) + alpha * trE * aEa
                + 2.0 * (mu_l - mu_t) * np.einsum("...i,...i->...", Ea, Ea) + 0.5 * beta * aEa ** 2)
