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
from types import SimpleNamespace

MODELS = ("rigid", "deformable")
QUANTITIES = (("lateral_force", "N"), ("medial_force", "N"), ("lateral_peak_pressure", "MPa"),
              ("medial_peak_pressure", "MPa"))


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


def run_files(study: BoneModelStudy, out: Path) -> list:
    """The rigid and the deformable run file (:class:`tiknee.registry.RunTarget`)."""
    from tiknee.registry import RunTarget

    return [RunTarget(out / name / "run.h5", sc.as_dict(), len(sc.moments_nm))
            for name, sc in build(study.element_size, study.moments_nm).items()]


def run_scenario(study: BoneModelStudy, out: Path, *, resume: bool = False, progress: bool = True,
                 metadata: dict | None = None) -> None:
    """``tiknee run bone_model``: the sweep with rigid, then with deformable bones."""
    from tiknee.knee.sweep import run_sweep
    from tiknee.registry import finished

    for name, sc in build(study.element_size, study.moments_nm).items():
        path = out / name / "run.h5"
        if resume and finished(path, len(sc.moments_nm)):
            continue
        run_sweep(sc, path, resume=resume and path.exists(), progress=progress, metadata=metadata)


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
    result = summarise_runs(runs)
    size = scenarios["rigid"].element_size
    result["element_size_mm"] = size
    (out / "bone_model.json").write_text(json.dumps(result, indent=2))
    md = ("# Rigid against deformable bones (Mootanah et al. 2014, Table 2 style)\n\n"
          f"Element size {size:g} mm in cartilage and menisci.\n\n" + table(result) + "\n")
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
            for name in MODELS}


def compare(curves: dict, kinematics: dict, moments: dict) -> dict:
    """The Table-2-style comparison of the two runs' curves (no Taichi).

    ``curves``: model -> :class:`~tiknee.post.CompartmentCurves`; ``kinematics``: model ->
    (n_states, 6) array; ``moments``: model -> the states' moments (must agree).
    """
    import numpy as np

    from tiknee.io import KINEMATICS_NAMES
    from tiknee.post.metrics import fse_percent, rmse

    a, b = (np.asarray(moments[m], float) for m in MODELS)
    if a.shape != b.shape or not np.array_equal(a, b):
        raise ValueError(f"the two runs have different states: rigid {a.tolist()}, deformable {b.tolist()}")
    rows = []
    for q, unit in QUANTITIES:
        r, d = (np.asarray(getattr(curves[m], q), float) for m in MODELS)
        rows.append({"quantity": q, "unit": unit, "rmse": rmse(r, d), "max_rigid": float(r.max()),
                     "max_deformable": float(d.max()), "fse_pct": fse_percent(r, d),
                     "max_abs_diff": float(np.abs(r - d).max()),
                     "moment_of_max_diff_Nm": float(a[int(np.argmax(np.abs(r - d)))])})
    kr, kd = (np.asarray(kinematics[m], float) for m in MODELS)
    kin = {name: float(np.abs(kr[:, j] - kd[:, j]).max()) for j, name in enumerate(KINEMATICS_NAMES)}
    share = {m: np.asarray(curves[m].medial_share, float) for m in MODELS}
    return {"moments_Nm": a.tolist(), "rows": rows, "kinematics_max_abs_diff": kin,
            "medial_share_max_abs_diff_pct": float(np.abs(share["rigid"] - share["deformable"]).max())}


def summarise_runs(runs: dict[str, Path]) -> dict:
    """Read both run files and compare them; adds each run's element counts, increments and time."""
    import numpy as np

    from tiknee.io import RunFile
    from tiknee.post import compartment_curves

    curves, kin, moments, info = {}, {}, {}, {}
    for m, path in runs.items():
        with RunFile(path) as r:
            curves[m] = compartment_curves(r)
            kin[m] = np.array([r.state(i)["kinematics"] for i in range(r.n_states)])
            moments[m] = curves[m].moment_Nm
            attrs = [r.state_attrs(i) for i in range(r.n_states)]
            info[m] = {"elements": int(sum(len(cells) for _, cells in r.parts.values())),
                       "bone_elements": int(sum(len(r.parts[p][1]) for p in ("tibia", "fibula") if p in r.parts)),
                       "increments": [int(s["n_steps"]) for s in attrs],
                       "converged": [bool(s["converged"]) for s in attrs],
                       "solve_s": float(sum(s["wall_s"] for s in attrs))}
    # compare the states both runs have (an interrupted run, to be resumed, has fewer)
    common = [float(m) for m in moments["rigid"] if m in set(np.asarray(moments["deformable"]).tolist())]
    missing = {k: [float(m) for m in moments[k] if m not in common] for k in MODELS}
    sub_c, sub_k = {}, {}
    for k in MODELS:
        idx = [int(np.flatnonzero(np.asarray(moments[k]) == m)[0]) for m in common]
        sub_c[k] = SimpleNamespace(moment_Nm=np.asarray(common), medial_share=np.asarray(curves[k].medial_share)[idx],
                                   **{q: np.asarray(getattr(curves[k], q))[idx] for q, _ in QUANTITIES})
        sub_k[k] = kin[k][idx]
    out = compare(sub_c, sub_k, {k: common for k in MODELS})
    out["runs"] = info
    out["not_compared_Nm"] = missing
    return out


def table(result: dict) -> str:
    lines = ["| | " + " | ".join(f"{q.replace('_', ' ')} ({u})" for q, u in QUANTITIES) + " |",
             "|---" * (len(QUANTITIES) + 1) + "|"]
    rows = result["rows"]
    lines.append("| RMSE (rigid vs deformable) | " + " | ".join(f"{r['rmse']:.4g}" for r in rows) + " |")
    lines.append("| maximum value | " + " | ".join(f"{max(r['max_rigid'], r['max_deformable']):.4g}" for r in rows)
                 + " |")
    lines.append("| %FSE | " + " | ".join(f"{r['fse_pct']:.2f} %" for r in rows) + " |")
    lines.append("| largest difference (at N m) | " + " | ".join(
        f"{r['max_abs_diff']:.3g} ({r['moment_of_max_diff_Nm']:+g})" for r in rows) + " |")
    kin = result["kinematics_max_abs_diff"]
    lines += ["", "Largest kinematic differences: " + ", ".join(f"{k} {v:.3g}" for k, v in kin.items())
              + f"; medial share {result['medial_share_max_abs_diff_pct']:.2f} points."]
    skipped = {k: v for k, v in result.get("not_compared_Nm", {}).items() if v}
    if skipped:
        lines += ["", "Not compared (states only one run has, e.g. an interrupted run to resume): "
                  + "; ".join(f"{k} {', '.join(f'{m:+g}' for m in v)} N m" for k, v in skipped.items()) + "."]
    runs = result.get("runs")
    if runs:
        lines += ["", "| bones | elements | of which bone | states converged | increments (min / mean / max) | "
                      "solve s |", "|---|---|---|---|---|---|"]
        for m, r in runs.items():
            inc = r["increments"]
            lines.append(f"| {m} | {r['elements']} | {r['bone_elements']} | {sum(r['converged'])} / {len(inc)} | "
                         f"{min(inc)} / {sum(inc) / len(inc):.0f} / {max(inc)} | {r['solve_s']:.0f} |")
    return "\n".join(lines)
