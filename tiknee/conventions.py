"""Units, frames and sign conventions: the one place they are defined.

Units (a consistent set, as in Abaqus): length mm, force N, time s, stress MPa (N/mm^2),
density tonne/mm^3, energy mJ (N mm), moment N mm (a moment given in N m is multiplied by
``NM_TO_NMM``).

Moments: a positive frontal-plane moment is varus, which loads the medial compartment;
negative is valgus (Mootanah et al. 2014, Table 5).

Voigt order for symmetric tensors: (xx, yy, zz, yz, xz, xy); strains in Voigt form use
engineering shear strains (gamma = 2 eps).
"""

NM_TO_NMM = 1000.0
"""Multiply a moment in N m by this to get N mm."""

KG_M3_TO_TONNE_MM3 = 1.0e-12
"""Multiply a density in kg/m^3 by this to get tonne/mm^3 (1000 kg/m^3 -> 1e-9)."""

GPA_TO_MPA = 1000.0

VOIGT_PAIRS = ((0, 0), (1, 1), (2, 2), (1, 2), (0, 2), (0, 1))
"""Tensor index pairs in Voigt order."""

VARUS_SIGN = +1
"""Sign of a varus moment; valgus is ``-VARUS_SIGN``."""
