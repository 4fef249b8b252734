"""Conversions between elastic constants, named ``x_from_y``."""

from __future__ import annotations

import numpy as np


def lame_from_e_nu(E: float, nu: float) -> tuple[float, float]:
    """Lame constants (lambda, mu) in MPa from Young's modulus E (MPa) and Poisson's ratio nu."""
    lam = E * nu / ((1.0 + nu) * (1.0 - 2.0 * nu))
    mu = E / (2.0 * (1.0 + nu))
    return lam, mu


def bulk_shear_from_e_nu(E: float, nu: float) -> tuple[float, float]:
    """Bulk and shear moduli (K0, mu0), Mootanah et al. 2014 Eqs. (1)-(2)."""
    return E / (3.0 * (1.0 - 2.0 * nu)), E / (2.0 * (1.0 + nu))


def c10_d1_from_e_nu(E: float, nu: float) -> tuple[float, float]:
    """Abaqus neo-Hookean coefficients (C10 in MPa, D1 in 1/MPa), Mootanah et al. 2014 Eqs. (1)-(4).

    D1 = 2 / K0 and C10 = mu0 / 2, so that the law is linear elastic with (E, nu) at small strain.
    """
    K0, mu0 = bulk_shear_from_e_nu(E, nu)
    return mu0 / 2.0, 2.0 / K0


def transverse_isotropic_compliance(E1: float, E2: float, G12: float, G23: float,
                                    nu12: float, nu23: float) -> np.ndarray:
    """Voigt compliance (6, 6) in 1/MPa with the fibre along axis 0 (E3 = E2, G13 = G12, nu13 = nu12).

    Engineering shear strains; Voigt order (11, 22, 33, 23, 13, 12).
    """
    S = np.zeros((6, 6))
    S[0, 0] = 1.0 / E1
    S[1, 1] = S[2, 2] = 1.0 / E2
    S[0, 1] = S[1, 0] = S[0, 2] = S[2, 0] = -nu12 / E1
    S[1, 2] = S[2, 1] = -nu23 / E2
    S[3, 3] = 1.0 / G23
    S[4, 4] = S[5, 5] = 1.0 / G12
    return S


def ti_invariant_constants_from_engineering(E1: float, E2: float, G12: float, G23: float,
                                            nu12: float, nu23: float) -> dict[str, float]:
    """Constants (lam, mu_t, mu_l, alpha, beta) of the invariant form of transverse isotropy.

    With fibre direction a, the second Piola-Kirchhoff stress is (Bonet and Burton 1998, Eq. 23):
    S = lam tr(E) I + 2 mu_t E + alpha [(a.Ea) I + tr(E) a(x)a] + 2 (mu_l - mu_t)(a(x)Ea + Ea(x)a)
        + beta (a.Ea) a(x)a.
    Matching the stiffness (the inverse of the engineering compliance) with the fibre on axis 0:
    C23 = lam, C44 = mu_t = G23, C12 = lam + alpha, C66 = mu_l = G12,
    C11 = lam + 2 alpha + 4 mu_l - 2 mu_t + beta.
    Raises ValueError when the compliance is not positive definite.
    """
    S = transverse_isotropic_compliance(E1, E2, G12, G23, nu12, nu23)
    eig = np.linalg.eigvalsh(S)
    if eig.min() <= 0.0:
        raise ValueError(
            f"transversely isotropic constants E1={E1}, E2={E2}, G12={G12}, G23={G23}, nu12={nu12}, "
            f"nu23={nu23} are not positive definite (compliance eigenvalues {eig}); expected a stable material")
    C = np.linalg.inv(S)
    lam = C[1, 2]
    mu_t = C[3, 3]
    mu_l = C[5, 5]
    alpha = C[0, 1] - lam
    beta = C[0, 0] - lam - 2.0 * alpha - 4.0 * mu_l + 2.0 * mu_t
    return {"lam": lam, "mu_t": mu_t, "mu_l": mu_l, "alpha": alpha, "beta": beta}
