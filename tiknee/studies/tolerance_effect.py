"""What the equilibrium tolerance changes in the knee's compartment forces and peak pressures.

Physics: the main job's knee and loads (``tiknee run mootanah2014``) at a few moments, solved
twice on one built model, with the sweep's tolerance (residual force norm 2e-3 of the load) and
a tighter one (5e-4). Reported per moment and compartment: force and peak pressure at both
tolerances and their difference, and the increments taken.

Output (``tiknee run tolerance_effect --out OUT``): OUT/tol<tolerance>/run.h5 per tolerance,
OUT/tolerance_effect.json and OUT/tolerance_effect.md.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass
from pathlib import Path


@dataclass(frozen=True)
class ToleranceStudy:
    """The tolerance study's settings.

    Attributes
    ----------
    element_size : cartilage and meniscus element size, mm
    moments_nm : the states' frontal moments, N m, as the main job takes them (0 first)
    tolerances : the equilibrium tolerances compared (``SweepScenario.tol_force``), loosest first
    """

    name: str = "tolerance_effect"
    element_size: float = 2.0
    moments_nm: tuple[float, ...] = (0.0, 6.0, -3.0)
    tolerances: tuple[float, ...] = (2e-3, 5e-4)

    def __post_init__(self) -> None:
        if len(self.tolerances) != 2 or not self.tolerances[0] > self.tolerances[1] \
                or f"{self.tolerances[0]:g}" == f"{self.tolerances[1]:g}":
            raise ValueError(f"ToleranceStudy.tolerances = {','.join(f'{t:g}' for t in self.tolerances)}: "
                             "expected two different tolerances, the loose one first")
        build(self.element_size, self.moments_nm, self.tolerances)  # each sweep checks its settings

    def as_dict(self) -> dict:
        return dataclasses.asdict(self)


def build(element_size: float = 2.0, moments=(0.0, 6.0, -3.0), tolerances=(2e-3, 5e-4)):
    """One scenario per tolerance."""
    from tiknee.knee.scenario import SweepScenario

    try:
        base = SweepScenario(name="tolerance_effect", element_size=element_size, moments_nm=tuple(moments))
        return [dataclasses.replace(base, tol_force=t) for t in tolerances]
    except ValueError as exc:  # name the study's field
        raise ValueError(str(exc).replace("SweepScenario.tol_force", "ToleranceStudy.tolerances")
                         .replace("SweepScenario.", "ToleranceStudy.")) from None


def _path(out: Path, sc) -> Path:
    return out / f"tol{sc.tol_force:g}" / "run.h5"


def _sweeps(study: ToleranceStudy, out: Path) -> list:
    return [(_path(out, sc), sc) for sc in build(study.element_size, study.moments_nm, study.tolerances)]


def run_files(study: ToleranceStudy, out: Path) -> list:
    """One run file per tolerance (:class:`tiknee.registry.RunTarget`)."""
    from tiknee.knee.sweep import sweep_targets

    return sweep_targets(_sweeps(study, out))


def run_scenario(study: ToleranceStudy, out: Path, *, resume: bool = False, progress: bool = True,
                 metadata: dict | None = None, jobs: int = 1) -> None:
    """``tiknee run tolerance_effect``: the sweep at each tolerance on one built model."""
    from tiknee.knee.sweep import run_sweeps

    run_sweeps(_sweeps(study, out), resume=resume, progress=progress, metadata=metadata, one_model=True,
               jobs=jobs)


def summarise(study: ToleranceStudy, out: Path) -> list[Path]:
    """OUT/tolerance_effect.json and .md from both run files (once both have every state)."""
    from tiknee.io import RunFile
    from tiknee.post import compartment_curves

    scs = build(study.element_size, study.moments_nm, study.tolerances)
    res = {}
    for sc in scs:
        path = _path(out, sc)
        if not path.exists():
            return []
        with RunFile(path) as r:
            if r.n_states < len(sc.moments_nm):
                return []
            c = compartment_curves(r)
            steps = [int(r.state_attrs(i)["n_steps"]) for i in range(r.n_states)]
            wall = [float(r.state_attrs(i)["wall_s"]) for i in range(r.n_states)]
        res[sc.tol_force] = {"moment_Nm": [float(m) for m in c.moment_Nm],
                             "medial_force": [float(v) for v in c.medial_force],
                             "lateral_force": [float(v) for v in c.lateral_force],
                             "medial_peak": [float(v) for v in c.medial_peak_pressure],
                             "lateral_peak": [float(v) for v in c.lateral_peak_pressure],
                             "steps": steps, "wall_s": wall}
    (out / "tolerance_effect.json").write_text(json.dumps({str(k): v for k, v in res.items()}, indent=2))
    loose, tight = (res[sc.tol_force] for sc in scs)
    lines = [f"# Tolerance effect (element size {study.element_size:g} mm)", "",
             f"| moment N m | quantity | tol {scs[0].tol_force:g} | tol {scs[1].tol_force:g} | difference |",
             "|---|---|---|---|---|"]
    for i, m in enumerate(loose["moment_Nm"]):
        for q, unit in (("medial_force", "N"), ("lateral_force", "N"), ("medial_peak", "MPa"), ("lateral_peak", "MPa")):
            a, b = loose[q][i], tight[q][i]
            lines.append(f"| {m:g} | {q} ({unit}) | {a:.3f} | {b:.3f} | {a - b:+.3f} |")
        lines.append(f"| {m:g} | increments | {loose['steps'][i]} | {tight['steps'][i]} | |")
    (out / "tolerance_effect.md").write_text("\n".join(lines) + "\n")
    return [out / "tolerance_effect.md", out / "tolerance_effect.json"]
