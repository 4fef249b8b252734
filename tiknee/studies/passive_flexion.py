"""Passive flexion of the parametric knee, full extension to 65 degrees, under a small axial load.

Physics: the main job's knee (``tiknee run mootanah2014``) built at full extension, with the
femoral cartilage extended posteriorly so that it covers the contact as it rolls back. The femur
is fixed; the tibia's flexion (its rotation about the femoral medio-lateral axis, through the
knee centre) is prescribed from 0 to 65 degrees in 5 degree steps, each from the previous
equilibrium, while its other five degrees of freedom are free under a small compressive axial
load (default 20 N; the robot's "minimum load path" of the paper's first tuning stage, Mootanah
et al. 2014, "Ligament tuning"). Ligament moduli are the 0 N m values of Table 4 (the paper's
per-angle tuned moduli, its Figure 9, are given only as a plot). Reported per angle: the six
Grood-Suntay kinematics, the compartment forces and the ligament forces.

Output (``tiknee run passive_flexion --out OUT``): OUT/run.h5 (the run file of
:mod:`tiknee.io.runfile`, one state per solved angle, each written when it converges, with the
snapshot ``--resume`` continues from), and from it OUT/passive_flexion.json,
OUT/passive_flexion.md and OUT/passive_flexion.png.
"""

from __future__ import annotations

import dataclasses
import json
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from tiknee.geometry.knee import KneeGeometry
from tiknee.knee.materials import KneeMaterials

ANGLES = tuple(float(a) for a in range(0, 70, 5))


@dataclass(frozen=True)
class PassiveFlexionScenario:
    """Passive flexion settings (stored in the run file; ``--resume`` requires them unchanged).

    angles_deg : prescribed flexion of the states, each from the previous equilibrium
    axial_n : compressive load along the tibia's long axis, N (small: the robot's minimum load)
    element_size : cartilage and meniscus element size, mm
    tol_force, tol_disp, ramp_steps, max_steps : :class:`~tiknee.solver.LoadStep` settings per state
    geometry : the knee's dimensions; None: the default knee at full extension, its femoral
        cartilage extended 10 deg past the largest angle (:func:`default_geometry`)
    materials : every tissue's parameters (the ligaments at their 0 N m moduli throughout)
    damping : "kinetic" (:class:`~tiknee.solver.KineticDamping`, the default here) or "adaptive".
        Measured on the 2 mm knee from the same converged states: 10 deg converges in 4100
        increments with kinetic damping and 7500 with adaptive, 50 deg in 6650 and 36 150, and 55
        deg reaches a residual of 0.015 in 8000 kinetic increments but only 0.037 in 16 000
        adaptive ones. The adaptive estimate of c follows the contact and ligament modes (about
        3e4 1/s) and so overdamps the slow sliding of the menisci and the ligaments' own modes
        (the residual then decays at about 35 1/s); fixed damping below it (4e3, 1.2e4 1/s) rings
        and does not converge
    """

    name: str = "passive_flexion"
    angles_deg: tuple[float, ...] = ANGLES
    axial_n: float = 20.0
    element_size: float = 2.0
    tol_force: float = 5e-3
    tol_disp: float = 1e-2
    ramp_steps: int = 600
    max_steps: int = 100_000
    damping: str = "kinetic"
    geometry: KneeGeometry | None = None
    materials: KneeMaterials = field(default_factory=KneeMaterials)

    def __post_init__(self) -> None:
        import math

        from tiknee.geometry.mesh_settings import KneeMeshSettings
        from tiknee.knee.scenario import _is_int, _positive, check_damping

        owner = "PassiveFlexionScenario"
        check_damping(owner, self.damping)
        a = list(self.angles_deg)
        if not a or not all(isinstance(x, (int, float)) and math.isfinite(x) for x in a) \
                or any(x >= y for x, y in zip(a, a[1:])):
            raise ValueError(f"{owner}.angles_deg = {','.join(map(str, a)) or '(none)'}: expected finite, "
                             "increasing flexion angles in degrees")
        _positive(owner, "axial_n", self.axial_n, "a compressive load > 0 N")
        _positive(owner, "tol_force", self.tol_force, "a relative force tolerance > 0")
        _positive(owner, "tol_disp", self.tol_disp, "a relative displacement tolerance > 0")
        for name in ("ramp_steps", "max_steps"):
            v = getattr(self, name)
            if not _is_int(v) or v < 1:
                raise ValueError(f"{owner}.{name} = {v!r}: expected an integer >= 1")
        try:
            KneeMeshSettings(element_size=self.element_size)
        except ValueError as exc:
            raise ValueError(str(exc).replace("KneeMeshSettings.", f"{owner}.")) from None
        if self.geometry is None:  # stored as built, so that the run file holds every dimension
            object.__setattr__(self, "geometry", default_geometry(self.angles_deg))

    def as_dict(self) -> dict:
        return dataclasses.asdict(self)


def default_geometry(angles=ANGLES) -> KneeGeometry:
    """The default knee at full extension, its femoral cartilage extended past the largest angle."""
    return KneeGeometry(flexion_deg=0.0, femoral_cartilage_extra_posterior_deg=max(angles) + 10.0)


def build(element_size: float = 2.0, angles=ANGLES, axial_n: float = 20.0, geometry: KneeGeometry | None = None,
          materials: KneeMaterials | None = None):
    """Model and states (Taichi must be initialised): (knee, list of (angle_deg, Control))."""
    from tiknee.geometry.knee_mesh import KneeMeshSettings, build_knee_mesh
    from tiknee.knee.model import KneeModel, KneeModelSettings

    geom = geometry or default_geometry(angles)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        km = build_knee_mesh(geom, KneeMeshSettings(element_size=element_size))
    knee = KneeModel(km, KneeModelSettings(tuned_ligaments=False, materials=materials or KneeMaterials()))
    states = []
    for a in angles:
        # knee flexion turns the distal tibia posteriorly: a negative rotation about +x (medial)
        # and the axial load follows the flexed tibia's long axis, R_x(-a) (0, 0, 1)
        t = np.radians(a)
        ctrl = knee.model.control().set_body_load("tibia", force=axial_n * np.array([0.0, np.sin(t), np.cos(t)]))
        ctrl = ctrl.prescribe_body("tibia", 3, -t)
        ctrl.materials.update(knee.ligament_materials(0.0))
        states.append((a, ctrl))
    return knee, states


def run(knee, states, sc: PassiveFlexionScenario, writer, solver, stop_after: int | None = None) -> str | None:
    """Solve the states the run file lacks (:func:`tiknee.runner.run_states`, each angle from the
    one before it), writing each as it converges; the failure message, or None.

    ``stop_after`` ends the call after that many states (to test interruption and resume).
    """
    from tiknee.knee.sweep import state_record
    from tiknee.runner import StateSpec, run_states
    from tiknee.solver import LoadStep, NotConvergedError

    def load_step(a, ctrl):
        return lambda: LoadStep(f"flexion {a:g} deg", ctrl, ramp_steps=sc.ramp_steps, max_steps=sc.max_steps,
                                tol_force=sc.tol_force, tol_disp=sc.tol_disp)

    specs = [StateSpec(f"flexion {a:g} deg", i - 1, load_step(a, ctrl),
                       {"moment_Nm": 0.0, "axial_N": sc.axial_n, "prescribed_flexion_deg": a})
             for i, (a, ctrl) in enumerate(states)]

    def record(i, res, solver):
        out = knee.outputs(solver, res)
        kin = out["kinematics"]
        print(f"{states[i][0]:5.1f} deg: flexion {kin[0]:6.2f}, varus {kin[1]:+.2f}, internal {kin[2]:+.2f} deg; "
              f"medial {kin[3]:+.2f}, anterior {kin[4]:+.2f}, distraction {kin[5]:+.2f} mm; {res.n_steps} steps",
              flush=True)
        return state_record(knee, res, out)

    try:
        run_states(solver, writer, specs, record, stop_after=stop_after)
    except NotConvergedError as err:  # the angles already solved stay in the run file
        print(f"{err}", flush=True)
        return str(err)
    return None


def solve(sc: PassiveFlexionScenario, path: Path, resume: bool = False, metadata: dict | None = None,
          stop_after: int | None = None, built=None) -> tuple[str | None, int]:
    """Build and run (or resume) the scenario into the run file ``path`` (Taichi initialised).

    ``built``: the (knee, states) of :func:`build` for this scenario, reused (the model is
    constant; each call solves with a solver of its own). Returns the failure message (None if
    every angle converged) and the number of solved angles.
    """
    from tiknee.io import RunWriter
    from tiknee.knee.runfile import KNEE_STATE_ATTRS
    from tiknee.knee.sweep import DAMPING_SCHEMES, open_run_file
    from tiknee.solver import Solver

    path.parent.mkdir(parents=True, exist_ok=True)
    knee, states = built or build(sc.element_size, sc.angles_deg, sc.axial_n, sc.geometry, sc.materials)
    if resume and path.exists():
        writer = RunWriter.resume(path, sc.as_dict(), metadata, required_state_attrs=KNEE_STATE_ATTRS)
    else:
        writer = open_run_file(path, knee, sc.name, sc.as_dict(), metadata or {}, planned_states=len(states))
    solver = Solver(knee.model, damping=DAMPING_SCHEMES[sc.damping]())
    try:
        failed = run(knee, states, sc, writer, solver, stop_after)
        return failed, writer.n_complete
    finally:
        writer.close()


def run_files(sc: PassiveFlexionScenario, out: Path) -> list:
    """The run file this scenario writes under ``out`` (:class:`tiknee.registry.RunTarget`)."""
    from tiknee.registry import RunTarget

    return [RunTarget(out / "run.h5", sc.as_dict(), len(sc.angles_deg))]


def run_scenario(sc: PassiveFlexionScenario, out: Path, *, resume: bool = False, progress: bool = True,
                 metadata: dict | None = None) -> None:
    """``tiknee run passive_flexion``: solve (or resume) into OUT/run.h5; a failed angle raises
    :class:`~tiknee.solver.NotConvergedError` after the angles before it are written."""
    from tiknee.solver import NotConvergedError

    failed, _ = solve(sc, out / "run.h5", resume=resume, metadata=metadata)
    if failed is not None:
        raise NotConvergedError(failed)


def summarise(sc: PassiveFlexionScenario, out: Path) -> list[Path]:
    """OUT/passive_flexion.json, .md and .png from the run file (no Taichi); returns their paths."""
    from tiknee.io import RunFile

    path = out / "run.h5"
    from tiknee.post.studies import flexion_plot, flexion_rows

    rows = flexion_rows(path)
    with RunFile(path) as rf:
        failure = rf.failure
    stopped = None
    if failure:
        stopped = {"prescribed_flexion_deg": sc.angles_deg[int(failure["state"])], "failed": failure["message"]}
    (out / "passive_flexion.json").write_text(json.dumps(rows + ([stopped] if stopped else []), indent=2))
    flexion_plot(rows, out / "passive_flexion.png")
    solve_s = sum(r["wall_s"] for r in rows)
    lines = [f"# Passive flexion (0 to {max(sc.angles_deg):g} deg)", "",
             f"Element size {sc.element_size:g} mm, axial load {sc.axial_n:g} N, {sc.damping} damping, "
             f"{solve_s:.0f} s of solving; run file {path}.", "",
             "| prescribed | flexion | varus | internal rot. | medial mm | anterior mm | distraction mm | "
             "medial N | lateral N | MCL N | LCL N | ACL N | PCL N | steps |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lf = r["ligament_force_N"]
        lines.append(f"| {r['prescribed_flexion_deg']:g} | {r['flexion_deg']:.2f} | {r['varus_deg']:+.2f} | "
                     f"{r['internal_rotation_deg']:+.2f} | {r['medial_mm']:+.2f} | {r['anterior_mm']:+.2f} | "
                     f"{r['distraction_mm']:+.2f} | {r['medial_force_N']:.1f} | {r['lateral_force_N']:.1f} | "
                     f"{lf['mcl']:.1f} | {lf['lcl']:.1f} | {lf['acl']:.1f} | {lf['pcl']:.1f} | {r['steps']} |")
    if stopped:
        lines += ["", f"Stopped at {stopped['prescribed_flexion_deg']:g} deg: {stopped['failed']}"]
    (out / "passive_flexion.md").write_text("\n".join(lines) + "\n")
    return [out / "passive_flexion.md", out / "passive_flexion.json", out / "passive_flexion.png"]
