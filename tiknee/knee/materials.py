"""Tissue materials of Mootanah et al. 2014: Table 3 (bone, cartilage, meniscus) and Table 4 (ligaments).

Bone and cartilage are isotropic linear elastic in the paper; here St Venant-Kirchhoff, its
large-rotation form (exact energy, objective, no polar decomposition). The meniscus is
transversely isotropic with circumferential fibres. Ligaments are neo-Hookean (the paper's
Eqs. 1-4) with Young's moduli that vary linearly with the applied moment (Table 4).

Ligament Poisson's ratio is not given in the paper: nu = 0.45 (``KneeMaterials.ligament_nu``), a
choice. It makes the bundles nearly incompressible, as the hyperelastic ligament models of knee FE
usually are (the review of Galbusera et al. 2014, Front Bioeng Biotechnol 2:54), and equals the
0.45 the paper gives cartilage (Table 3). It only sets the bulk term D1 of the neo-Hookean law,
which matters little for bundles loaded along their axis. (Ligament and tendon stretched along
their fibres show apparent Poisson's ratios above 0.5, which no isotropic law can take.)

Every value is a field of :class:`KneeMaterials`, which ``KneeModelSettings.materials`` holds.

Densities are not in the paper and do not change a quasi-static answer; 1.1e-9 tonne/mm^3 for
soft tissue (about 1100 kg/m^3) and 1.9e-9 for bone set the unscaled masses.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..materials import LigamentBundle, NeoHookean, StVenantKirchhoff, TransverselyIsotropic

SOFT_DENSITY = 1.1e-9
BONE_DENSITY = 1.9e-9
LIGAMENT_NU = 0.45
COLLATERALS, CRUCIATES = ("mcl", "lcl"), ("acl", "pcl")
FACTORS = ("medial_tibial_cartilage_factor", "lateral_tibial_cartilage_factor", "medial_meniscus_factor",
           "lateral_meniscus_factor")

# the meniscal anchor rings with deformable bones: tied spring ends, not tissue (KneeModel)
ANCHOR_PLACEHOLDER = StVenantKirchhoff(E=1e-3, nu=0.3, density=BONE_DENSITY)

TABLE4_MPA = {
    # moment (N m, varus > 0) -> Young's modulus (MPa), Mootanah et al. 2014, Table 4
    "mcl": {15.0: 10.0, 0.0: 43.0, -15.0: 60.0},
    "lcl": {15.0: 60.0, 0.0: 56.0, -15.0: 5.0},
    "acl": {15.0: 250.0, 0.0: 154.0, -15.0: 150.0},
    "pcl": {15.0: 40.0, 0.0: 40.0, -15.0: 40.0},
}


@dataclass(frozen=True)
class KneeMaterials:
    """Every tissue's material parameters (MPa, tonne/mm^3), defaults from the paper.

    Attributes
    ----------
    bone_E, bone_nu : Table 3 bone (1000 MPa, 0.3), St Venant-Kirchhoff; used with deformable bones
    bone_density : 1.9e-9 (not in the paper; sets the deformable bone's mass and the rigid femur's)
    cartilage_E, cartilage_nu : Table 3 cartilage (25 MPa, 0.45), St Venant-Kirchhoff
    meniscus_E1, meniscus_E2, meniscus_G12, meniscus_G23, meniscus_nu12, meniscus_nu23 : Table 3
        meniscus, transversely isotropic, E1 along the circumferential fibre
    soft_density : 1.1e-9 for cartilage, menisci and ligaments (not in the paper)
    ligament_nu : ligament Poisson's ratio (not in the paper; see the module docstring)
    ligament_moduli : ligament -> {moment N m: Young's modulus MPa} at 15 N m varus, 0 and 15 N m
        valgus (Table 4), interpolated linearly in between
    medial_tibial_cartilage_factor, lateral_tibial_cartilage_factor : multiply that compartment's
        tibial cartilage modulus (1: Table 3; below 1: a degenerated, softer cartilage); the
        ``cartilage_modulus`` mechanism of :mod:`tiknee.diagnose.mechanisms`
    medial_meniscus_factor, lateral_meniscus_factor : multiply every modulus of that meniscus
        (E1, E2, G12, G23; 1: Table 3); the ``meniscus`` mechanism
    collateral_prestrain, cruciate_prestrain : reference strain of the collateral (MCL, LCL) and
        cruciate (ACL, PCL) bundles (0: the mesh is their stress-free length, as in the paper;
        > 0: taut in the mesh, pre-tensioned; < 0: slack); :class:`~tiknee.materials.LigamentBundle`
    ligament_compression : the fraction of the bundles' axial compressive stiffness kept (1: the
        solid bundles of the paper, which carry compression; 0: tension-only at small strain)
    The ``ligament_prestrain`` mechanism sets the two strains, ``ligament_compression`` the
    fraction; at 0, 0 and 1 the ligaments are the plain neo-Hookean solid.
    """

    bone_E: float = 1000.0
    bone_nu: float = 0.3
    bone_density: float = BONE_DENSITY
    cartilage_E: float = 25.0
    cartilage_nu: float = 0.45
    meniscus_E1: float = 120.0
    meniscus_E2: float = 20.0
    meniscus_G12: float = 57.7
    meniscus_G23: float = 8.33
    meniscus_nu12: float = 0.3
    meniscus_nu23: float = 0.2
    soft_density: float = SOFT_DENSITY
    ligament_nu: float = LIGAMENT_NU
    ligament_moduli: dict = field(default_factory=lambda: {k: dict(v) for k, v in TABLE4_MPA.items()})
    medial_tibial_cartilage_factor: float = 1.0
    lateral_tibial_cartilage_factor: float = 1.0
    medial_meniscus_factor: float = 1.0
    lateral_meniscus_factor: float = 1.0
    collateral_prestrain: float = 0.0
    cruciate_prestrain: float = 0.0
    ligament_compression: float = 1.0

    def __post_init__(self) -> None:
        for name in FACTORS:
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and not isinstance(v, bool) and np.isfinite(v) and v > 0):
                raise ValueError(f"KneeMaterials.{name} = {v!r}: expected a finite factor > 0 (1: the paper's)")
        if (not isinstance(self.ligament_moduli, dict)
                or not all(isinstance(t, dict) for t in self.ligament_moduli.values())):
            raise ValueError(f"KneeMaterials.ligament_moduli = {self.ligament_moduli!r}: expected ligament -> "
                             "{moment N m: modulus MPa}")
        try:  # moments as numbers (a scenario file's JSON gives the keys as strings)
            moduli = {str(n): {float(m): float(e) for m, e in t.items()} for n, t in self.ligament_moduli.items()}
        except (TypeError, ValueError):
            raise ValueError(f"KneeMaterials.ligament_moduli = {self.ligament_moduli!r}: expected numbers as moments "
                             "and moduli") from None
        object.__setattr__(self, "ligament_moduli", moduli)
        for name, table in self.ligament_moduli.items():
            keys = sorted(float(m) for m in table)
            if keys != [-15.0, 0.0, 15.0] or not all(np.isfinite(float(e)) and float(e) > 0 for e in table.values()):
                raise ValueError(f"KneeMaterials.ligament_moduli['{name}'] = {table}: expected moduli > 0 MPa at "
                                 "-15, 0 and 15 N m")
        for name, ok, expected in (("collateral_prestrain", lambda v: -0.5 < v < 0.5, "a strain in (-0.5, 0.5)"),
                                   ("cruciate_prestrain", lambda v: -0.5 < v < 0.5, "a strain in (-0.5, 0.5)"),
                                   ("ligament_compression", lambda v: 0.0 <= v <= 1.0,
                                    "a fraction in [0, 1] (1: solid bundles, 0: tension-only)")):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and not isinstance(v, bool) and np.isfinite(v) and ok(v)):
                raise ValueError(f"KneeMaterials.{name} = {v!r}: expected {expected}")
        self.bone(), self.cartilage(), self.meniscus()  # the laws check their own constants
        for name in (*COLLATERALS, *CRUCIATES):
            self._ligament_law(name, 1.0)

    def bone(self) -> StVenantKirchhoff:
        return StVenantKirchhoff(E=self.bone_E, nu=self.bone_nu, density=self.bone_density)

    def cartilage(self, factor: float = 1.0) -> StVenantKirchhoff:
        return StVenantKirchhoff(E=factor * self.cartilage_E, nu=self.cartilage_nu, density=self.soft_density)

    def tibial_cartilage(self, side: str) -> StVenantKirchhoff:
        """The tibial cartilage of a compartment (``side``: "medial" or "lateral"), its factor applied."""
        return self.cartilage(getattr(self, f"{side}_tibial_cartilage_factor"))

    def meniscus(self, side: str | None = None) -> TransverselyIsotropic:
        """The meniscus of Table 3; of a side (``side``: "medial" or "lateral"), its factor applied."""
        k = 1.0 if side is None else getattr(self, f"{side}_meniscus_factor")
        return TransverselyIsotropic(density=self.soft_density, E1=k * self.meniscus_E1, E2=k * self.meniscus_E2,
                                     G12=k * self.meniscus_G12, G23=k * self.meniscus_G23, nu12=self.meniscus_nu12,
                                     nu23=self.meniscus_nu23)

    def ligament_modulus(self, name: str, moment_nm: float, tuned: bool = True) -> float:
        """Young's modulus (MPa) of a ligament at a frontal moment (N m, varus > 0).

        Linear between the values at 0 and +-15 N m ("linear increments ... as bending moments
        increased from 0 to 15 Nm"); held at the end values beyond 15 N m. With ``tuned=False``
        the 0 N m value is used at every moment, to show what the tuning does.
        """
        if name not in self.ligament_moduli:
            raise KeyError(f"ligament '{name}' has no Table 4 modulus; known: {sorted(self.ligament_moduli)}")
        if not np.isfinite(moment_nm):
            raise ValueError(f"ligament_modulus: moment {moment_nm!r} N m is not finite")
        t = {float(m): float(e) for m, e in self.ligament_moduli[name].items()}
        if not tuned:
            return t[0.0]
        end = 15.0 if moment_nm >= 0 else -15.0
        s = min(abs(moment_nm) / 15.0, 1.0)
        return t[0.0] + s * (t[end] - t[0.0])

    def prestrain(self, name: str) -> float:
        """The reference strain of a ligament (its group's: collateral or cruciate; 0 for others)."""
        return (self.collateral_prestrain if name in COLLATERALS else
                self.cruciate_prestrain if name in CRUCIATES else 0.0)

    def _ligament_law(self, name: str, E: float):
        e0 = self.prestrain(name)
        if e0 == 0.0 and self.ligament_compression == 1.0:
            return NeoHookean(E=E, nu=self.ligament_nu, density=self.soft_density)
        return LigamentBundle(E=E, nu=self.ligament_nu, density=self.soft_density, prestrain=e0,
                              compression=self.ligament_compression)

    def ligament(self, name: str, moment_nm: float, tuned: bool = True):
        """The law of a ligament at a moment: neo-Hookean, or a :class:`~tiknee.materials.LigamentBundle`
        where a prestrain or a reduced compression is set."""
        return self._ligament_law(name, self.ligament_modulus(name, moment_nm, tuned))

    def stiffest_ligament(self, name: str):
        """The largest modulus over the sweep: the model is built with it so its time step holds for all states."""
        return self._ligament_law(name, max(float(e) for e in self.ligament_moduli[name].values()))


DEFAULT_MATERIALS = KneeMaterials()


def ligament_modulus(name: str, moment_nm: float, tuned: bool = True) -> float:
    """:meth:`KneeMaterials.ligament_modulus` of the paper's values."""
    return DEFAULT_MATERIALS.ligament_modulus(name, moment_nm, tuned)
