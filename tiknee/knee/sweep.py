"""The Mootanah 2014 varus/valgus sweep: states, the run loop, checkpoints and resume.

States (paper, "Loading conditions"): the 374 N axial load first (state 0, 0 N m), then varus
moments 1..15 N m in 1 N m steps, each from the previous equilibrium, then valgus moments
-1..-15 N m, the first of them from the 0 N m equilibrium (state 0). Each converged state is
written to the run file at once, with the solver snapshot it ends in; ``resume`` restores the
snapshot of the state a missing one starts from and continues, giving the same numbers as an
uninterrupted run. Only the states a resume may start from keep their snapshot (the last one,
and state 0 until the valgus branch has started from it), so a finished sweep keeps none. A
state that fails (divergence, no convergence) ends the run: the states before it stay, and the
file records the failure (:meth:`~tiknee.io.RunWriter.record_failure`).
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from ..conventions import ANTERIOR_AXIS, MEDIAL_AXIS, PROXIMAL_AXIS
from ..geometry.knee_mesh import build_knee_mesh
from ..io import RunWriter
from ..solver import AdaptiveDamping, KineticDamping, LoadStep, Solver, SolverError
from .model import LIGAMENTS, KneeModel
from .scenario import SweepScenario


DAMPING_SCHEMES = {"kinetic": KineticDamping, "adaptive": AdaptiveDamping}
"""The damping scheme classes of the names a knee scenario may give (:data:`~tiknee.knee.scenario.DAMPING_NAMES`)."""


def flatten_snapshot(snap: dict) -> dict:
    """A :meth:`Solver.snapshot` as the flat ``restart`` arrays of a run-file state."""
    return {k.replace("/", "."): v for k, v in snap.items()}


def unflatten_snapshot(snap: dict) -> dict:
    """The inverse of :func:`flatten_snapshot`: a run-file state's ``restart`` arrays for :meth:`Solver.restore`."""
    return {k.replace(".", "/"): v for k, v in snap.items()}


def build(scenario: SweepScenario) -> KneeModel:
    """Mesh and model of a scenario (Taichi must be initialised)."""
    km = build_knee_mesh(scenario.geometry, scenario.mesh_settings())
    return KneeModel(km, scenario.model)


def open_run_file(path: Path, knee: KneeModel, name: str, settings: dict, metadata: dict,
                  planned_states: int | None = None) -> RunWriter:
    """A new run file for a knee scenario: mesh, reported contact passes, axes, landmarks, ligaments."""
    mesh = knee.km.mesh
    surfaces = {k: s.facets for k, s in mesh.surfaces.items()}
    passes = {}
    for pass_name, info in knee.passes_info().items():
        slave, master = "+".join(info["slave_surfaces"]), "+".join(info["master_surfaces"])
        for joined in (slave, master):
            if joined not in surfaces:
                surfaces[joined] = np.concatenate([mesh.surfaces[n].facets for n in joined.split("+")])
        passes[pass_name] = {"slave_nodes": info["slave_nodes"], "slave_area": info["slave_area"],
                             "slave_surface": slave, "master_surface": master, "tibial": info["tibial"]}
    ts = knee.model.time_step
    model_attrs = {"knee_centre": knee.knee_centre, "medial_axis": MEDIAL_AXIS, "anterior_axis": ANTERIOR_AXIS,
                   "proximal_axis": PROXIMAL_AXIS, "dt_stable": ts.dt_stable, "dt": ts.dt,
                   "dt_controlling": ts.controlling, "n_soft_hexahedra": int(sum(
                       b.n_elements for b in mesh.blocks.values() if b.cell_type == "hexahedron"))}
    return RunWriter.create(path, mesh_nodes=mesh.nodes,
                            parts={p: (b.cell_type, b.conn) for p, b in mesh.blocks.items()},
                            model_attrs=model_attrs, scenario_name=name, scenario=settings,
                            node_sets=dict(mesh.node_sets), surfaces=surfaces, landmarks=knee.km.landmarks,
                            contact_passes=passes, ligament_names=list(LIGAMENTS), metadata=metadata,
                            overwrite=True, planned_states=planned_states)


def state_record(knee: KneeModel, res, out: dict) -> tuple[dict, dict]:
    """The attrs and datasets every knee scenario writes for a converged state (the caller adds
    ``moment_Nm``, ``axial_N`` and its own): solver statistics, displacements, contact, ligament
    and attachment forces, kinematics, the tibia's motion."""
    attrs = {"name": res.name, "n_steps": res.n_steps, "time": res.time, "residual": res.residual,
             "disp_change": res.disp_change, "kinetic_energy": res.kinetic_energy,
             "internal_energy": res.internal_energy, "ke_ie_ratio": res.ke_ie_ratio, "wall_s": res.wall_s, "dt": res.dt,
             "damping_c": res.damping_c, "converged": bool(res.converged)}
    datasets = {"u": res.u, "contact": out["contact"], "ligament_force": out["ligament_force"],
                "kinematics": out["kinematics"], "attachment_force": out["attachment_force"],
                "tibial_contact_force": out["tibial_contact_force"],
                "tibia_rotation": res.body["rotation"][knee.tibia], "tibia_u": res.body["u"][knee.tibia],
                "femur_load": out["femur_load"]}
    return attrs, datasets


def run_sweep(scenario: SweepScenario, path: str | Path, *, resume: bool = False, progress: bool = True,
              stop_after: int | None = None, metadata: dict | None = None, knee: KneeModel | None = None,
              timer=None) -> Path:
    """Run (or resume) the sweep into the run file ``path``; returns the path.

    ``stop_after`` ends the run after that many states have been written in this call (to test
    interruption); ``knee`` reuses an already built model of the same scenario; ``timer`` (a
    ``tiknee.solver.profile.PhaseTimer``) times the build, the solver's phases, the outputs and
    the writes (``scenarios/profile_knee.py``).
    """
    timed = (lambda name, fn: fn) if timer is None else timer.wrap
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    t_build = time.perf_counter()
    knee = knee or timed("build: knee mesh and model", build)(scenario)
    build_s = time.perf_counter() - t_build
    meta = {"build_s": build_s, **(metadata or {})}
    if resume and path.exists():
        writer = RunWriter.resume(path, scenario.as_dict(), metadata)
    else:
        writer = open_run_file(path, knee, scenario.name, scenario.as_dict(), meta,
                               planned_states=len(scenario.moments_nm))
    solver = Solver(knee.model, damping=DAMPING_SCHEMES[scenario.damping](), timer=timer)
    parents = scenario.parents()
    start = writer.n_complete
    if start >= len(scenario.moments_nm):
        writer.close()
        return path
    if start > 0:
        solver.restore(unflatten_snapshot(writer.restart(parents[start])))
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=len(scenario.moments_nm), initial=start, unit="state", desc=scenario.name)
    written = 0
    branch = {}  # index -> snapshot of states that later states start from, kept in memory
    try:
        for i in range(start, len(scenario.moments_nm)):
            m = scenario.moments_nm[i]
            parent = parents[i]
            if i > start and parent != i - 1:
                snap = branch.get(parent)
                solver.restore(snap if snap is not None else unflatten_snapshot(writer.restart(parent)))
            moduli = knee.set_ligament_moduli(m)
            step = LoadStep(f"{m:+g} Nm", knee.control(scenario.axial_n, m), ramp_steps=scenario.ramp_steps,
                            max_steps=scenario.max_steps, tol_force=scenario.tol_force, tol_disp=scenario.tol_disp,
                            check_every=scenario.check_every, accept_force=scenario.accept_force,
                            stall_steps=scenario.stall_steps)
            if bar is not None:
                bar.set_postfix_str(f"{m:+g} Nm")
                monitor = lambda it, res: bar.set_postfix_str(f"{m:+g} Nm  step {it}  residual {res:.2e}")  # noqa: E731
            else:
                monitor = None
            try:
                res = solver.solve_step(step, monitor=monitor)
            except SolverError as exc:  # the states before it stay; the file says which state failed and why
                writer.record_failure(i, step.name, type(exc).__name__, str(exc))
                raise
            out = timed("step end: knee outputs (kinematics, loads)", knee.outputs)(solver, res)
            snap = solver.snapshot()
            if i in parents[i + 1:]:
                branch[i] = snap
            attrs, datasets = state_record(knee, res, out)
            attrs.update({"moment_Nm": m, "axial_N": scenario.axial_n, "parent": parent,
                          "tol_force": scenario.tol_force})
            datasets["ligament_modulus"] = np.array([moduli[n] for n in LIGAMENTS])
            # restart arrays only where a resume may start: the states that later states start from
            resumable = {p for p in parents[i + 1:] if 0 <= p <= i}
            timed("step end: run-file write", writer.write_state)(
                i, attrs, datasets, restart=flatten_snapshot(snap) if i in resumable else None,
                keep_restarts=resumable)
            written += 1
            if bar is not None:
                bar.update(1)
            if stop_after is not None and written >= stop_after:
                break
    finally:
        if bar is not None:
            bar.close()
        writer.close()
    return path
