"""The knee sweep as an FEBio 4 input file: the same mesh, tissues, bodies, contacts and springs as
:class:`~tiknee.knee.model.KneeModel` builds (:func:`~tiknee.knee.model.model_inputs`), and the
sweep's loads as one static step (:func:`sweep_program`).

The time axis: t = 1 is the first state; each later state is one time unit after the one before,
and where a state starts from a parent other than the state before it (the first valgus state
starts from 0 N m), the program first returns to the parent's loads, one time unit, so that
FEBio's path through the loads is tiknee's. On the tibia's rigid body, at the knee centre, act
the axial force and the frontal moment of each state (with a load-line offset, its r x F); each
ligament's E follows its Table 4 modulus at the state's moment. No Taichi is needed.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..conventions import MEDIAL_AXIS, NM_TO_NMM, PROXIMAL_AXIS, varus_moment_vector
from ..geometry.knee_mesh import build_knee_mesh
from ..io.febio_export import LoadProgram, write_febio
from .model import model_inputs
from .scenario import LIGAMENTS, SweepScenario


def sweep_program(scenario: SweepScenario) -> tuple[LoadProgram, list[float]]:
    """The sweep's load program and the FEBio time of each state (in the scenario's order)."""
    moments, parents = list(scenario.moments_nm), scenario.parents()
    path: list[tuple[float, str]] = []  # (moment, label) at t = 1, 2, ...
    state_time: list[float] = []
    for i, (m, p) in enumerate(zip(moments, parents)):
        if p >= 0 and i > 0 and p != i - 1:
            path.append((moments[p], f"back to {moments[p]:+g} Nm"))
        path.append((m, f"{m:+g} Nm"))
        state_time.append(float(len(path)))
    force = scenario.axial_n * PROXIMAL_AXIS
    arm = np.cross(scenario.load_offset_ml * MEDIAL_AXIS, force)
    forces = np.tile(force, (len(path), 1))
    moment = np.array([varus_moment_vector(m * NM_TO_NMM) + arm for m, _ in path])
    tissue, st = scenario.model.materials, scenario.model
    materials = {name: [tissue.ligament(name, m, st.tuned_ligaments) for m, _ in path] for name in LIGAMENTS}
    program = LoadProgram(times=np.arange(1, len(path) + 1, dtype=float), body_force={"tibia": forces},
                          body_moment={"tibia": moment}, materials=materials, labels=[lab for _, lab in path])
    return program, state_time


def export_knee_febio(scenario: SweepScenario, path: str | Path, isotropic: str = "abaqus") -> dict:
    """Write the scenario's knee and sweep as ``path`` (.feb); returns :func:`write_febio`'s dict
    with ``state_times`` (the FEBio time of each state) and the mesh."""
    km = build_knee_mesh(scenario.geometry, scenario.mesh_settings())
    inputs = model_inputs(km, scenario.model)
    program, state_time = sweep_program(scenario)
    done = write_febio(path, km.mesh, inputs["materials"], program, fibres=inputs["fibres"],
                       bodies=inputs["bodies"], springs=inputs["springs"], contacts=inputs["contacts"],
                       ties=inputs["ties"], isotropic=isotropic,
                       comment=f"tiknee knee {scenario.name}: states at t = "
                               + ", ".join(f"{t:g} ({m:+g} Nm)" for t, m in zip(state_time, scenario.moments_nm)))
    return {**done, "state_times": state_time, "mesh": km.mesh}
