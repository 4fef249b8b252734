"""A virtual Tekscan K-scan 4010: what the cadaver's sensor would have recorded of a run's contact.

Post-processing only: it reads the nodal tibial contact pressures and forces and the nodes'
reference positions already in a run file, and the compartments' footprints from the scenario
stored in it. The sensor is sutured to the tibia (paper, "Pressure measurements"), so it moves
with it: the sense areas are placed in the tibia's frame, on the reference positions projected
onto the transverse plane (the cartilage's in-plane strain under load is far below a sensel).

What it models, per compartment (each setting's "off" value in brackets: at all of them the
recorded curves are the model's own, :func:`tiknee.post.compartment_curves`, exactly):

- the pad: a rectangle of the K-scan 4010's matrix, 43.9 mm medio-lateral by 68.1 mm
  antero-posterior (the paper: "two separate measurement areas, each with a total matrix width
  and height of 68.1 and 43.9 mm"; laid with its long side antero-posterior, the only way one
  such area fits a compartment of the plateau), centred on the compartment, shifted by
  ``offset_ml`` / ``offset_ap`` mm and turned by ``rotation_deg`` about the tibial axis [0, 0, 0];
  at no offset it covers each compartment's cartilage footprint whole;
- the sense area's reach: the tibial cartilage's rim band ``uncovered`` mm wide is not covered
  (the footprint ellipse's semi-axes less ``uncovered``, shifted with the pad) [0]; the load
  the tissue carries there (the menisci's periphery) is not recorded, which is the paper's own
  explanation of its absolute-force error ("load-bearing anatomical structures ... outside the
  force transducer sense areas");
- sensel averaging: a sensel records the mean pressure over its square; ``sensel`` mm is its
  side (the K-scan's 25 sensels per cm^2 are a 2 mm pitch) [0: point values]. Each node's
  pressure is replaced by the area-weighted mean over the nodes within the square centred on it;
- the calibration: each sense area reads ``medial_gain`` / ``lateral_gain`` times the pressure
  on it [1, 1] (a calibration that missed, or a sheet whose sensitivity drifted over the test's
  loading cycles): its forces and pressures alike, the same for every state;
- a recording threshold ``threshold`` MPa below which a sensel reads 0 [0], and a saturation
  ``saturation`` MPa at which it clips [None], both on the reading (the gain applied).

The recorded compartment force is the sum over the nodes of their normal force (clipped with
the pressure at saturation) times the fraction of them the sense area covers
(:meth:`VirtualSensor.coverage`: whole inside, in proportion within a node's spacing outside
the edge), times the gain; the recorded peak pressure is the largest sensel-averaged reading
among the nodes at least half covered.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields

import numpy as np

from ..post.compartments import CompartmentCurves, nodal_tibial_load, tibial_nodes

PAD_ML_MM = 43.9
PAD_AP_MM = 68.1
PITCH_MM = 2.0  # 25 sensels per cm^2


@dataclass(frozen=True)
class VirtualSensor:
    """The sensor's settings (mm, degrees, MPa); the defaults record everything, exactly."""

    offset_ml: float = 0.0
    offset_ap: float = 0.0
    rotation_deg: float = 0.0
    uncovered: float = 0.0
    sensel: float = 0.0
    threshold: float = 0.0
    saturation: float | None = None
    medial_gain: float = 1.0
    lateral_gain: float = 1.0
    pad_ml: float = PAD_ML_MM
    pad_ap: float = PAD_AP_MM

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if v is None and f.name == "saturation":
                continue
            if not (isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)):
                raise ValueError(f"VirtualSensor.{f.name} = {v!r}: expected a finite number")
        for name in ("uncovered", "sensel", "threshold"):
            if getattr(self, name) < 0:
                raise ValueError(f"VirtualSensor.{name} = {getattr(self, name)!r}: expected >= 0")
        for name in ("medial_gain", "lateral_gain"):
            if not getattr(self, name) > 0:
                raise ValueError(f"VirtualSensor.{name} = {getattr(self, name)!r}: expected a reading / pressure > 0")
        if self.pad_ml <= 0 or self.pad_ap <= 0:
            raise ValueError(f"VirtualSensor pad {self.pad_ml} x {self.pad_ap} mm: expected sides > 0")
        if self.saturation is not None and self.saturation <= self.threshold:
            raise ValueError(f"VirtualSensor.saturation = {self.saturation!r}: expected None or above the threshold "
                             f"({self.threshold!r} MPa)")

    def as_dict(self) -> dict:
        return asdict(self)

    def coverage(self, xy: np.ndarray, spacing: np.ndarray, centre: tuple[float, float],
                 semi: tuple[float, float]) -> np.ndarray:
        """The fraction of each point (t, 2; model x and y, mm) one compartment's sense area
        records: the pad rectangle and the footprint ellipse (``centre``, semi-axes ``semi``) less
        the uncovered rim, shifted and turned with the sheet. A point inside both counts whole; one
        up to its node ``spacing`` (t,) outside the nearer edge counts in proportion (the edge is
        resolved to a node's spacing, and the recorded curves are continuous in the sensor's
        settings); one further out, not at all."""
        c = np.asarray(centre, float) + (self.offset_ml, self.offset_ap)  # medial is +x (conventions)
        t = math.radians(self.rotation_deg)
        d = np.asarray(xy, float) - c
        lx = math.cos(t) * d[:, 0] + math.sin(t) * d[:, 1]
        ly = -math.sin(t) * d[:, 0] + math.cos(t) * d[:, 1]
        s_pad = np.minimum(0.5 * self.pad_ml - np.abs(lx), 0.5 * self.pad_ap - np.abs(ly))
        a, b = semi[0] - self.uncovered, semi[1] - self.uncovered
        if a <= 0 or b <= 0:
            return np.zeros(len(d))
        q = np.sqrt((lx / a) ** 2 + (ly / b) ** 2)
        r = np.hypot(lx, ly)
        with np.errstate(divide="ignore", invalid="ignore"):  # along the ray from the centre to the edge
            s_area = np.where(q > 0, r * (1.0 / q - 1.0), min(a, b))
        s_in = np.minimum(s_pad, s_area)
        w = np.clip(1.0 + s_in / spacing, 0.0, 1.0)
        return np.where(s_in >= -1e-9 * np.maximum(spacing, 1.0), 1.0, w)


def _averaged(xy: np.ndarray, pressure: np.ndarray, area: np.ndarray, side: float) -> np.ndarray:
    """Each point's pressure as the area-weighted mean over the points in the square of ``side``
    centred on it (``side`` 0: the point's own)."""
    if side <= 0.0 or len(xy) == 0:
        return pressure.copy()
    from scipy.spatial import cKDTree

    tree = cKDTree(xy)
    out = np.empty_like(pressure)
    for j, near in enumerate(tree.query_ball_point(xy, r=0.5 * side, p=np.inf)):
        near = np.asarray(near, dtype=np.int64)
        out[j] = float(np.sum(pressure[near] * area[near]) / np.sum(area[near]))
    return out


def _footprints(run) -> dict:
    geo = run.meta["scenario"]["geometry"]
    return {side: ((float(geo[side]["side"]) * float(geo[side]["centre_x"]), float(geo[side]["centre_y"])),
                   (float(geo[side]["plateau_a"]), float(geo[side]["plateau_b"]))) for side in ("medial", "lateral")}


def _nodal_area(run, n: int) -> np.ndarray:
    area = np.zeros(n)
    for spec in run.contact_passes.values():
        if spec["tibial"]:
            np.maximum.at(area, spec["slave_nodes"], spec["slave_area"])
    return area


class SensorData:
    """What a sensor reads of a knee run file, loaded once: the tibial contact nodes' reference
    positions, areas, compartment weights and, per complete state, their normal forces and
    pressures (:meth:`record` applies a sensor to them)."""

    def __init__(self, run):
        nodes, w = tibial_nodes(run)
        self.xy = run.nodes[nodes][:, :2]
        self.area = _nodal_area(run, run.nodes.shape[0])[nodes]
        self.feet = _footprints(run)
        self.weight = {"medial": w, "lateral": 1.0 - w}
        self.member = {"medial": w > 0.0, "lateral": w < 1.0}
        self.moment_Nm, self.axial_N, self.fn, self.pressure = [], [], [], []
        for i in range(run.n_states):
            state = run.state(i)
            fn, pressure = nodal_tibial_load(run, state)
            self.fn.append(fn[nodes])
            self.pressure.append(pressure[nodes])
            self.moment_Nm.append(float(state["moment_Nm"]))
            self.axial_N.append(float(state["axial_N"]))

    @classmethod
    def read(cls, path) -> "SensorData":
        from ..io import RunFile

        with RunFile(path) as run:
            return cls(run)

    def record(self, sensor: VirtualSensor) -> dict:
        """The recorded curves: ``moment_Nm``, ``axial_N`` and the four curves, (states,) arrays."""
        spacing = np.sqrt(self.area)
        cover = {s: np.where(self.member[s], sensor.coverage(self.xy, spacing, *self.feet[s]), 0.0) for s in self.feet}
        rows = {k: [] for k in ("medial_force", "lateral_force", "medial_peak_pressure", "lateral_peak_pressure")}
        for f, p in zip(self.fn, self.pressure):
            for s in ("medial", "lateral"):
                gain = getattr(sensor, f"{s}_gain")
                k = cover[s] > 0.0
                pbar = np.zeros_like(p)
                pbar[k] = gain * _averaged(self.xy[k], p[k], self.area[k], sensor.sensel)  # the reading
                read = np.where(pbar >= sensor.threshold, cover[s], 0.0)
                fk = gain * f * self.weight[s]
                if sensor.saturation is not None:
                    fk = fk * np.minimum(1.0, sensor.saturation / np.maximum(gain * p, 1e-300))
                    pbar = np.minimum(pbar, sensor.saturation)
                rows[f"{s}_force"].append(float(np.sum(fk * read)))  # as compartment_curves sums: bitwise if all read
                peak = read >= 0.5  # a sensel mostly inside the sense area
                rows[f"{s}_peak_pressure"].append(float(pbar[peak].max()) if peak.any() else 0.0)
        out = {k: np.asarray(v) for k, v in rows.items()}
        out["moment_Nm"], out["axial_N"] = np.asarray(self.moment_Nm), np.asarray(self.axial_N)
        return out


def sensor_curves(run, sensor: VirtualSensor) -> CompartmentCurves:
    """The curves the sensor records of every complete state of a knee run file (an open
    :class:`~tiknee.io.RunFile`)."""
    return curves_of(SensorData(run).record(sensor), "tiknee, virtual sensor")


def curves_of(rec: dict, label: str) -> CompartmentCurves:
    """A :class:`~tiknee.post.CompartmentCurves` of recorded curves (:meth:`SensorData.record`)."""
    total = rec["medial_force"] + rec["lateral_force"]
    share = np.where(total > 0, 100.0 * rec["medial_force"] / np.where(total > 0, total, 1.0), np.nan)
    return CompartmentCurves(**rec, medial_share=share, state_index=np.arange(len(rec["moment_Nm"])), label=label)
