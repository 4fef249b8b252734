"""Rigid against deformable bones: what rigid bones change, in the manner of Mootanah et al. 2014, Table 2.

Physics: the main job's knee and loads (``tiknee run mootanah2014``), solved twice on one mesh:
with the tibia and fibula rigid (``KneeModelSettings(rigid_bones=True)``, the default of the
main job) and deformable (linear tetrahedra, Table 3 bone, E = 1000 MPa, nu = 0.3; the tibial
cartilage and the fibula tied to the tibia, the load through a coupling on the distal tibia).
The femur is rigid and fixed in both, and the meniscal horns fully attached to the tibia in both
(``horns_slide=False``: deformable bones tie them fully, so the rigid run does too, and the
comparison isolates the bones). The paper's Table 2 compares two bone element types by the
RMSE between them over the sweep, the maximum value and the percent full-scale error; this
script reports the same three for the medial and lateral compartment force and peak pressure,
rigid against deformable, and the largest difference of each of the six kinematics.

Output (``tiknee run bone_model --out OUT``): OUT/rigid/run.h5, OUT/deformable/run.h5,
OUT/bone_model.json and OUT/bone_model.md.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass
from pathlib import Path


@dataclass(frozen=True)
class BoneModelStudy:
    """The bone study's settings.

    Attributes
    ----------
    element_size : cartilage and meniscus element size, mm (None: the main job's)
    moments_nm : the states' frontal moments, N m, as the main job takes them (None: the 31-state sweep)
    """

    name: str = "bone_model"
    element_size: float | None = None
    moments_nm: tuple[float, ...] | None = None

    def __post_init__(self) -> None:
        try:
            build(self.element_size, self.moments_nm)  # each sweep checks its settings
        except ValueError as exc:
            raise ValueError(str(exc).replace("SweepScenario.", "BoneModelStudy.")) from None

    def as_dict(self) -> dict:
        return dataclasses.asdict(self)


def _sweeps(study: BoneModelStudy, out: Path) -> list:
    return [(out / name / "run.h5", sc) for name, sc in build(study.element_size, study.moments_nm).items()]


def run_files(study: BoneModelStudy, out: Path) -> list:
    """The rigid and the deformable run file (:class:`tiknee.registry.RunTarget`)."""
    from tiknee.knee.sweep import sweep_targets

    return sweep_targets(_sweeps(study, out))


def run_scenario(study: BoneModelStudy, out: Path, *, resume: bool = False, progress: bool = True,
                 metadata: dict | None = None, jobs: int = 1) -> None:
    """``tiknee run bone_model``: the sweep with rigid, then with deformable bones."""
    from tiknee.knee.sweep import run_sweeps

    run_sweeps(_sweeps(study, out), resume=resume, progress=progress, metadata=metadata,
               jobs=jobs)


def summarise(study: BoneModelStudy, out: Path) -> list[Path]:
    """OUT/bone_model.json and .md, once both run files have states."""
    from tiknee.io import RunFile

    scenarios = build(study.element_size, study.moments_nm)
    runs = {name: out / name / "run.h5" for name in scenarios}
    for path in runs.values():
        if not path.exists():
            return []
        with RunFile(path) as r:
            if not r.n_states:
                return []
    from tiknee.post.studies import bone_rows, bone_table

    result = bone_rows(runs)
    size = scenarios["rigid"].element_size
    result["element_size_mm"] = size
    (out / "bone_model.json").write_text(json.dumps(result, indent=2))
    md = ("# Rigid against deformable bones (Mootanah et al. 2014, Table 2 style)\n\n"
          f"Element size {size:g} mm in cartilage and menisci.\n\n" + bone_table(result) + "\n")
    (out / "bone_model.md").write_text(md)
    return [out / "bone_model.md", out / "bone_model.json"]


def build(element_size: float | None = None, moments=None):
    """The two scenarios of the study: {"rigid": SweepScenario, "deformable": SweepScenario}
    (element size None: the main job's)."""
    from tiknee.knee.scenario import KneeModelSettings, SweepScenario

    size = SweepScenario.element_size if element_size is None else element_size
    base = SweepScenario(name="bone_model", element_size=size)
    if moments is not None:
        base = dataclasses.replace(base, moments_nm=tuple(float(m) for m in moments))
    return {name: dataclasses.replace(base, model=KneeModelSettings(rigid_bones=(name == "rigid"), horns_slide=False))
            for name in ("rigid", "deformable")}


