"""The studies' tables and run-against-run comparisons (no Taichi): mesh sensitivity (Table 1
style), rigid against deformable bones (Table 2 style) and passive flexion's kinematics, each
read from the study's run files (:mod:`tiknee.studies` writes them).
"""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import numpy as np

MODELS = ("rigid", "deformable")
QUANTITIES = (("lateral_force", "N"), ("medial_force", "N"), ("lateral_peak_pressure", "MPa"),
              ("medial_peak_pressure", "MPa"))


def bone_compare(curves: dict, kinematics: dict, moments: dict) -> dict:
    """The Table-2-style comparison of the two runs' curves (no Taichi).

    ``curves``: model -> :class:`~tiknee.post.CompartmentCurves`; ``kinematics``: model ->
    (n_states, 6) array; ``moments``: model -> the states' moments (must agree).
    """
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


def bone_rows(runs: dict[str, Path]) -> dict:
    """Read both run files and compare them; adds each run's element counts, increments and time."""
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
    out = bone_compare(sub_c, sub_k, {k: common for k in MODELS})
    out["runs"] = info
    out["not_compared_Nm"] = missing
    return out


def bone_table(result: dict) -> str:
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


def mesh_rows(runs: dict[float, Path]) -> list[dict]:
    """Rows of the table from the run files (no Taichi)."""
    from tiknee.io import RunFile
    from tiknee.post import compartment_curves

    rows = []
    for h, path in runs.items():
        with RunFile(path) as r:
            c = compartment_curves(r)
            n = {k: int(len(cells)) for k, (_, cells) in r.parts.items()}
            steps = [r.state_attrs(i)["n_steps"] for i in range(r.n_states)]
            wall = sum(r.state_attrs(i)["wall_s"] for i in range(r.n_states))
        rows.append({"element_size_mm": h, "femoral_cartilage": n["femoral_cartilage"],
                     "tibial_cartilage": n["medial_tibial_cartilage"] + n["lateral_tibial_cartilage"],
                     "menisci": n["medial_meniscus"] + n["lateral_meniscus"],
                     "moments_Nm": [float(m) for m in c.moment_Nm],
                     "medial_peak_MPa": [float(p) for p in c.medial_peak_pressure],
                     "lateral_peak_MPa": [float(p) for p in c.lateral_peak_pressure],
                     "max_peak_MPa": float(max(c.medial_peak_pressure.max(), c.lateral_peak_pressure.max())),
                     "steps": steps, "wall_s": wall})
    finest = min(rows, key=lambda r: r["element_size_mm"])["max_peak_MPa"]
    for r in rows:
        r["change_vs_finest_pct"] = 100.0 * (r["max_peak_MPa"] - finest) / finest
    return rows


def mesh_table(rows: list[dict]) -> str:
    lines = ["| element size (mm) | femoral cartilage | tibial cartilage | menisci | max peak pressure (MPa) | "
             "change vs finest (%) | steps | wall s |", "|---|---|---|---|---|---|---|---|"]
    for r in sorted(rows, key=lambda r: -r["element_size_mm"]):
        lines.append(f"| {r['element_size_mm']:g} | {r['femoral_cartilage']} | {r['tibial_cartilage']} | "
                     f"{r['menisci']} | {r['max_peak_MPa']:.3f} | {r['change_vs_finest_pct']:+.2f} | "
                     f"{sum(r['steps'])} | {r['wall_s']:.0f} |")
    return "\n".join(lines)


def flexion_rows(path: Path) -> list[dict]:
    """The table rows of a passive-flexion run file (read without Taichi); the compartment forces
    are the post-processor's (:func:`tiknee.post.compartment_curves`)."""
    from tiknee.io import RunFile
    from tiknee.io.runfile import KINEMATICS_NAMES
    from tiknee.post import compartment_curves

    rows = []
    with RunFile(path) as rf:
        names = rf.ligament_names
        curves = compartment_curves(rf)
        for i in range(rf.n_states):
            st = rf.state(i)
            row = {"prescribed_flexion_deg": float(st["prescribed_flexion_deg"])}
            row.update({k: float(v) for k, v in zip(KINEMATICS_NAMES, st["kinematics"])})
            row.update({"medial_force_N": float(curves.medial_force[i]),
                        "lateral_force_N": float(curves.lateral_force[i]),
                        "ligament_force_N": {n: float(np.linalg.norm(f)) for n, f in zip(names, st["ligament_force"])},
                        "steps": int(st["n_steps"]), "residual": float(st["residual"]), "wall_s": float(st["wall_s"])})
            rows.append(row)
    return rows


def flexion_plot(rows: list[dict], out_png: Path) -> Path:
    """Passive flexion's rotations and translations against the prescribed flexion (Agg canvas)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    a = [r["prescribed_flexion_deg"] for r in rows]
    fig = Figure(figsize=(10, 4))
    panels = ((("varus_deg", "internal_rotation_deg"), "_deg", "rotation (deg)"),
              (("medial_mm", "anterior_mm", "distraction_mm"), "_mm", "translation (mm)"))
    for j, (keys, unit, label) in enumerate(panels):
        ax = fig.add_subplot(1, 2, j + 1)
        for k in keys:
            ax.plot(a, [r[k] for r in rows], marker="o", label=k.replace(unit, ""))
        ax.set_xlabel("flexion (deg)")
        ax.set_ylabel(label)
        ax.legend()
        ax.grid(alpha=0.3)
    fig.suptitle("Passive flexion: tibia relative to femur (Grood-Suntay)")
    fig.tight_layout()
    FigureCanvasAgg(fig)
    fig.savefig(out_png, dpi=120)
    return Path(out_png)
