"""Element sizes and layer counts of the parametric knee mesh (numpy only, no meshing here)."""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass


@dataclass(frozen=True)
class KneeMeshSettings:
    """Element sizes (mm) and layer counts.

    ``element_size`` applies in cartilage and menisci (the paper's Table 1 sizes: 2, 1.5, 1
    (its chosen Case 3), 0.75 mm). Bones are coarse (``bone_size``): rigid by default, their
    mesh then only places the landmarks and shows the bones in pictures; deformable bones
    (``KneeModelSettings.rigid_bones = False``) are solved on this mesh, tied to the finer
    cartilage by dual mortar.
    """

    element_size: float = 1.0
    cartilage_layers: int = 2
    meniscus_layers: int = 2
    ligament_size: float = 2.0
    bone_size: float = 8.0

    def __post_init__(self) -> None:
        for k in ("element_size", "ligament_size", "bone_size"):
            v = getattr(self, k)
            if not (isinstance(v, numbers.Real) and not isinstance(v, bool) and math.isfinite(v) and 0.2 <= v <= 20.0):
                raise ValueError(f"KneeMeshSettings.{k} = {v!r}: expected 0.2..20 mm")
        for k in ("cartilage_layers", "meniscus_layers"):
            v = getattr(self, k)
            if not isinstance(v, numbers.Integral) or isinstance(v, bool) or v < 1:
                raise ValueError(f"KneeMeshSettings.{k} = {v!r}: expected an integer >= 1")
