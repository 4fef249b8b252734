"""One resumable state loop for every scenario: states, each from a parent state, written as they converge.

A run is a list of :class:`StateSpec`: a name, the state it starts from (its parent: -1 for the
model's reference state, else an earlier index) and a function that returns its
:class:`~tiknee.solver.LoadStep` (its Control carries any moduli of the state, e.g. the knee's
moment-dependent ligament moduli; the model is constant). :func:`run_states` solves the states a
run file lacks, in order. Before each state it restores the solver to its parent's end (kept in
memory, or read from the file on a resume). It writes each converged state with
:meth:`RunWriter.write_state <tiknee.io.RunWriter.write_state>` and keeps a state's restart
arrays only while a later state still starts from it. A resumed run therefore equals the
uninterrupted one bit for bit (the snapshot holds everything a later step depends on, and the
kernels' sums run in a fixed order). A state that fails is recorded in the file
(:meth:`~tiknee.io.RunWriter.record_failure`) and its error raised; the states before it stay.

:func:`open_run` writes a run file for any model, e.g. a user's own mesh: the mesh, the contact
passes and the scenario, with no knee data.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from .io import RunWriter
from .solver import LoadStep, Solver, StepResult


@dataclass(frozen=True)
class StateSpec:
    """One state of a run.

    Attributes
    ----------
    name : the state's name (its load step's)
    parent : index of the state it starts from; -1: the model's reference state (a fresh solver)
    load_step : returns the state's load step (its Control: loads, motions and any materials
        of the state); called just before the state is solved
    attrs : extra attrs stored with the state (numbers, strings)
    """

    name: str
    parent: int
    load_step: Callable[[], LoadStep]
    attrs: Mapping[str, Any] = field(default_factory=dict)


def flatten_snapshot(snap: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
    """A :meth:`Solver.snapshot` as the flat ``restart`` arrays of a run-file state."""
    return {k.replace("/", "."): v for k, v in snap.items()}


def unflatten_snapshot(snap: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
    """The inverse of :func:`flatten_snapshot`: a run-file state's ``restart`` arrays for :meth:`Solver.restore`."""
    return {k.replace(".", "/"): v for k, v in snap.items()}


def check_parents(specs: Sequence[StateSpec]) -> None:
    """Each state starts from the reference (-1) or from an earlier state."""
    for i, s in enumerate(specs):
        if not -1 <= s.parent < i:
            raise ValueError(f"state {i} ({s.name}): parent {s.parent}, expected -1 or an earlier state (0..{i - 1})")


def run_states(solver: Solver, writer: RunWriter, specs: Sequence[StateSpec],
               record: Callable[[int, StepResult, Solver], tuple[dict, dict]], *, progress=None,
               stop_after: int | None = None, timed: Callable | None = None) -> int:
    """Solve the states ``writer``'s file lacks; returns how many this call wrote.

    Parameters
    ----------
    solver
        The solver of the run's model; fresh or as the caller left it (it is restored from the
        parent's snapshot wherever the previous state is not the parent).
    writer
        The open run file; its complete states are skipped.
    specs
        The run's states (:class:`StateSpec`), in order.
    record
        ``record(index, result, solver)`` -> (attrs, datasets) of a converged state for
        :meth:`RunWriter.write_state`; the runner adds ``parent`` and the spec's attrs.
    progress
        An object with ``update(1)`` and ``set_postfix_str(text)`` (a tqdm bar), or None.
    stop_after
        End after writing that many states (to test interruption).
    timed
        ``timed(label, fn)`` returns ``fn`` wrapped in a timer (``PhaseTimer.wrap``), or None.

    Raises
    ------
    SolverError
        A state diverged or did not converge; it is recorded in the file first (as is any other
        error raised while a state is prepared, solved or recorded).
    """
    check_parents(specs)
    timed = timed or (lambda label, fn: fn)
    start = writer.n_complete
    kept: dict[int, dict] = {}  # snapshots of this call's states that later states start from
    written = 0
    for i in range(start, len(specs)):
        spec = specs[i]
        if i == start and spec.parent >= 0:
            solver.restore(unflatten_snapshot(writer.restart(spec.parent)))
        elif i > start and spec.parent != i - 1:
            if spec.parent < 0:
                raise ValueError(f"state {i} ({spec.name}) starts from the reference state, which a solver that "
                                 "has already run cannot return to")
            snap = kept.get(spec.parent)
            solver.restore(snap if snap is not None else unflatten_snapshot(writer.restart(spec.parent)))
        monitor = step_monitor(progress, spec.name)
        try:
            res = solver.solve_step(spec.load_step(), monitor=monitor)
            attrs, datasets = record(i, res, solver)
        except Exception as exc:  # a failed state, or a fault in preparing or recording it
            record_failure(writer, i, spec.name, type(exc).__name__, str(exc))
            raise
        snap = solver.snapshot()  # taken at every state: it also marks the contact grids for a rebuild, as a
        if i in resumable(specs, i):  # restore does, so that a resumed run continues as the uninterrupted one
            kept[i] = snap
        write_solved(writer, specs, i, attrs, datasets, flatten_snapshot(snap) if i in kept else None, timed)
        written += 1
        if progress is not None:
            progress.update(1)
        if stop_after is not None and written >= stop_after:
            break
    return written


def resumable(specs: Sequence[StateSpec], i: int) -> set[int]:
    """The states up to ``i`` that a later state starts from: those keep restart arrays in the
    run file once state ``i`` is written, for a resume to start from."""
    return {s.parent for s in specs[i + 1:] if 0 <= s.parent <= i}


def write_solved(writer: RunWriter, specs: Sequence[StateSpec], i: int, attrs: dict, datasets: dict,
                 restart: dict | None, timed: Callable) -> None:
    """Write solved state ``i`` as every run loop does: ``record``'s attrs with the spec's and
    its parent, ``restart`` (flat snapshot arrays, or None) kept only where a later state starts
    from it, and the restart arrays no later state needs dropped."""
    keep = resumable(specs, i)
    attrs = {**attrs, **dict(specs[i].attrs), "parent": specs[i].parent}
    timed("step end: run-file write", writer.write_state)(
        i, attrs, datasets, restart=restart if i in keep else None, keep_restarts=keep)


def record_failure(writer: RunWriter, i: int, name: str, error: str, message: str) -> None:
    """Record state ``i``'s failure in the run file; where that fails too (a full disk), the
    states before it are in the file all the same, and the caller raises the state's error."""
    try:
        writer.record_failure(i, name, error, message)
    except Exception:
        pass


def step_monitor(progress, name: str):
    """Show state ``name`` on ``progress`` (a tqdm bar, or None); returns the solver's monitor,
    which adds the step and the residual, or None."""
    if progress is None:
        return None
    progress.set_postfix_str(name)
    return lambda it, res: progress.set_postfix_str(f"{name}  step {it}  residual {res:.2e}")


def open_run(path: str | Path, model, *, scenario_name: str, scenario: Mapping[str, Any], planned_states: int,
             metadata: Mapping[str, Any] | None = None, model_attrs: Mapping[str, Any] | None = None,
             landmarks: Mapping[str, np.ndarray] | None = None, ligament_names: Sequence[str] = (),
             overwrite: bool = True, passes: Mapping[str, Mapping[str, Any]] | None = None,
             required_model_attrs: Sequence[str] = (), required_state_attrs: Sequence[str] = ()) -> RunWriter:
    """A new run file for any solver model: its mesh, parts, node sets, surfaces and contact
    passes, the scenario and ``model_attrs`` (with the time step's).

    ``passes``: the contact passes to report, name -> slave_nodes, slave_area, slave_surface and
    master_surface (surface names, joined ones as "a+b"), and any attributes of the caller's
    (the knee's ``tibial``); default: every solver pass as it is. ``required_*``: the attributes
    an extension of the schema requires (:mod:`tiknee.knee.runfile`)."""
    mesh = model.mesh
    surfaces = {k: s.facets for k, s in mesh.surfaces.items()}
    if passes is None:
        passes = {p.name: {"slave_nodes": p.slave_nodes, "slave_area": p.slave_area,
                           "slave_surface": _joined_name(p.spec.slave), "master_surface": _joined_name(p.spec.master)}
                  for p in model.contacts}
    for info in passes.values():
        for joined in (info["slave_surface"], info["master_surface"]):
            if joined not in surfaces:  # a pass over several surfaces: their facets as one
                surfaces[joined] = np.concatenate([mesh.surfaces[n].facets for n in joined.split("+")])
    ts = model.time_step
    attrs = {"dt_stable": ts.dt_stable, "dt": ts.dt, "dt_controlling": ts.controlling, **dict(model_attrs or {})}
    parts = {p: (b.cell_type, b.conn) for p, b in mesh.blocks.items()}
    return RunWriter.create(path, mesh_nodes=mesh.nodes, parts=parts, model_attrs=attrs,
                            scenario_name=scenario_name, scenario=scenario,
                            node_sets=dict(mesh.node_sets), surfaces=surfaces, landmarks=landmarks,
                            contact_passes={k: dict(v) for k, v in passes.items()},
                            ligament_names=list(ligament_names), metadata=metadata, overwrite=overwrite,
                            planned_states=planned_states, required_model_attrs=required_model_attrs,
                            required_state_attrs=required_state_attrs)


def _joined_name(names) -> str:
    return names if isinstance(names, str) else "+".join(names)


def state_datasets(res: StepResult) -> tuple[dict, dict]:
    """The attrs and datasets every state carries: solver statistics, displacements, the contact
    outputs of every pass (normal force, pressure, gap per slave node), the element stresses and
    energy densities of every deformable part."""
    attrs = {"name": res.name, "n_steps": res.n_steps, "time": res.time, "residual": res.residual,
             "disp_change": res.disp_change, "kinetic_energy": res.kinetic_energy,
             "internal_energy": res.internal_energy, "ke_ie_ratio": res.ke_ie_ratio, "wall_s": res.wall_s,
             "dt": res.dt, "damping_c": res.damping_c, "converged": bool(res.converged),
             "creep_jumps": res.creep_jumps, "creep_undone": res.creep_undone}
    contact = {name: {"fn": c["normal_force"], "pressure": c["pressure"], "gap": c["gap"]}
               for name, c in res.contact.items()}
    return attrs, {"u": res.u, "contact": contact, "elements": res.elements}
