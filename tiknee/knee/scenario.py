"""The knee scenarios as data: frozen dataclasses of every setting, checked when made.

Nothing here builds a mesh or starts Taichi, so a scenario can be made and checked (``tiknee
run`` does so before anything is built or written) in a fraction of a second.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
from dataclasses import dataclass, field

from ..geometry.knee import KneeGeometry
from ..geometry.mesh_settings import KneeMeshSettings
from .materials import KneeMaterials

def _is_real(v) -> bool:
    return isinstance(v, numbers.Real) and not isinstance(v, bool)


def _is_int(v) -> bool:
    return isinstance(v, numbers.Integral) and not isinstance(v, bool)


def _listed(values) -> str:
    """Numbers as the command line takes them: ``0,5,-5``."""
    return ",".join(f"{v:g}" if _is_real(v) else repr(v) for v in values) or "(none)"


def _positive(owner: str, name: str, v, expected: str) -> None:
    if not (_is_real(v) and math.isfinite(v) and v > 0):
        raise ValueError(f"{owner}.{name} = {v!r}: expected {expected}")


LIGAMENTS = ("mcl", "lcl", "acl", "pcl")
"""The knee's ligaments; the geometry and the materials must give each of them."""


def check_ligaments(owner: str, geometry: KneeGeometry, model: "KneeModelSettings") -> None:
    """The geometry has a bundle and the materials a Table-4 row for every ligament of :data:`LIGAMENTS`."""
    names = [lig.name for lig in geometry.ligaments]
    if sorted(names) != sorted(LIGAMENTS):
        raise ValueError(f"{owner}.geometry.ligaments: names {names}; expected each of {list(LIGAMENTS)} once")
    lacking = sorted(set(LIGAMENTS) - set(model.materials.ligament_moduli))
    if lacking:
        raise ValueError(f"{owner}.model.materials.ligament_moduli lacks ligaments {lacking} (it has "
                         f"{sorted(model.materials.ligament_moduli)})")


DAMPING_NAMES = ("kinetic", "adaptive")
"""The damping schemes a knee scenario may name (its ``damping`` field; the classes are in
:data:`tiknee.knee.sweep.DAMPING_SCHEMES`)."""


@dataclass(frozen=True)
class KneeModelSettings:
    """Modelling choices.

    Attributes
    ----------
    materials : :class:`~tiknee.knee.materials.KneeMaterials`, every tissue's parameters (Tables 3, 4)
    tuned_ligaments : ligament moduli vary with the moment (Table 4); False keeps the 0 N m values
    rigid_bones : tibia and fibula rigid (True) or deformable T4 (Table 3 bone): the tibial
        cartilage and the fibula are then tied to the tibia (dual mortar), the ligament insertions,
        meniscal horns and anchor rings to the nearest bone surface (node ties), and the load
        acts through a coupling on the distal tibia. The femur is rigid and fixed in both.
        The anchor rings are then placeholder spring ends of negligible stiffness (see
        ``KneeModel``). The deformable bone keeps its physical density (1.9e-9 tonne/mm^3), so the
        heavy tibia's rigid-body motion against the soft restraints is the slowest mode: with
        kinetic damping the 1 mm knee's states before lift-off converge to the sweep's tolerance
        in 1600-7600 increments (rigid: 300-1350), those past it, where only the collateral
        ligament holds the turning tibia, in over 20 000, each increment about twice the cost
        (``tiknee run bone_model`` measures what rigid bones change). A lighter bone would need
        the mass-scaling target taken from the soft tissues' stable step rather than the model's
        (``dt_target_factor`` multiplies the latter, which a light bone lowers).
    tibia_density : tonne/mm^3 of the rigid tibia body. A quasi-static answer does not depend on
        it; it only places the tibia's rigid-body frequencies among the tissue's, which sets how
        fast the relaxation converges (a physical bone density, 1.9e-9, makes the tibia the
        slowest mode by far)
    contact_multiplier_step, contact_penalty, contact_damping : contact multiplier step, penalty step and
        damping (:class:`~tiknee.solver.ContactPair`)
    meniscus_two_pass : the tibial cartilage / meniscus contact also in reverse for the edges of
        the meniscus' inferior surface (its free-boundary nodes as slaves against the tibial
        cartilage; ``ContactPair(two_pass="boundary")``). With one pass (tibial cartilage slaves
        only) the meniscus' lower rim edge can sink into the cartilage unseen, as no slave node
        lies on it: in passive flexion at 50 degrees a cartilage node so passed was found
        0.52 mm inside when the rim slid off it, and its ejection stalled the run.
    contact_extension : how far past a master surface's free boundary contact still acts, fading,
        as a fraction of the mean master edge (``ContactPair.extension``; None: no limit, the
        slave pushed by the boundary's nodal normal however far beyond it lies)
    dt_target_factor : mass scaling target as a multiple of the unscaled stable step (None: none)
    horns_slide : with rigid bones, the meniscal horns' end-face nodes follow the tibia in the plane
        normal to the tibial axis and slide freely along it (``RigidBody.slide_nodes``); False
        slaves them fully. Deformable bones always tie them fully (a node tie has no sliding form).
    soft_formulation : element formulation of the soft-tissue hexahedra ("h8": F-bar)
    """

    materials: KneeMaterials = field(default_factory=KneeMaterials)
    tuned_ligaments: bool = True
    rigid_bones: bool = True
    tibia_density: float = 2.0e-12
    contact_multiplier_step: float = 0.05
    contact_penalty: float = 0.25
    contact_damping: float = 0.2
    meniscus_two_pass: bool = True
    contact_extension: float | None = 0.1
    dt_target_factor: float | None = 1.5
    horns_slide: bool = True
    soft_formulation: str = "h8r"

    def __post_init__(self) -> None:
        for name in ("contact_multiplier_step", "contact_penalty", "contact_damping"):
            v = getattr(self, name)
            if not (_is_real(v) and math.isfinite(v) and v >= 0) or (name == "contact_multiplier_step" and v == 0):
                raise ValueError(f"KneeModelSettings.{name} = {v!r}: expected a finite number "
                                 f"{'> 0' if name == 'contact_multiplier_step' else '>= 0'}")
        for name in ("contact_extension", "dt_target_factor"):
            v = getattr(self, name)
            if v is not None and not (_is_real(v) and math.isfinite(v) and v > 0):
                raise ValueError(f"KneeModelSettings.{name} = {v!r}: expected None or a finite number > 0")
        if not self.tibia_density > 0:
            raise ValueError(f"KneeModelSettings.tibia_density = {self.tibia_density}: expected > 0 tonne/mm^3")
        if self.soft_formulation not in ("h8", "h8r"):
            raise ValueError(f"KneeModelSettings.soft_formulation = {self.soft_formulation!r}: expected 'h8' or 'h8r'")


def check_damping(owner: str, name: str) -> None:
    if name not in DAMPING_NAMES:
        raise ValueError(f"{owner}.damping = {name!r}: expected {' or '.join(repr(n) for n in DAMPING_NAMES)}")


def default_moments() -> tuple[float, ...]:
    return tuple(float(m) for m in range(0, 16)) + tuple(-float(m) for m in range(1, 16))


@dataclass(frozen=True)
class SweepScenario:
    """The varus/valgus sweep (Mootanah et al. 2014): loads, moments, mesh and solver settings.

    Attributes
    ----------
    axial_n : axial load along the tibia, N (paper: 374)
    load_offset_ml : medio-lateral offset of the axial load's line from the knee centre, mm
        (medial > 0; 0: through the centre, as the paper's robot loads); the ``load_line``
        mechanism of :mod:`tiknee.diagnose.mechanisms`
    moments_nm : the states' frontal moments, N m, varus > 0; must start with 0, then the varus
        moments in increasing order, then the valgus moments in decreasing order
    element_size : cartilage and meniscus element size, mm (paper's Case 3: 1 mm)
    tol_force, tol_disp : equilibrium tolerances (:class:`~tiknee.solver.LoadStep`). 2e-3 of the
        load is a residual of 0.75 N on 374 N, in norm over all nodes and in every part's net
        force; all 31 default states reach it (300-1350 increments with kinetic damping, measured). The compartment
        forces differed from a 5e-3 run by at most 3.6 N (measured before the meniscus-edge
        contact). What a tighter tolerance
        changes is measured by ``tiknee run tolerance_effect``; the tibia's axial balance is
        tested (tests/test_knee.py)
    accept_force : relative residual below which a stalled state is kept, marked ``converged =
        False`` in the run file and the report (:class:`~tiknee.solver.LoadStep`); None makes
        such a state an error
    stall_steps : increments over which a residual that gains less than 5 % counts as stalled
    ramp_steps : increments of each state's load ramp
    max_steps : the most increments a state may take
    check_every : increments between convergence checks
    screen_every : increments between screens of the equilibrium test alone after the ramp (a
        state that passes gets the full check at once; :class:`~tiknee.solver.LoadStep`). None
        (the default): the full checks only. 10 ends the main job's states in 21 830 increments
        against 23 850 (measured), but did not lower its solving time in two side-by-side runs
        (docs/benchmarks.md), so it is not the default
    creep_jumps : secant jumps of the tibia and the soft tissue it carries along a creep
        (:class:`~tiknee.solver.creep.CreepJump`): at a check six or more checks after the ramp
        (or the last jump) whose residual is above ten times the tolerance, where the residual
        has fallen as a line along the tibia's motion. Measured on the 3 mm knee
        (docs/benchmarks.md): with the collaterals 3 % short, 3900 increments against 15 150 at
        a tolerance of 5e-3 (5200 against 34 800 at 1e-3, the answers within 1 N); without a
        prestrain, with slack collaterals and on the 2 mm knee past lift-off no jump was taken,
        so those runs are the ones without
    damping : "kinetic" (:class:`~tiknee.solver.KineticDamping`, the default here) or "adaptive"
        (the solver's default). Measured on the 1 mm knee, states 0, 3, 6, 9, 12 N m: 4450
        increments in all with kinetic damping, 6300 with adaptive (54.6 s against 75.6 s), the
        varus angle within 0.025 deg of each other
    model : :class:`KneeModelSettings` (its ``materials``: every tissue parameter)
    geometry : :class:`~tiknee.geometry.knee.KneeGeometry`, every dimension
    cartilage_layers, meniscus_layers, ligament_size, bone_size : the rest of
        :class:`~tiknee.geometry.knee_mesh.KneeMeshSettings` (element_size above)
    """

    name: str = "mootanah2014"
    axial_n: float = 374.0
    load_offset_ml: float = 0.0
    moments_nm: tuple[float, ...] = field(default_factory=default_moments)
    element_size: float = KneeMeshSettings.element_size
    tol_force: float = 2e-3
    tol_disp: float = 1e-2
    accept_force: float | None = 2e-2
    stall_steps: int = 2500
    ramp_steps: int = 300
    max_steps: int = 40_000
    check_every: int = 50
    screen_every: int | None = None
    creep_jumps: bool = True
    damping: str = "kinetic"
    model: KneeModelSettings = field(default_factory=KneeModelSettings)
    geometry: KneeGeometry = field(default_factory=KneeGeometry)
    cartilage_layers: int = KneeMeshSettings.cartilage_layers
    meniscus_layers: int = KneeMeshSettings.meniscus_layers
    ligament_size: float = KneeMeshSettings.ligament_size
    bone_size: float = KneeMeshSettings.bone_size

    def __post_init__(self) -> None:
        m = list(self.moments_nm)
        if not all(_is_real(x) and math.isfinite(x) for x in m):
            raise ValueError(f"SweepScenario.moments_nm = {_listed(m)}: expected finite moments in N m")
        if not m or m[0] != 0.0:
            raise ValueError(f"SweepScenario.moments_nm = {_listed(m)}: the first state must be 0 N m")
        varus = [x for x in m[1:] if x > 0]
        valgus = [x for x in m[1:] if x < 0]
        increasing = all(a < b for a, b in zip(varus, varus[1:])) and all(a > b for a, b in zip(valgus, valgus[1:]))
        if m[1:] != varus + valgus or not increasing or 0.0 in m[1:]:
            raise ValueError(f"SweepScenario.moments_nm = {_listed(m)}: expected 0, increasing varus (> 0), "
                             "then decreasing valgus (< 0) moments, each once")
        check_damping("SweepScenario", self.damping)
        _positive("SweepScenario", "axial_n", self.axial_n, "a compressive load > 0 N")
        if not (_is_real(self.load_offset_ml) and abs(self.load_offset_ml) <= 30.0):
            raise ValueError(f"SweepScenario.load_offset_ml = {self.load_offset_ml!r}: expected an offset within "
                             "+-30 mm of the knee centre (medial > 0)")
        _positive("SweepScenario", "tol_force", self.tol_force, "a relative force tolerance > 0 (e.g. 2e-3)")
        _positive("SweepScenario", "tol_disp", self.tol_disp, "a relative displacement tolerance > 0 (e.g. 1e-2)")
        if self.accept_force is not None:
            _positive("SweepScenario", "accept_force", self.accept_force, "None or a relative force > 0")
            if self.accept_force < self.tol_force:
                raise ValueError(f"SweepScenario.accept_force = {self.accept_force!r}: expected None or at least "
                                 f"tol_force ({self.tol_force!r})")
        if self.screen_every is not None and not (_is_int(self.screen_every) and self.screen_every >= 1):
            raise ValueError(f"SweepScenario.screen_every = {self.screen_every!r}: expected None or an integer >= 1")
        if not isinstance(self.creep_jumps, bool):
            raise ValueError(f"SweepScenario.creep_jumps = {self.creep_jumps!r}: expected true or false")
        for name, low in (("stall_steps", 1), ("ramp_steps", 1), ("max_steps", 1), ("check_every", 1)):
            v = getattr(self, name)
            if not _is_int(v) or v < low:
                raise ValueError(f"SweepScenario.{name} = {v!r}: expected an integer >= {low}")
        if self.max_steps <= self.ramp_steps:
            raise ValueError(f"SweepScenario.max_steps = {self.max_steps}: expected more than ramp_steps "
                             f"({self.ramp_steps})")
        if not isinstance(self.model, KneeModelSettings):
            raise ValueError(f"SweepScenario.model = {self.model!r}: expected a KneeModelSettings")
        if not isinstance(self.geometry, KneeGeometry):
            raise ValueError(f"SweepScenario.geometry = {self.geometry!r}: expected a KneeGeometry")
        try:
            self.mesh_settings()
        except ValueError as exc:  # name this scenario's field, not the mesh settings' copy of it
            raise ValueError(str(exc).replace("KneeMeshSettings.", "SweepScenario.")) from None
        check_ligaments("SweepScenario", self.geometry, self.model)

    def parents(self) -> list[int]:
        """Index of the state each state starts from (-1: the unloaded reference)."""
        out = []
        for i, m in enumerate(self.moments_nm):
            if i == 0:
                out.append(-1)
            elif m < 0 and self.moments_nm[i - 1] > 0:
                out.append(0)
            else:
                out.append(i - 1)
        return out

    def as_dict(self) -> dict:
        return dataclasses.asdict(self)

    def mesh_settings(self) -> KneeMeshSettings:
        return KneeMeshSettings(element_size=self.element_size, cartilage_layers=self.cartilage_layers,
                                meniscus_layers=self.meniscus_layers, ligament_size=self.ligament_size,
                                bone_size=self.bone_size)
