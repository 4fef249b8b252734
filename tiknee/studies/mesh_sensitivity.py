"""Mesh sensitivity of the knee's peak contact pressure, in the manner of Mootanah et al. 2014, Table 1.

Physics: the main job's knee and loads (``tiknee run mootanah2014``), solved at the states
given by ``--moments`` (default: the 374 N axial load alone, 0 N m) with the cartilage and
meniscus element size 2, 1.5, 1 and 0.75 mm (the paper's Cases 5, 4, 3 and its femoral
reference size). Reported per size: the element counts of femoral cartilage, tibial cartilage
and menisci, the peak tibial contact pressure of each compartment and the change of the
largest peak against the finest mesh, as the paper's Table 1 does.

Output (``tiknee run mesh_sensitivity --out OUT``): OUT/h<size>/run.h5 per size,
OUT/mesh_sensitivity.json and OUT/mesh_sensitivity.md.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass
from pathlib import Path

SIZES = (2.0, 1.5, 1.0, 0.75)


@dataclass(frozen=True)
class MeshSensitivityStudy:
    """The mesh study's settings (each size's run file stores its own sweep scenario).

    Attributes
    ----------
    sizes : cartilage and meniscus element sizes, mm, one sweep each (the coarsest first)
    moments_nm : the states' frontal moments, N m, as the main job takes them (0 first)
    """

    name: str = "mesh_sensitivity"
    sizes: tuple[float, ...] = SIZES
    moments_nm: tuple[float, ...] = (0.0,)

    def __post_init__(self) -> None:
        if not self.sizes:
            raise ValueError("MeshSensitivityStudy.sizes = (none): expected at least one element size, mm")
        if len({f"{h:g}" for h in self.sizes}) != len(self.sizes):  # each its own run file, h<size>
            raise ValueError(f"MeshSensitivityStudy.sizes = {','.join(f'{h:g}' for h in self.sizes)}: "
                             "expected each size once")
        build(self.sizes, self.moments_nm)  # each sweep checks its own size and moments

    def as_dict(self) -> dict:
        return dataclasses.asdict(self)


def build(sizes=SIZES, moments=(0.0,)):
    """The scenarios of the study (one per element size)."""
    from tiknee.knee.scenario import SweepScenario

    out = []
    for h in sizes:
        try:
            out.append(SweepScenario(name="mesh_sensitivity", element_size=float(h), moments_nm=tuple(moments)))
        except ValueError as exc:  # name the study's field
            raise ValueError(str(exc).replace("SweepScenario.element_size", "MeshSensitivityStudy.sizes")
                             .replace("SweepScenario.", "MeshSensitivityStudy.")) from None
    return out


def _label(sc) -> str:
    return f"h{sc.element_size:g}"


def _sweeps(study: MeshSensitivityStudy, out: Path) -> list:
    return [(out / _label(sc) / "run.h5", sc) for sc in build(study.sizes, study.moments_nm)]


def run_files(study: MeshSensitivityStudy, out: Path) -> list:
    """One run file per element size (:class:`tiknee.registry.RunTarget`)."""
    from tiknee.knee.sweep import sweep_targets

    return sweep_targets(_sweeps(study, out))


def run_scenario(study: MeshSensitivityStudy, out: Path, *, resume: bool = False, progress: bool = True,
                 metadata: dict | None = None, jobs: int = 1) -> None:
    """``tiknee run mesh_sensitivity``: one sweep per size, each resumable."""
    from tiknee.knee.sweep import run_sweeps

    run_sweeps(_sweeps(study, out), resume=resume, progress=progress, metadata=metadata,
               jobs=jobs)


def summarise(study: MeshSensitivityStudy, out: Path) -> list[Path]:
    """OUT/mesh_sensitivity.json and .md from the sizes' run files (those that have states)."""
    from tiknee.io import RunFile

    runs = {}
    for path, sc in _sweeps(study, out):
        if path.exists():
            with RunFile(path) as r:
                if r.n_states:
                    runs[sc.element_size] = path
    if not runs:
        return []
    from tiknee.post.studies import mesh_rows, mesh_table

    rows = mesh_rows(runs)
    (out / "mesh_sensitivity.json").write_text(json.dumps(rows, indent=2))
    md = "# Mesh sensitivity (Mootanah et al. 2014, Table 1 style)\n\n" + mesh_table(rows) + "\n"
    (out / "mesh_sensitivity.md").write_text(md)
    return [out / "mesh_sensitivity.md", out / "mesh_sensitivity.json"]


