"""Medial and lateral compartment forces and peak pressures from a run file.

The tibial contact nodes are the slave nodes of the contact passes marked ``tibial``. A node is
medial when dot(X - knee_centre, medial_axis) > 0 at its reference position X, lateral when < 0;
a node exactly on the sagittal plane counts half to each compartment's force and to both
compartments' peak pressures. A node that is a slave of several tibial passes (e.g. against the
femoral cartilage and against a meniscus) carries the sum of their forces and pressures.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from tiknee.io import RunFile
from tiknee.post.metrics import normalise_by_max

_ARRAYS = (
    "moment_Nm", "axial_N", "medial_force", "lateral_force",
    "medial_peak_pressure", "lateral_peak_pressure", "medial_share",
)


@dataclass(frozen=True)
class CompartmentCurves:
    """Compartment loading over a moment sweep, one entry per state (read-only arrays).

    Attributes
    ----------
    moment_Nm : (s,) float64
        Frontal-plane moment, N m, varus positive.
    axial_N : (s,) float64
        Axial load, N.
    medial_force, lateral_force : (s,) float64
        Total normal contact force on the tibial cartilage per compartment, N.
    medial_peak_pressure, lateral_peak_pressure : (s,) float64
        Largest nodal contact pressure per compartment, MPa (0 where a compartment has no contact).
    medial_share : (s,) float64
        100 medial / (medial + lateral), %; NaN where both are zero.
    state_index : (s,) int64
        Index of each entry's state in the run file (-1 for tabulated data).
    label : str
        Source of the data, for legends ("tiknee", "Mootanah 2014 FE", ...).
    """

    moment_Nm: np.ndarray
    axial_N: np.ndarray
    medial_force: np.ndarray
    lateral_force: np.ndarray
    medial_peak_pressure: np.ndarray
    lateral_peak_pressure: np.ndarray
    medial_share: np.ndarray
    state_index: np.ndarray = field(default=None)  # type: ignore[assignment]
    label: str = "tiknee"

    def __post_init__(self) -> None:
        n = np.asarray(self.moment_Nm).shape
        for name in _ARRAYS:
            arr = np.array(getattr(self, name), dtype=np.float64)
            if arr.shape != n or arr.ndim != 1:
                raise ValueError(f"CompartmentCurves.{name}: shape {arr.shape}, expected {n} like moment_Nm")
            arr.flags.writeable = False
            object.__setattr__(self, name, arr)
        idx = np.full(n, -1, dtype=np.int64) if self.state_index is None else np.array(self.state_index, dtype=np.int64)
        if idx.shape != n:
            raise ValueError(f"CompartmentCurves.state_index: shape {idx.shape}, expected {n}")
        idx.flags.writeable = False
        object.__setattr__(self, "state_index", idx)

    def __len__(self) -> int:
        return int(self.moment_Nm.shape[0])

    @property
    def lateral_share(self) -> np.ndarray:
        """100 lateral / (medial + lateral), %."""
        return 100.0 - self.medial_share

    @property
    def medial_force_norm(self) -> np.ndarray:
        """Medial force divided by its maximum over the sweep."""
        return normalise_by_max(self.medial_force, f"{self.label} medial_force")

    @property
    def lateral_force_norm(self) -> np.ndarray:
        """Lateral force divided by its maximum over the sweep."""
        return normalise_by_max(self.lateral_force, f"{self.label} lateral_force")

    @property
    def medial_peak_pressure_norm(self) -> np.ndarray:
        """Medial peak pressure divided by its maximum over the sweep."""
        return normalise_by_max(self.medial_peak_pressure, f"{self.label} medial_peak_pressure")

    @property
    def lateral_peak_pressure_norm(self) -> np.ndarray:
        """Lateral peak pressure divided by its maximum over the sweep."""
        return normalise_by_max(self.lateral_peak_pressure, f"{self.label} lateral_peak_pressure")

    def select(self, keep: np.ndarray) -> "CompartmentCurves":
        """The entries at integer positions or boolean mask ``keep``."""
        return CompartmentCurves(
            **{name: getattr(self, name)[keep] for name in _ARRAYS},
            state_index=self.state_index[keep],
            label=self.label,
        )

    def unique_by_moment(self, tol: float = 1e-6) -> tuple["CompartmentCurves", list[int]]:
        """Keep the first entry of each moment (within ``tol`` N m).

        Returns
        -------
        curves, dropped
            The reduced curves and the positions of the entries left out.
        """
        keep: list[int] = []
        dropped: list[int] = []
        for i, m in enumerate(self.moment_Nm):
            if any(abs(m - self.moment_Nm[j]) <= tol for j in keep):
                dropped.append(i)
            else:
                keep.append(i)
        return self.select(np.asarray(keep, dtype=np.int64)), dropped


def tibial_nodes(run: RunFile) -> tuple[np.ndarray, np.ndarray]:
    """The tibial contact nodes and their medial weight.

    Parameters
    ----------
    run
        An open run file.

    Returns
    -------
    nodes : (t,) int64
        Sorted unique slave nodes of the tibial passes.
    medial_weight : (t,) float64
        1 medial, 0 lateral, 0.5 on the sagittal plane through the knee centre.

    Raises
    ------
    ValueError
        If the run has no tibial contact pass.
    """
    passes = {k: p for k, p in run.contact_passes.items() if p.get("tibial", False)}
    if not passes:
        raise ValueError(f"{run.path}: no contact pass is marked tibial in /model/contact "
                         f"({sorted(run.contact_passes)})")
    nodes = np.unique(np.concatenate([p["slave_nodes"] for p in passes.values()]))
    attrs = run.model_attrs
    return nodes, medial_weight(run.nodes[nodes], attrs["knee_centre"], attrs["medial_axis"])


def medial_weight(X: np.ndarray, knee_centre, medial_axis) -> np.ndarray:
    """1 for points medial of the sagittal plane through the knee centre, 0 lateral, 0.5 on it.

    X (t, 3) reference positions, mm; knee_centre (3,) mm; medial_axis (3,) unit vector.
    """
    side = (np.asarray(X, float) - np.asarray(knee_centre, float)) @ np.asarray(medial_axis, float)
    return np.where(side > 0.0, 1.0, np.where(side < 0.0, 0.0, 0.5))


def nodal_tibial_load(run: RunFile, state: dict) -> tuple[np.ndarray, np.ndarray]:
    """Normal force and pressure per mesh node, summed over the tibial passes.

    Parameters
    ----------
    run
        An open run file.
    state
        A state dict from :meth:`RunFile.state`.

    Returns
    -------
    fn, pressure : (n,) float64
        N and MPa at every mesh node (0 away from the tibial contact surfaces).
    """
    n = run.nodes.shape[0]
    fn = np.zeros(n)
    pressure = np.zeros(n)
    contact = state.get("contact", {})
    for name, spec in run.contact_passes.items():
        if not spec["tibial"]:
            continue
        if name not in contact or "fn" not in contact[name] or "pressure" not in contact[name]:
            raise ValueError(f"{run.path}: state {state.get('name', '?')!r} lacks contact/{name}/fn or pressure")
        np.add.at(fn, spec["slave_nodes"], contact[name]["fn"])
        np.add.at(pressure, spec["slave_nodes"], contact[name]["pressure"])
    return fn, pressure


def compartment_curves(run: RunFile) -> CompartmentCurves:
    """Medial and lateral force, peak pressure and medial share of every complete state.

    Parameters
    ----------
    run
        An open run file.

    Returns
    -------
    CompartmentCurves
        One entry per complete state, in file order.
    """
    nodes, w = tibial_nodes(run)
    med_side, lat_side = w > 0.0, w < 1.0
    rows: dict[str, list[float]] = {name: [] for name in _ARRAYS}
    for i in range(run.n_states):
        state = run.state(i)
        fn, pressure = nodal_tibial_load(run, state)
        f, p = fn[nodes], pressure[nodes]
        medial, lateral = float(np.sum(f * w)), float(np.sum(f * (1.0 - w)))
        rows["moment_Nm"].append(float(state["moment_Nm"]))
        rows["axial_N"].append(float(state["axial_N"]))
        rows["medial_force"].append(medial)
        rows["lateral_force"].append(lateral)
        rows["medial_peak_pressure"].append(float(p[med_side].max()) if med_side.any() else 0.0)
        rows["lateral_peak_pressure"].append(float(p[lat_side].max()) if lat_side.any() else 0.0)
        total = medial + lateral
        rows["medial_share"].append(100.0 * medial / total if total > 0.0 else float("nan"))
    return CompartmentCurves(**{k: np.asarray(v) for k, v in rows.items()}, state_index=np.arange(run.n_states),
                             label="tiknee")
