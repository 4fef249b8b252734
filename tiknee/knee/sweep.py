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
from ..branches import run_states_side_by_side
from ..io import RunWriter
from ..runner import StateSpec, open_run, run_states, state_datasets
from ..solver import AdaptiveDamping, KineticDamping, LoadStep, Solver
from .model import LIGAMENTS, KneeModel
from .runfile import KNEE_MODEL_ATTRS, KNEE_STATE_ATTRS
from .scenario import SweepScenario


DAMPING_SCHEMES = {"kinetic": KineticDamping, "adaptive": AdaptiveDamping}
"""The damping scheme classes of the names a knee scenario may give (:data:`~tiknee.knee.scenario.DAMPING_NAMES`)."""


def build(scenario: SweepScenario) -> KneeModel:
    """Mesh and model of a scenario (Taichi must be initialised)."""
    km = build_knee_mesh(scenario.geometry, scenario.mesh_settings())
    return KneeModel(km, scenario.model)


def open_run_file(path: Path, knee: KneeModel, name: str, settings: dict, metadata: dict,
                  planned_states: int | None = None) -> RunWriter:
    """A new run file for a knee scenario: the generic layout (:func:`tiknee.runner.open_run`)
    with the knee's extension (:mod:`tiknee.knee.runfile`): the reported contact passes with
    their tibial flags, the axes and centre, the landmarks, the ligaments."""
    mesh = knee.km.mesh
    passes = {pass_name: {"slave_nodes": info["slave_nodes"], "slave_area": info["slave_area"],
                          "slave_surface": "+".join(info["slave_surfaces"]),
                          "master_surface": "+".join(info["master_surfaces"]), "tibial": info["tibial"]}
              for pass_name, info in knee.passes_info().items()}
    model_attrs = {"knee_centre": knee.knee_centre, "medial_axis": MEDIAL_AXIS, "anterior_axis": ANTERIOR_AXIS,
                   "proximal_axis": PROXIMAL_AXIS, "n_soft_hexahedra": int(sum(
                       b.n_elements for b in mesh.blocks.values() if b.cell_type == "hexahedron"))}
    return open_run(path, knee.model, scenario_name=name, scenario=settings, planned_states=planned_states,
                    metadata=metadata, model_attrs=model_attrs, landmarks=knee.km.landmarks,
                    ligament_names=list(LIGAMENTS), passes=passes, required_model_attrs=KNEE_MODEL_ATTRS,
                    required_state_attrs=KNEE_STATE_ATTRS)


def state_record(knee: KneeModel, res, out: dict) -> tuple[dict, dict]:
    """The attrs and datasets every knee scenario writes for a converged state (the caller adds
    ``moment_Nm``, ``axial_N`` and its own): the solver statistics every run carries
    (:func:`tiknee.runner.state_datasets`), displacements, contact, ligament and attachment
    forces, kinematics, the tibia's motion, the element stresses."""
    attrs, _ = state_datasets(res)
    datasets = {"u": res.u, "contact": out["contact"], "ligament_force": out["ligament_force"],
                "kinematics": out["kinematics"], "attachment_force": out["attachment_force"],
                "tibial_contact_force": out["tibial_contact_force"],
                "tibia_rotation": res.body["rotation"][knee.tibia], "tibia_u": res.body["u"][knee.tibia],
                "femur_load": out["femur_load"], "elements": res.elements}
    return attrs, datasets


def sweep_states(knee: KneeModel, scenario: SweepScenario) -> list[StateSpec]:
    """The sweep's states for :func:`tiknee.runner.run_states`: the moments in order, each from
    its parent (:meth:`SweepScenario.parents`), the ligament moduli of its moment in its Control."""
    def load_step(m: float):
        def make() -> LoadStep:
            return LoadStep(f"{m:+g} Nm", knee.control(scenario.axial_n, m, scenario.load_offset_ml),
                            ramp_steps=scenario.ramp_steps, max_steps=scenario.max_steps,
                            tol_force=scenario.tol_force, tol_disp=scenario.tol_disp,
                            check_every=scenario.check_every, accept_force=scenario.accept_force,
                            stall_steps=scenario.stall_steps, screen_every=scenario.screen_every,
                            creep_jumps=scenario.creep_jumps)
        return make

    return [StateSpec(f"{m:+g} Nm", p, load_step(m), {"moment_Nm": m, "axial_N": scenario.axial_n,
                                                      "tol_force": scenario.tol_force})
            for m, p in zip(scenario.moments_nm, scenario.parents())]


def recorder(knee: KneeModel, timed=None):
    """The sweep's ``record(index, result, solver)`` for :func:`tiknee.runner.run_states`: the
    knee's outputs (:func:`state_record`) and the ligament moduli the state was solved with."""
    timed = timed or (lambda name, fn: fn)

    def record(i: int, res, solver) -> tuple[dict, dict]:
        out = timed("step end: knee outputs (kinematics, loads)", knee.outputs)(solver, res)
        attrs, datasets = state_record(knee, res, out)
        moduli = solver.control.materials  # the step's, in force while it was solved
        datasets["ligament_modulus"] = np.array([moduli[n].E for n in LIGAMENTS])
        return attrs, datasets

    return record


def branch_setup(scenario: SweepScenario) -> tuple:
    """A worker process's solver, states and ``record`` for the sweep's branches
    (:func:`tiknee.branches.run_states_side_by_side`): the model built anew, as :func:`run_sweep` builds it."""
    knee = build(scenario)
    solver = Solver(knee.model, damping=DAMPING_SCHEMES[scenario.damping]())
    return solver, sweep_states(knee, scenario), recorder(knee)


def run_sweep(scenario: SweepScenario, path: str | Path, *, resume: bool = False, progress: bool = True,
              stop_after: int | None = None, metadata: dict | None = None, knee: KneeModel | None = None,
              timer=None, jobs: int = 1) -> Path:
    """Run (or resume) the sweep into the run file ``path``; returns the path.

    ``stop_after`` ends the run after that many states have been written in this call (to test
    interruption); ``knee`` reuses an already built model of the same scenario; ``timer`` (a
    ``tiknee.solver.profile.PhaseTimer``) times the build, the solver's phases, the outputs and
    the writes (``scenarios/profile_knee.py``). ``jobs``: processes solving the branches side
    by side (varus and valgus from 0 N m; :mod:`tiknee.branches`), the same answers bit for bit;
    each worker starts Taichi as this process did and builds its own model. A state that fails
    raises its :class:`~tiknee.solver.SolverError` after the file records it.
    """
    timed = (lambda name, fn: fn) if timer is None else timer.wrap
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    t_build = time.perf_counter()
    knee = knee or timed("build: knee mesh and model", build)(scenario)
    build_s = time.perf_counter() - t_build
    meta = {"build_s": build_s, **(metadata or {})}
    if resume and path.exists():
        writer = RunWriter.resume(path, scenario.as_dict(), metadata, required_state_attrs=KNEE_STATE_ATTRS)
    else:
        writer = open_run_file(path, knee, scenario.name, scenario.as_dict(), meta,
                               planned_states=len(scenario.moments_nm))
    solver = Solver(knee.model, damping=DAMPING_SCHEMES[scenario.damping](), timer=timer)
    specs = sweep_states(knee, scenario)
    bar = None
    if progress and writer.n_complete < len(specs):
        from tqdm import tqdm
        bar = tqdm(total=len(specs), initial=writer.n_complete, unit="state", desc=scenario.name)

    record = recorder(knee, timed)
    try:
        if jobs > 1:
            run_states_side_by_side(solver, writer, specs, record, jobs=jobs, setup=branch_setup,
                                    setup_args=(scenario,), progress=bar, stop_after=stop_after, timed=timed)
        else:
            run_states(solver, writer, specs, record, progress=bar, stop_after=stop_after, timed=timed)
    finally:
        if bar is not None:
            bar.close()
        writer.close()
    return path


def sweep_targets(sweeps) -> list:
    """The run files of (path, :class:`SweepScenario`) pairs (:class:`tiknee.registry.RunTarget`)."""
    from ..registry import RunTarget

    return [RunTarget(Path(path), sc.as_dict(), len(sc.moments_nm), tuple(sc.parents())) for path, sc in sweeps]


def run_sweeps(sweeps, *, resume: bool = False, progress: bool = True, metadata: dict | None = None,
               one_model: bool = False, jobs: int = 1) -> None:
    """Run (or resume) each (path, :class:`SweepScenario`) pair in turn; a resume skips the finished
    ones without building their model. ``one_model``: the scenarios differ only in solver
    settings, and the model built for the first one left to run serves them all. ``jobs``: as
    for :func:`run_sweep`."""
    from ..registry import finished

    todo = [(Path(p), sc) for p, sc in sweeps if not (resume and finished(Path(p), len(sc.moments_nm)))]
    knee = build(todo[0][1]) if one_model and todo else None
    for path, sc in todo:
        run_sweep(sc, path, resume=resume and path.exists(), progress=progress, metadata=metadata, knee=knee,
                  jobs=jobs)


def _sweeps(scenario: SweepScenario, out: Path) -> list:
    return [(Path(out) / "run.h5", scenario)]


def run_files(scenario: SweepScenario, out: Path) -> list:
    """The sweep's one run file, OUT/run.h5 (:class:`tiknee.registry.RunTarget`)."""
    return sweep_targets(_sweeps(scenario, out))


def run_scenario(scenario: SweepScenario, out: Path, *, resume: bool = False, progress: bool = True,
                 metadata: dict | None = None, jobs: int = 1) -> None:
    """``tiknee run mootanah2014``: :func:`run_sweep` into OUT/run.h5, ``jobs`` processes side by side."""
    run_sweeps(_sweeps(scenario, out), resume=resume, progress=progress, metadata=metadata, jobs=jobs)


def summarise(scenario: SweepScenario, out: Path) -> list[Path]:
    """The sweep has no summary beyond its run file's report (``tiknee report``)."""
    return []
