"""Mootanah et al. 2014 varus/valgus sweep on the parametric left knee (the project's main job).

Physics: a left knee at 20 degrees of flexion; femur fixed in 6 DOF; tibia rigid on a reference
node at the knee centre, free in 5 DOF with flexion held; 374 N along the tibial axis through
the knee centre, then frontal moments 0..15 N m varus and 0..15 N m valgus in 1 N m steps (31
states), each from the previous equilibrium (the valgus branch from the 0 N m state). Tissues:
femoral and medial/lateral tibial cartilage (E 25 MPa, nu 0.45), transversely isotropic menisci
(Table 3), four neo-Hookean ligaments with the moment-dependent moduli of Table 4, bones rigid.
Frictionless contact tibial cartilage / femoral cartilage, tibial cartilage / menisci, menisci /
femoral cartilage; meniscal horns fixed to the tibia; meniscal rims on tension-only springs.
Sources: Mootanah et al. 2014 (Comput Methods Biomech Biomed Engin 17:1502) for loads, materials
and lever arms; :mod:`tiknee.geometry.knee` for every dimension and its source.

Output: OUT/run.h5 (every converged state, resumable with --resume), OUT/report.md and the
figures. ``build()`` gives a small model for tests.
"""

from __future__ import annotations

import sys

from tiknee.cli import main as tiknee_main
from tiknee.knee.scenario import SweepScenario


def build(element_size: float = 2.5, moments=(0.0, 6.0, -6.0)) -> SweepScenario:
    """A scenario for tests: a coarse mesh and a few states (Taichi not needed until it runs)."""
    return SweepScenario(element_size=element_size, moments_nm=tuple(float(m) for m in moments))


def main(argv: list[str] | None = None) -> int:
    """``tiknee run mootanah2014`` with the same options (``tiknee run --help``)."""
    return tiknee_main(["run", "mootanah2014", *(sys.argv[1:] if argv is None else argv)])


if __name__ == "__main__":
    sys.exit(main())
