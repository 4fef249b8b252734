"""Material laws: each a frozen dataclass with a Taichi PK1 function and a NumPy twin.

A material provides ``density`` (tonne/mm^3), ``needs_fibre``, ``params()`` (kernel
parameter vector), ``p_wave_modulus()`` (MPa, for the stable time step), ``ti_pk1(F, a, p)``
and ``ti_energy(F, a, p)`` (``@ti.func``), and ``pk1_np`` / ``energy_np`` twins.
"""

from .conversions import (bulk_shear_from_e_nu, c10_d1_from_e_nu, lame_from_e_nu,
                          ti_invariant_constants_from_engineering)
from .fibres import circumferential_fibres, element_centroids
from .ligament import LigamentBundle
from .linear_elastic import LinearElastic
from .neo_hooke import NeoHookean
from .st_venant import StVenantKirchhoff
from .trans_iso import TransverselyIsotropic

__all__ = ["LigamentBundle", "LinearElastic", "NeoHookean", "StVenantKirchhoff", "TransverselyIsotropic",
           "c10_d1_from_e_nu",
           "lame_from_e_nu", "bulk_shear_from_e_nu", "ti_invariant_constants_from_engineering",
           "circumferential_fibres", "element_centroids"]
