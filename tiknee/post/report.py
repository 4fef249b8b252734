"""A Markdown report of one run: metadata, the Table 5 comparison, lift-off, figures 10-13.

Command line::

    python -m tiknee.post.report RUN.h5 --out DIR

writes ``DIR/report.md``, ``DIR/fig10_pressure_maps.png``, ``DIR/fig11_normalised.png``,
``DIR/fig12_share.png`` and ``DIR/fig13_knee.png`` (the deformed knee at the largest varus
moment). A run with states at only some Table 5 moments (a coarse CI run) is compared over the
common moments, and the report says which.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from tiknee.data import TABLE5_AXIAL_N, TABLE5_SOURCE, load_table5
from tiknee.io import KINEMATICS_NAMES, RunFile
from tiknee.post.compare import (
    ComparisonRow, compare_with_table5, lift_off_moment, match_moments, table5_curves,
)
from tiknee.post.compartments import CompartmentCurves, compartment_curves
from tiknee.post.maps import moment_title, pressure_maps
from tiknee.post.plots import plot_normalised, plot_share
from tiknee.post.render import render_knee

STATIC_LIFT_OFF_NM = TABLE5_AXIAL_N * (0.045 - 0.020)
"""The paper's frontal-plane static estimate of the lift-off moment: 374 N x (45 - 20) mm = 9.35 N m."""

PAPER_MEDIAL_SHARE_0NM = {"paper FE": 55.0, "cadaver": 43.0}
"""Medial share of the total force at 0 N m in Mootanah et al. (2014), Table 5, %."""

PENETRATION_TOL_MM = 0.05
"""Largest penetration accepted between contacting tissues, mm: 2 % of the 2.5 mm tibial
cartilage, several times below the 0.1-0.3 mm the cartilage compresses under 1-3 MPa (the knee tests
assert it on every contact node; the report states the worst)."""

FSE_HYPOTHESIS_PERCENT = 10.0
"""The paper's hypothesis: normalised model and measurement agree within 10 % FSE."""


def _f(x: Any, nd: int = 2) -> str:
    if x is None:
        return "-"
    x = float(x)
    return "-" if math.isnan(x) else f"{x:.{nd}f}"


def _table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> list[str]:
    out = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    out += ["| " + " | ".join(r) + " |" for r in rows]
    return out


def figure10_states(curves: CompartmentCurves) -> list[int]:
    """State indices for the pressure maps: largest varus, nearest 0, largest valgus (distinct)."""
    m = curves.moment_Nm
    picks = [int(np.argmax(m)), int(np.argmin(np.abs(m))), int(np.argmin(m))]
    unique = sorted(set(picks), key=lambda p: -m[p])
    return [int(curves.state_index[p]) for p in unique]


def _run_section(run: RunFile, path: Path, states: list[dict]) -> list[str]:
    meta, model = run.meta, run.model_attrs
    attrs = [run.state_attrs(i) for i in range(run.n_states)]
    steps = np.array([a["n_steps"] for a in attrs], dtype=float)
    wall = sum(float(a["wall_s"]) for a in attrs)
    standard = {"schema", "tiknee_version", "units", "scenario_name", "scenario", "created", "planned_states",
                "failure"}
    lines = [
        f"- file: `{path.name}` (schema {meta.get('schema')}, created {meta.get('created')})",
        f"- scenario: **{meta.get('scenario_name')}**; tiknee {meta.get('tiknee_version')}",
    ]
    extra = {k: v for k, v in meta.items() if k not in standard}
    if extra:
        lines.append("- " + ", ".join(f"{k}: {v}" for k, v in sorted(extra.items())))
    parts = ", ".join(f"{name} {cells.shape[0]} {ct}" for name, (ct, cells) in run.parts.items())
    lines.append(f"- mesh: {model.get('n_elements')} elements, {model.get('n_nodes')} nodes ({parts})")
    rigid = meta.get("scenario", {}).get("model", {}).get("rigid_bones")
    if rigid is not None:
        lines.append("- bones: "
                     + ("tibia and fibula rigid" if rigid else "tibia and fibula deformable (T4, Table 3 bone)")
                     + "; femur rigid and fixed")
        lines.append("- meniscal horns: " + _horns(meta))
    lines.append(f"- states: {run.n_states}; total wall time {wall:.1f} s")
    if attrs:
        last = attrs[-1]
        lines += [
            f"- steps per state: mean {steps.mean():.0f}, min {steps.min():.0f}, max {steps.max():.0f}",
            f"- final state residual {float(last['residual']):.3g}, "
            f"displacement change {float(last['disp_change']):.3g}; "
            f"largest residual over states {max(float(a['residual']) for a in attrs):.3g}",
            f"- KE/IE: final {float(last['ke_ie_ratio']):.3g}, "
            f"largest {max(float(a['ke_ie_ratio']) for a in attrs):.3g}",
        ]
        stalled = [f"{float(a['moment_Nm']):g}" for a in attrs if not bool(a.get("converged", True))]
        if stalled:
            tol = attrs[0].get("tol_force", "the tolerance")
            lines.append(f"- **not converged to the force tolerance {tol}** (the relaxation stalled below the "
                         f"acceptance limit; see each state's residual below): {len(stalled)} states, at "
                         f"{', '.join(stalled)} N m")
        else:
            lines.append("- every state converged to the force tolerance")
        worst = (0.0, None, None)
        for st in states:
            for name, c in st.get("contact", {}).items():
                g = float(np.min(c["gap"], initial=0.0))
                if g < worst[0]:
                    worst = (g, name, float(st["moment_Nm"]))
        if worst[1] is not None:
            lines.append(f"- largest penetration over all states and contact nodes: {-worst[0]:.3g} mm ({worst[1]}, "
                         f"{worst[2]:g} N m); tolerance {PENETRATION_TOL_MM:g} mm")
    scenario = meta.get("scenario", {})
    settings = ",\n".join(f"  {json.dumps(k)}: {json.dumps(v)}" for k, v in sorted(scenario.items()))
    lines += ["", "<details><summary>scenario settings</summary>", "", "```json",
              "{\n" + settings + "\n}" if settings else "{}", "```", "", "</details>"]
    return lines


def _comparison_section(curves: CompartmentCurves) -> tuple[list[str], list[ComparisonRow]]:
    table_m = load_table5()["moment_Nm"]
    _, _, missing = match_moments(curves.moment_Nm, table_m)
    lines: list[str] = []
    try:
        rows = compare_with_table5(curves, require_all=False)
    except ValueError as exc:
        return [f"No comparison possible: {exc}"], []
    compared = rows[0].moments
    if missing:
        lines.append(f"Compared at the {len(compared)} of 31 Table 5 moments with a state: "
                     f"{', '.join(f'{m:g}' for m in compared)} N m (missing: {', '.join(f'{m:g}' for m in missing)}). "
                     "Normalised series are divided by their maxima over these moments, "
                     "for tiknee and the paper alike.")
    else:
        lines.append("Compared at all 31 Table 5 moments (15 N m varus to 15 N m valgus).")
    lines.append("")
    names = {"force": "force", "peak_pressure": "peak pressure", "share": "force share"}
    body = [
        [names[r.quantity], r.compartment, r.kind, r.unit, _f(r.rmse, 3), _f(r.fse_percent), _f(r.paper_rmse, 3),
         _f(r.paper_fse_percent), _f(r.vs_paper_rmse, 3), _f(r.vs_paper_fse_percent)]
        for r in rows
    ]
    lines += _table(["quantity", "compartment", "kind", "unit", "tiknee RMSE", "tiknee FSE %", "paper FE RMSE",
                     "paper FE FSE %", "tiknee vs paper FE RMSE", "tiknee vs paper FE FSE %"], body)
    return lines, rows


def _lift_off_section(curves: CompartmentCurves) -> list[str]:
    exp, fe = table5_curves("exp"), table5_curves("fe")
    body = []
    for side, comp in (("varus", "lateral"), ("valgus", "medial")):
        vals = [lift_off_moment(c.moment_Nm, getattr(c, f"{comp}_force"), c.axial_N, side=side)
                for c in (curves, exp, fe)]
        body.append([f"{side} ({comp} force <= 1 % of axial)"]
                    + [f"{v:.2f} N m" if v is not None else "not reached" for v in vals]
                    + [f"{STATIC_LIFT_OFF_NM:.2f} N m"])
    return _table(["lift-off", "tiknee", "measured", "paper FE", "static estimate 374 N x (0.045 - 0.020) m"], body)


def _share_section(curves: CompartmentCurves) -> list[str]:
    at0 = np.flatnonzero(np.abs(curves.moment_Nm) <= 1e-6)
    tk = f"{curves.medial_share[at0[0]]:.1f} %" if at0.size else "no 0 N m state"
    return [f"Medial share of the compartment force at 0 N m: tiknee {tk}; paper FE "
            f"{PAPER_MEDIAL_SHARE_0NM['paper FE']:.0f} %, cadaver {PAPER_MEDIAL_SHARE_0NM['cadaver']:.0f} %."]


def _hypothesis_sentence(rows: list[ComparisonRow]) -> str:
    norm = [r for r in rows if r.kind == "normalised"]
    if not norm:
        return "The 10 % FSE hypothesis could not be tested (no comparison)."
    worst = max(norm, key=lambda r: r.fse_percent)
    over = [f"{r.compartment} {r.quantity.replace('_', ' ')} ({r.fse_percent:.2f} %)" for r in norm
            if r.fse_percent >= FSE_HYPOTHESIS_PERCENT]
    n = len(norm[0].moments)
    if n < 3:
        return (f"The 10 % FSE hypothesis cannot be judged from {n} compared moment(s): normalised curves need a sweep "
                f"(largest normalised FSE here {worst.fse_percent:.2f} %).")
    if not over:
        return (f"The paper's hypothesis (normalised force and peak pressure within {FSE_HYPOTHESIS_PERCENT:g} % FSE "
                f"of the measurement) holds for tiknee over the {n} compared moments: the largest normalised FSE is "
                f"{worst.fse_percent:.2f} % ({worst.compartment} {worst.quantity.replace('_', ' ')}).")
    return (f"The paper's hypothesis (normalised force and peak pressure within {FSE_HYPOTHESIS_PERCENT:g} % FSE "
            f"of the measurement) does not hold for tiknee over the {n} compared moments: {', '.join(over)} exceed it.")


def _horns(meta: dict) -> str:
    """How the run's meniscal horns were attached, from its stored scenario."""
    model = meta.get("scenario", {}).get("model", {})
    if model.get("rigid_bones") and model.get("horns_slide", False):
        return ("end faces follow the tibia across its axis and slide freely along it (they anchor the hoop "
                "tension; their axial load reaches the tibia through the tibial cartilage)")
    return "end faces fully attached to the tibia (they pass axial load straight to the bone)"


def _load_path_section(run: RunFile, curves: CompartmentCurves, states: list[dict]) -> list[str]:
    """Where the axial load goes, per state: into the tibial cartilage (the compartment forces),
    the meniscal attachments (horns and rim springs) or the ligaments; forces on the tibia along
    its axis, N (compressive > 0 for contact and attachments, ligament tension > 0). "balance" is
    the issue's check: contact minus (axial load + the ligaments' axial components), % of axial."""
    body = []
    for pos in range(len(curves)):
        s = states[int(curves.state_index[pos])]
        if "attachment_force" not in s or "tibial_contact_force" not in s:
            return []
        contact, attach = -float(s["tibial_contact_force"][2]), -float(s["attachment_force"][2])
        lig = s["ligament_force"][:, 2]
        axial = float(s["axial_N"])
        body.append([_f(curves.moment_Nm[pos], 1), _f(axial, 1), _f(contact, 1), _f(attach, 1),
                     _f(100.0 * attach / axial, 1)] + [_f(v, 1) for v in lig]
                    + [_f(100.0 * (contact - axial - float(lig.sum())) / axial, 2)])
    names = [str(n).upper() for n in run.ligament_names]
    return (["Along the tibial axis the applied load, pressing the tibia onto the femur, is carried by the "
             "tibial cartilage (the compartment forces), by the meniscal horns and rim springs where they pass "
             "load from the menisci straight to the tibia without crossing the tibial cartilage, and by the "
             "ligaments (positive: tension, pulling the tibia toward the femur; negative: the solid bundle "
             "compressed). Meniscal horns: " + _horns(run.meta) + ". Balance: tibial cartilage minus (axial + "
             "ligaments), % of axial. The cadaver's sensor lay on the plateau under the menisci, and the "
             "paper's FE compartments carried 392 N at 0 N m.", ""]
            + _table(["moment N m", "axial N", "tibial cartilage N", "horns + rim springs N", "% of axial"]
                     + [f"{n} N" for n in names] + ["balance %"], body))


def _state_section(curves: CompartmentCurves, states: list[dict]) -> list[str]:
    body = []
    for pos in range(len(curves)):
        i = int(curves.state_index[pos])
        s = states[i]
        kin = s.get("kinematics")
        kin_cells = [_f(v) for v in kin] if kin is not None else ["-"] * len(KINEMATICS_NAMES)
        body.append([str(i), str(s.get("name", "")), _f(curves.moment_Nm[pos], 1), _f(curves.medial_force[pos], 1),
                     _f(curves.lateral_force[pos], 1), _f(curves.medial_peak_pressure[pos], 3),
                     _f(curves.lateral_peak_pressure[pos], 3), _f(curves.medial_share[pos], 1), str(int(s["n_steps"])),
                     f"{float(s['residual']):.2e}", _f(s["wall_s"], 1)] + kin_cells)
    header = ["#", "name", "moment N m", "medial N", "lateral N", "medial peak MPa", "lateral peak MPa", "medial %",
              "steps", "residual", "wall s"] + list(KINEMATICS_NAMES)
    return _table(header, body)


def completeness(run: RunFile, failure: str | None = None) -> list[str]:
    """Sentences saying that a run is incomplete (states present of those planned) and how it
    failed, if it did: the failure the file records, or ``failure`` (what stopped the run when
    it could not be recorded, e.g. a full disk); empty for a finished run."""
    out = []
    planned, recorded = run.planned_states, run.failure
    if planned is not None and run.n_states < planned:
        if recorded:
            how = ("it failed (below). A failed state fails again with the same settings: change them "
                   "(the tolerance, the moments, the mesh) and start a new run")
        elif failure:
            how = "it stopped (below); `tiknee run ... --resume` with the same options continues it"
        else:
            how = "it was interrupted or is still running; `tiknee run ... --resume` with the same options continues it"
        out.append(f"Incomplete run: {run.n_states} of {planned} planned states; {how}.")
    if recorded:
        first = str(recorded.get("message", "")).strip().splitlines()
        out.append(f"The run failed at state {recorded.get('state')} ({recorded.get('name')}): "
                   f"{recorded.get('error')}: {first[0] if first else ''}")
    elif failure:
        out.append(f"The run stopped: {failure}")
    return out


def run_summary(h5_path: str | Path) -> list[str]:
    """A few lines for the terminal at the end of a run: states, the normalised and absolute
    force FSE and the normalised peak-pressure FSE against the cadaver, lift-off, medial share."""
    with RunFile(h5_path) as run:
        lines = completeness(run)
        n = run.n_states
        if n == 0:
            return lines + ["no complete state"]
        attrs = [run.state_attrs(i) for i in range(n)]
        stalled = sum(not bool(a.get("converged", True)) for a in attrs)
        lines.append(f"states: {n}" + (f" ({stalled} stalled below the acceptance limit)" if stalled else
                                       ", every one converged"))
        if "prescribed_flexion_deg" in attrs[0] or not any(p.get("tibial", False)
                                                             for p in run.contact_passes.values()):
            return lines
        curves, _ = compartment_curves(run).unique_by_moment()
    try:
        rows = compare_with_table5(curves, require_all=False)
    except ValueError as exc:
        return lines + [f"no Table 5 comparison: {exc}"]
    fse = {(r.quantity, r.compartment, r.kind): r.fse_percent for r in rows}

    def pair(q: str, kind: str) -> str:
        return " / ".join(_f(fse.get((q, c, kind)), 1) for c in ("medial", "lateral"))

    lines.append(f"FSE vs cadaver, medial / lateral, % (over {len(rows[0].moments)} moments): normalised force "
                 f"{pair('force', 'normalised')}, normalised peak pressure {pair('peak_pressure', 'normalised')}, "
                 f"absolute force {pair('force', 'absolute')}")
    exp = table5_curves("exp")
    lift = []
    for side, comp in (("varus", "lateral"), ("valgus", "medial")):
        v, m = (lift_off_moment(c.moment_Nm, getattr(c, f"{comp}_force"), c.axial_N, side=side) for c in (curves, exp))
        lift.append(f"{side} {v:.2f} N m" if v is not None else f"{side} not reached")
        lift[-1] += f" (cadaver {m:.2f})" if m is not None else ""
    lines.append("lift-off: " + ", ".join(lift))
    lines += _share_section(curves)
    return lines


def _generic_report(run: RunFile, h5_path: Path, out: Path) -> Path:
    """The report of a run of any model (no knee data): the run, and per state the solver's
    statistics and each contact pass' total normal force, contact area and peak pressure."""
    meta, model = run.meta, run.model_attrs
    passes = run.contact_passes
    parts = ", ".join(f"{name} {cells.shape[0]} {ct}" for name, (ct, cells) in run.parts.items())
    lines = [f"# tiknee run report: {meta.get('scenario_name')}", ""]
    lines += [f"**{s}**" for s in completeness(run)] + ([""] if completeness(run) else [])
    lines += ["## Run", "", f"- file: `{h5_path.name}` (schema {meta.get('schema')}, created {meta.get('created')})",
              f"- tiknee {meta.get('tiknee_version')}; mesh: {model.get('n_elements')} elements, "
              f"{model.get('n_nodes')} nodes ({parts})", f"- states: {run.n_states}", "", "## States", ""]
    header = ["#", "name", "steps", "residual", "converged"]
    for name in passes:
        header += [f"{name} force N", f"{name} area mm^2", f"{name} peak MPa"]
    body = []
    for i in range(run.n_states):
        s = run.state(i)
        row = [str(i), str(s.get("name", "")), str(int(s["n_steps"])), f"{float(s['residual']):.2e}",
               "yes" if bool(s.get("converged", True)) else "stalled"]
        for name, p in passes.items():
            c = s.get("contact", {}).get(name)
            if c is None:
                row += ["-", "-", "-"]
                continue
            fn = np.asarray(c["fn"])
            row += [_f(fn.sum(), 3), _f(np.asarray(p["slave_area"])[fn > 0].sum(), 2),
                    _f(np.max(c["pressure"], initial=0.0), 3)]
        body.append(row)
    lines += _table(header, body)
    report = out / "report.md"
    report.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return report


def make_report(h5_path: str | Path, out_dir: str | Path, failure: str | None = None) -> Path:
    """Write ``report.md`` and figures 10-12 for one varus/valgus knee run (any other run, passive
    flexion or a model of the user's: its states and contact totals, :func:`_generic_report`).

    Parameters
    ----------
    h5_path
        The run file.
    out_dir
        Folder for ``report.md``, ``fig10_pressure_maps.png``, ``fig11_normalised.png``,
        ``fig12_share.png``, ``fig13_knee.png`` (created if needed).

    Returns
    -------
    pathlib.Path
        The report file.

    ``failure`` names what stopped the run where the run file could not record it (a full disk).
    """
    h5_path, out = Path(h5_path), Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    with RunFile(h5_path) as run:
        if run.n_states == 0:
            raise ValueError(f"{h5_path}: no complete state to report")
        if "prescribed_flexion_deg" in run.state_attrs(0) or not any(
                p.get("tibial", False) for p in run.contact_passes.values()):
            # not a varus/valgus sweep (passive flexion, a model of the user's): no Table 5
            # comparison; passive flexion's kinematics table is its own (OUT/passive_flexion.md)
            return _generic_report(run, h5_path, out)
        states = [run.state(i) for i in range(run.n_states)]  # read once for the sections below
        all_curves = compartment_curves(run)
        curves, dropped = all_curves.unique_by_moment()
        plot_normalised(curves, out / "fig11_normalised.png")
        plot_share(curves, out / "fig12_share.png")
        maps_states = figure10_states(curves)
        pressure_maps(run, maps_states, out / "fig10_pressure_maps.png")
        varus = int(np.argmax(run.moments))  # the largest varus moment (15 N m in the main job)
        render_knee(run, varus, out / "fig13_knee.png")
        comparison, rows = _comparison_section(curves)
        lines = [f"# tiknee run report: {run.meta.get('scenario_name')}", ""]
        status = completeness(run, failure)
        if status:
            lines += [f"**{s}**" for s in status] + [""]
        lines += ["## Run", ""]
        lines += _run_section(run, h5_path, states)
        if dropped:
            lines += ["", f"States {[int(all_curves.state_index[d]) for d in dropped]} repeat an earlier moment "
                          "and are left out of the curves and comparisons (the first state at each moment is used)."]
        lines += ["", "## Comparison with Mootanah et al. (2014), Table 5", "", f"Source: {TABLE5_SOURCE}.", "",
                  "RMSE and FSE (% of the larger maximum of the two series) vs the in vitro measurement; "
                  "beside them the paper's FE model vs the same measurement, computed by the same code, and "
                  "tiknee vs the paper's FE model.", ""]
        lines += comparison
        lines += ["", _hypothesis_sentence(rows), "", "## Lift-off", ""]
        lines += _lift_off_section(curves)
        lines += ["", "## Medial share at 0 N m", ""] + _share_section(curves)
        load_path = _load_path_section(run, curves, states)
        if load_path:
            lines += ["", "## Load path", ""] + load_path
        titles = ", ".join(moment_title(run.state_attrs(i)["moment_Nm"]) for i in maps_states)
        lines += ["", "## Figures", "",
                  f"Figure 10: tibial contact pressure ({titles}), one colour scale.", "",
                  "![pressure maps](fig10_pressure_maps.png)", "",
                  "Figure 11: normalised peak pressure and force (markers measured, dashed paper FE, solid tiknee).",
                  "", "![normalised](fig11_normalised.png)", "",
                  "Figure 12: compartment force as % of the total.", "", "![share](fig12_share.png)", "",
                  f"Figure 13: the deformed knee at {moment_title(float(run.moments[varus]))}, coloured by "
                  "contact pressure (femur and femoral cartilage see-through; grey: no contact).", "",
                  "![knee](fig13_knee.png)", "",
                  "## States", "",
                  "Kinematics (Grood-Suntay) are changes from the model's reference pose, the unloaded knee "
                  "as built at the scenario's flexion (20 deg): flexion 0 means the knee stays at 20 deg.", ""]
        lines += _state_section(curves, states)
    report = out / "report.md"
    report.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return report


def main(argv: Sequence[str] | None = None) -> int:
    """Command line: ``python -m tiknee.post.report RUN.h5 --out DIR``."""
    parser = argparse.ArgumentParser(prog="python -m tiknee.post.report", description=__doc__.splitlines()[0])
    parser.add_argument("run", type=Path, help="run file (HDF5)")
    parser.add_argument("--out", type=Path, default=None, help="output folder (default: the run file's folder)")
    args = parser.parse_args(argv)
    report = make_report(args.run, args.out if args.out is not None else args.run.parent)
    print(report)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
