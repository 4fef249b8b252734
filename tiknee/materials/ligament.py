"""A ligament bundle: the neo-Hookean solid with a reference strain along its axis and a
compressive axial stiffness that can be taken away.

Two departures from :class:`~tiknee.materials.NeoHookean`, both along the bundle's unit axis a
(per element, reference configuration):

* **Reference strain** ``prestrain`` e0: the stress-free bundle is 1 + e0 times shorter than the
  mesh (e0 > 0: taut, pre-tensioned in the mesh; e0 < 0: slack). The map from the stress-free
  state to the mesh is the isochoric G = lam0 a(x)a + lam0^(-1/2) (I - a(x)a), lam0 = 1 + e0, so
  W(F) = W_nh(F G) and P = P_nh(F G) G (G is symmetric). A bundle of uniform section held at the
  mesh's length then pulls with the neo-Hookean's uniaxial force at stretch lam0.
* **Compression** c, the fraction of the axial compressive stiffness kept: the energy
  W_c = -(1 - c) E / 8 (I4 - 1)^2 for I4 = a.(Fe^T Fe)a < 1 (zero in tension; Fe = F G) is added.
  Its stiffness along a at I4 = 1 is -(1 - c) E, and E is the least axial stiffness of the
  isotropic solid at F = I over all lateral strains (uniaxial stress), so there the tangent is
  positive semi-definite for every c in [0, 1] (tested): c = 1 is the solid bundle, c = 0 a
  bundle that carries no compression at small strain when it is free to bulge (its slack). Away
  from F = I that bound does not hold everywhere: at c = 0, under axial compression with the
  section swelling (J > 1), the neo-Hookean's least stiffness falls below E and the tangent loses
  positivity (E = 40 MPa, nu = 0.45: least eigenvalue over symmetric strains -0.07 MPa at
  F = diag(0.99, 1.01, 1.01), -5.3 MPa at diag(0.999, 1.02, 1.02), against +26 and +21 MPa for
  the solid; c = 0.5 stays positive there). Such a bundle may buckle in the model, as a real
  one does. W and P are continuous at I4 = 1; the tangent jumps, as a tension-only fibre's does.

At e0 = 0 and c = 1 the stress is the neo-Hookean's to round-off; the knee keeps the plain
:class:`~tiknee.materials.NeoHookean` there (:meth:`tiknee.knee.materials.KneeMaterials.ligament`),
so the default model runs the same kernels.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import taichi as ti

from .checks import require_poisson, require_positive
from .conversions import c10_d1_from_e_nu
from .neo_hooke import NeoHookean, neo_hooke_energy, neo_hooke_pk1


@ti.func
def _prestretch(a, lam0):
    aa = a.outer_product(a)
    return lam0 * aa + (1.0 / ti.sqrt(lam0)) * (ti.Matrix.identity(float, 3) - aa)


@ti.func
def ligament_pk1(F, a, p):
    """PK1 stress (3x3, MPa); a the unit bundle axis, p = (C10, D1, lam0, k), k = (1 - c) E."""
    G = _prestretch(a, p[2])
    Fe = F @ G
    P = neo_hooke_pk1(Fe, a, p)
    Fa = Fe @ a
    I4 = Fa.dot(Fa)
    if I4 < 1.0:
        P += (-0.5 * p[3] * (I4 - 1.0)) * Fa.outer_product(a)
    return P @ G


@ti.func
def ligament_energy(F, a, p):
    """Strain energy density (MPa)."""
    Fe = F @ _prestretch(a, p[2])
    Fa = Fe @ a
    I4 = Fa.dot(Fa)
    w = neo_hooke_energy(Fe, a, p)
    if I4 < 1.0:
        w -= 0.125 * p[3] * (I4 - 1.0) ** 2
    return w


@dataclass(frozen=True)
class LigamentBundle:
    """Neo-Hookean ligament bundle (E MPa, nu, density tonne/mm^3) with a reference strain along
    its axis (``prestrain``, > -0.5) and the kept fraction of its axial compressive stiffness
    (``compression`` in [0, 1]); the axis is given per element as a fibre when the model is built."""

    E: float
    nu: float
    density: float
    prestrain: float = 0.0
    compression: float = 1.0

    needs_fibre = True
    n_params = 4
    ti_pk1 = staticmethod(ligament_pk1)
    ti_energy = staticmethod(ligament_energy)

    def __post_init__(self) -> None:
        require_positive("LigamentBundle", E=self.E, density=self.density)
        require_poisson("LigamentBundle", "nu", self.nu)
        if not (np.isfinite(self.prestrain) and -0.5 < self.prestrain < 0.5):
            raise ValueError(f"LigamentBundle: prestrain = {self.prestrain!r}; expected a strain in (-0.5, 0.5)")
        if not (np.isfinite(self.compression) and 0.0 <= self.compression <= 1.0):
            raise ValueError(f"LigamentBundle: compression = {self.compression!r}; expected a fraction in [0, 1]")

    @property
    def k(self) -> float:
        """The axial compressive stiffness taken away, (1 - c) E (MPa)."""
        return (1.0 - self.compression) * self.E

    def params(self) -> np.ndarray:
        """Kernel parameters (C10 MPa, D1 1/MPa, lam0, k MPa), shape (4,)."""
        c10, d1 = c10_d1_from_e_nu(self.E, self.nu)
        return np.array([c10, d1, 1.0 + self.prestrain, self.k])

    def p_wave_modulus(self) -> float:
        """Small-strain P-wave modulus of the solid (MPa): the correction only lowers stiffness."""
        return self._solid().p_wave_modulus()

    def _solid(self) -> NeoHookean:
        return NeoHookean(self.E, self.nu, self.density)

    def _split(self, F: np.ndarray, fibre: np.ndarray):
        a = np.broadcast_to(np.asarray(fibre, float), F.shape[:-1])
        aa = np.einsum("...i,...j->...ij", a, a)
        lam0 = 1.0 + self.prestrain
        G = lam0 * aa + lam0 ** -0.5 * (np.eye(3) - aa)
        Fe = F @ G
        Fa = np.einsum("...ij,...j->...i", Fe, a)
        return a, G, Fe, Fa, np.einsum("...i,...i->...", Fa, Fa)

    def pk1_np(self, F: np.ndarray, fibre: np.ndarray) -> np.ndarray:
        """NumPy twin of :func:`ligament_pk1`; F (..., 3, 3), fibre (..., 3) -> P (..., 3, 3)."""
        a, G, Fe, Fa, I4 = self._split(F, fibre)
        scale = np.where(I4 < 1.0, -0.5 * self.k * (I4 - 1.0), 0.0)[..., None, None]
        return (self._solid().pk1_np(Fe) + scale * np.einsum("...i,...j->...ij", Fa, a)) @ G

    def energy_np(self, F: np.ndarray, fibre: np.ndarray) -> np.ndarray:
        """NumPy twin of :func:`ligament_energy`."""
        _, _, Fe, _, I4 = self._split(F, fibre)
        return self._solid().energy_np(Fe) - np.where(I4 < 1.0, 0.125 * self.k * (I4 - 1.0) ** 2, 0.0)
