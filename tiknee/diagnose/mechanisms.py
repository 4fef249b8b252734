"""The catalogue of candidate mechanisms a diagnosis may name.

A mechanism is a physical or measurement cause of a discrepancy between the model and the
data, with one to three parameters. Each parameter is a setting of the knee scenario (a field
of :class:`~tiknee.knee.scenario.SweepScenario` or of its nested dataclasses, reached by a dotted
path) or of the virtual sensor (:class:`~tiknee.diagnose.sensor.VirtualSensor`), so the extended
model is an ordinary scenario that ``tiknee run --scenario-file`` runs, and a sensor a
post-processing of its run file. Each has a prior range, and an "off" value: the baseline's own
setting, at which the mechanism reproduces the baseline exactly (tested).

Built (see :data:`CATALOGUE`): ``sensor``, ``sensor_calibration``, ``load_line``, ``ligament_prestrain``,
``ligament_compression``, ``cartilage_modulus``, ``meniscus``, ``plateau_shape``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from ..registry import get_path, replace_path
from .sensor import VirtualSensor


@dataclass(frozen=True)
class Parameter:
    """One parameter: its name, unit and meaning, its prior range [low, high], and where it sets.

    ``path``: ``sensor.<field>`` (the virtual sensor) or a dotted path into the scenario;
    ``curvature``: the value is a curvature in 1/m and the setting the radius 1000 / value, mm;
    ``percent``: the value is in percent and the setting a fraction.
    ``off`` (:meth:`off`) is the baseline's own setting (the ideal sensor's, for the sensor)."""

    name: str
    unit: str
    meaning: str
    low: float
    high: float
    path: str
    curvature: bool = False
    percent: bool = False

    def off(self, baseline) -> float:
        if self.path.startswith("sensor."):
            return float(getattr(VirtualSensor(), self.path.split(".", 1)[1]))
        v = float(get_path(baseline, self.path))
        return 1000.0 / v if self.curvature else 100.0 * v if self.percent else v

    def setting(self, value: float) -> float:
        return 1000.0 / value if self.curvature else float(value) / 100.0 if self.percent else float(value)

    @property
    def width(self) -> float:
        return self.high - self.low


@dataclass(frozen=True)
class Mechanism:
    """A candidate cause: name, physical meaning, parameters; ``resimulate`` is False for a
    measurement model (post-processing of the run file only)."""

    name: str
    meaning: str
    parameters: tuple[Parameter, ...]

    @property
    def resimulate(self) -> bool:
        return any(not p.path.startswith("sensor.") for p in self.parameters)

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(f"{self.name}.{p.name}" for p in self.parameters)

    def check(self, baseline) -> None:
        """Each prior range must hold the off value (a range that excludes it cannot say 'no effect')."""
        for p in self.parameters:
            off = p.off(baseline)
            if not (p.low < p.high and p.low <= off <= p.high):
                raise ValueError(f"mechanism {self.name}: parameter {p.name} has the prior range [{p.low:g}, "
                                 f"{p.high:g}] {p.unit}, which excludes its off value {off:g} {p.unit} (the "
                                 "baseline's); expected low < high around it")


def apply(baseline, mechanisms: list[Mechanism], values: dict) -> tuple[object, VirtualSensor]:
    """The scenario and the sensor of ``baseline`` with the mechanisms' parameters set to
    ``values`` (``"mechanism.parameter" -> value``, each held to its prior range; a parameter not
    given stays off)."""
    scenario, sensor = baseline, VirtualSensor()
    for mech in mechanisms:
        for p, key in zip(mech.parameters, mech.names):
            if key not in values:
                continue
            # a fit's point lies in the prior; a step's round-off past a bound (1 + 1e-15 of a
            # fraction) is put back on it
            v = p.setting(min(max(float(values[key]), p.low), p.high))
            if p.path.startswith("sensor."):
                import dataclasses

                sensor = dataclasses.replace(sensor, **{p.path.split(".", 1)[1]: v})
            else:
                scenario = replace_path(scenario, p.path, v)
    return scenario, sensor


CATALOGUE: dict[str, Mechanism] = {m.name: m for m in (
    Mechanism("sensor", "the pressure sensor did not record all of the load: its sense area stops short of the "
              "cartilage rim, where the menisci carry load, and sits off the compartments' centres (the paper's own "
              "explanation of its absolute-force error); measurement only, no re-simulation", (
                  Parameter("uncovered", "mm", "width of the cartilage rim band the sense areas do not cover",
                            0.0, 8.0, "sensor.uncovered"),
                  Parameter("offset_ml", "mm", "medio-lateral offset of the sheet (medial > 0)", -8.0, 8.0,
                            "sensor.offset_ml"))),
    # a mechanism of its own, not a third parameter of the sensor's: the sheet's coverage and
    # placement are not identified together on a moment sweep (docs/diagnosis.md), and a gain
    # fitted with them would inherit their trade-off
    Mechanism("sensor_calibration", "a sense area of the sensor reads its pressures scaled by a gain the "
              "calibration missed (or its sensitivity drifted over the test's loading cycles): a systematic error "
              "of every force and peak pressure that pad recorded, unlike the noise model's independent error per "
              "state; measurement only, no re-simulation", (
                  # priors: Brimacombe et al. 2009 (J Biomech Eng 131:034503) found calibration errors up
                  # to 24 % with Tekscan's linear calibrations; Wilharm et al. 2013 (BioMed Res Int
                  # 2013:829171) K-scan readings falling up to 17 % over 12 loading cycles: +-40 %
                  Parameter("medial_gain", "-", "reading / pressure of the medial sense area", 0.6, 1.4,
                            "sensor.medial_gain"),
                  Parameter("lateral_gain", "-", "reading / pressure of the lateral sense area", 0.6, 1.4,
                            "sensor.lateral_gain"))),
    Mechanism("load_line", "the axial load's line passes medial or lateral of the knee centre (robot or "
              "specimen alignment): a frontal moment of the axial load times the offset", (
                  Parameter("offset_ml", "mm", "medio-lateral offset of the axial load's line (medial > 0)",
                            -10.0, 10.0, "load_offset_ml"),)),
    Mechanism("ligament_prestrain", "the ligaments' stress-free lengths are not the model's: taut (pre-tensioned) "
              "or slack in the knee at rest (tiknee.materials.LigamentBundle)", (
                  # priors: these bundles are linear from zero strain (no toe region), so a strain is a
                  # force; 1 % is 11 N in the MCL (43 MPa x 25 mm^2), 11 N in the LCL, 69 N in the ACL
                  # (154 MPa x 45 mm^2) and 24 N in the PCL at 0 N m: the ranges bound the pretension of
                  # each pair at about half the axial load (collaterals 44 N each at 4 %, cruciates
                  # 230 N together at 2.5 %)
                  Parameter("collateral_strain", "%", "reference strain of the MCL and LCL (> 0: pre-tensioned)",
                            -4.0, 4.0, "model.materials.collateral_prestrain", percent=True),
                  Parameter("cruciate_strain", "%", "reference strain of the ACL and PCL (> 0: pre-tensioned)",
                            -2.5, 2.5, "model.materials.cruciate_prestrain", percent=True))),
    # a mechanism of its own, not a third parameter of the prestrain: for a slack bundle the two
    # act through their product (the compressive force is about c E e0), so together they are
    # not identified on a moment sweep
    Mechanism("ligament_compression", "the solid ligament bundles carry axial compression that a real ligament, "
              "which buckles, does not (tiknee.materials.LigamentBundle)", (
                  Parameter("fraction", "-", "fraction of the bundles' axial compressive stiffness kept (1: solid, "
                            "0: tension-only)", 0.0, 1.0, "model.materials.ligament_compression"),)),
    Mechanism("cartilage_modulus", "the tibial cartilage of a compartment is softer or stiffer than Table 3 "
              "(degeneration softens it)", (
                  Parameter("medial_factor", "-", "medial tibial cartilage modulus / Table 3", 0.25, 2.5,
                            "model.materials.medial_tibial_cartilage_factor"),
                  Parameter("lateral_factor", "-", "lateral tibial cartilage modulus / Table 3", 0.25, 2.5,
                            "model.materials.lateral_tibial_cartilage_factor"))),
    Mechanism("meniscus", "a meniscus is softer or stiffer than Table 3 (degeneration, extrusion), which moves "
              "load between it and the cartilage-to-cartilage contact", (
                  Parameter("medial_factor", "-", "medial meniscus moduli / Table 3", 0.25, 2.5,
                            "model.materials.medial_meniscus_factor"),
                  Parameter("lateral_factor", "-", "lateral meniscus moduli / Table 3", 0.25, 2.5,
                            "model.materials.lateral_meniscus_factor"))),
    Mechanism("plateau_shape", "a tibial plateau is more or less concave than modelled, which sets its contact "
              "area and peak pressure", (
                  Parameter("medial_curvature", "1/m", "medial tibial dish curvature (1000 / radius in mm)",
                            4.0, 20.0, "geometry.medial.tibial_radius", curvature=True),
                  Parameter("lateral_curvature", "1/m", "lateral tibial dish curvature (1000 / radius in mm)",
                            2.0, 20.0, "geometry.lateral.tibial_radius", curvature=True))),
)}
"""The built mechanisms by name."""


def select(names: str | None, baseline) -> list[Mechanism]:
    """The mechanisms of a ``--candidates`` list (``a,b``; None: the whole catalogue), each checked
    against the baseline."""
    if names is None:
        chosen = list(CATALOGUE.values())
    else:
        chosen = []
        for n in filter(None, (t.strip() for t in names.split(","))):
            if n not in CATALOGUE:
                raise ValueError(f"--candidates: no mechanism {n!r}; expected any of {', '.join(CATALOGUE)}")
            if CATALOGUE[n] not in chosen:
                chosen.append(CATALOGUE[n])
        if not chosen:
            raise ValueError(f"--candidates {names!r}: no name; expected any of {', '.join(CATALOGUE)}")
    for m in chosen:
        m.check(baseline)
    return chosen


def off_values(mechanisms: list[Mechanism], baseline) -> dict:
    return {key: p.off(baseline) for m in mechanisms for p, key in zip(m.parameters, m.names)}


def is_round(x: float) -> bool:
    """A value a person would pick (an integer or a half): the synthetic draws avoid them."""
    return math.isclose(2.0 * x, round(2.0 * x), abs_tol=1e-3)
