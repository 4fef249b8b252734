"""Shared parameters of the isotropic laws given by E and nu through the Lame constants."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .checks import require_poisson, require_positive
from .conversions import lame_from_e_nu


@dataclass(frozen=True)
class LameMaterial:
    """E (MPa), nu and density (tonne/mm^3); kernel parameters (lambda, mu)."""

    E: float
    nu: float
    density: float

    needs_fibre = False
    n_params = 2

    def __post_init__(self) -> None:
        require_positive(type(self).__name__, E=self.E, density=self.density)
        require_poisson(type(self).__name__, "nu", self.nu)

    def params(self) -> np.ndarray:
        """Kernel parameters (lambda, mu) in MPa, shape (2,)."""
        return np.array(lame_from_e_nu(self.E, self.nu))

    def p_wave_modulus(self) -> float:
        """lambda + 2 mu (MPa)."""
        lam, mu = lame_from_e_nu(self.E, self.nu)
        return lam + 2.0 * mu
