"""Tissue materials of Mootanah et al. 2014: Table 3 (bone, cartilage, meniscus) and Table 4 (ligaments).

Bone and cartilage are isotropic linear elastic in the paper; here St Venant-Kirchhoff, its
large-rotation form (exact energy, objective, no polar decomposition). The meniscus is
transversely isotropic with circumferential fibres. Ligaments are neo-Hookean (the paper's
Eqs. 1-4) with Young's moduli that vary linearly with the applied moment (Table 4).

Ligament Poisson's ratio is not given in the paper: nu = 0.45, nearly incompressible as soft
hydrated tissue and close to the 0.45 the paper uses for cartilage (Table 3). It only sets the
bulk term D1 of the neo-Hookean law, which matters little for bundles loaded along their axis.

Densities are not in the paper and do not change a quasi-static answer; 1.1e-9 tonne/mm^3 for
soft tissue (about 1100 kg/m^3) and 1.9e-9 for bone set the unscaled masses.
"""

from __future__ import annotations

import numpy as np

from ..materials import NeoHookean, StVenantKirchhoff, TransverselyIsotropic

SOFT_DENSITY = 1.1e-9
BONE_DENSITY = 1.9e-9
LIGAMENT_NU = 0.45

BONE = StVenantKirchhoff(E=1000.0, nu=0.3, density=BONE_DENSITY)  # Table 3
# the meniscal anchor rings with deformable bones: tied spring ends, not tissue (KneeModel)
ANCHOR_PLACEHOLDER = StVenantKirchhoff(E=1e-3, nu=0.3, density=BONE_DENSITY)
CARTILAGE = StVenantKirchhoff(E=25.0, nu=0.45, density=SOFT_DENSITY)  # Table 3
MENISCUS = TransverselyIsotropic(density=SOFT_DENSITY, E1=120.0, E2=20.0, G12=57.7, G23=8.33, nu12=0.3, nu23=0.2)

TABLE4_MPA = {
    # moment (N m, varus > 0) -> Young's modulus (MPa), Mootanah et al. 2014, Table 4
    "mcl": {15.0: 10.0, 0.0: 43.0, -15.0: 60.0},
    "lcl": {15.0: 60.0, 0.0: 56.0, -15.0: 5.0},
    "acl": {15.0: 250.0, 0.0: 154.0, -15.0: 150.0},
    "pcl": {15.0: 40.0, 0.0: 40.0, -15.0: 40.0},
}


def ligament_modulus(name: str, moment_nm: float, tuned: bool = True) -> float:
    """Young's modulus (MPa) of a ligament at a frontal moment (N m, varus > 0).

    Linear between the Table 4 values at 0 and +-15 N m ("linear increments ... as bending
    moments increased from 0 to 15 Nm"); held at the end values beyond 15 N m. With
    ``tuned=False`` the 0 N m value is used at every moment, to show what the tuning does.
    """
    if name not in TABLE4_MPA:
        raise KeyError(f"ligament '{name}' has no Table 4 modulus; known: {sorted(TABLE4_MPA)}")
    if not np.isfinite(moment_nm):
        raise ValueError(f"ligament_modulus: moment {moment_nm!r} N m is not finite")
    t = TABLE4_MPA[name]
    if not tuned:
        return t[0.0]
    end = 15.0 if moment_nm >= 0 else -15.0
    s = min(abs(moment_nm) / 15.0, 1.0)
    return t[0.0] + s * (t[end] - t[0.0])


def ligament_material(name: str, moment_nm: float, tuned: bool = True) -> NeoHookean:
    return NeoHookean(E=ligament_modulus(name, moment_nm, tuned), nu=LIGAMENT_NU, density=SOFT_DENSITY)


def stiffest_ligament_material(name: str) -> NeoHookean:
    """The largest modulus over the sweep: the model is built with it so its time step holds for all states."""
    return NeoHookean(E=max(TABLE4_MPA[name].values()), nu=LIGAMENT_NU, density=SOFT_DENSITY)
