"""A run file as ParaView reads it: one ``.vtu`` (VTK unstructured grid) per complete state and a
``run.pvd`` collection that plays them in order, with the moment (N m) as the time value where the
states have one, else the state index. Written with meshio; no Taichi.

Every part is in each grid, with its cells. Fields are tables: a new field is one entry.

- point data (:data:`POINT_FIELDS`): ``displacement`` (mm); ``contact_pressure`` (MPa), the sum
  over the contact passes a node is a slave of (a tibial node against the femoral cartilage and a
  meniscus carries both, as the compartment forces count it); ``contact_normal_force`` (N), the
  same sum; ``contact_gap`` (mm), the smallest gap over those passes (0 at nodes of no pass);
- cell data (:data:`CELL_FIELDS`): ``part_id`` (the part's index in the run file's part order;
  the names are in the ``.pvd``'s comment and in :func:`export_vtk`'s return); from the run
  file's element stresses (``elements/<part>``, the solver's own, stored with each state):
  ``stress`` (6 components, MPa, in VTK's symmetric-tensor order xx, yy, zz, xy, yz, xz, which
  ParaView's tensor filters assume; the run file keeps Voigt order), ``von_mises`` and
  ``max_principal`` (MPa), ``energy_density`` (MPa = mJ/mm^3) and ``fibre_stress`` (MPa, the
  normal stress along the deformed fibre of the fibre-reinforced meniscus). Rigid parts, and a
  part without a fibre for ``fibre_stress``, get zeros. A run file written before element
  stresses were stored has none of these: only ``part_id`` is written then.
"""

from __future__ import annotations

from pathlib import Path
from xml.sax.saxutils import escape

import numpy as np

from .runfile import RunFile


def _contact_sum(key: str):
    def field(run: RunFile, state: dict) -> np.ndarray:
        out = np.zeros(run.nodes.shape[0])
        for name, spec in run.contact_passes.items():
            c = state.get("contact", {}).get(name)
            if c is not None and key in c:
                np.add.at(out, spec["slave_nodes"], np.asarray(c[key], float))
        return out
    return field


def _contact_gap(run: RunFile, state: dict) -> np.ndarray:
    gap = np.full(run.nodes.shape[0], np.inf)
    for name, spec in run.contact_passes.items():
        c = state.get("contact", {}).get(name)
        if c is not None and "gap" in c:
            np.minimum.at(gap, spec["slave_nodes"], np.asarray(c["gap"], float))
    return np.where(np.isfinite(gap), gap, 0.0)


POINT_FIELDS = {
    "displacement": lambda run, state: np.asarray(state["u"], float),
    "contact_pressure": _contact_sum("pressure"),
    "contact_normal_force": _contact_sum("fn"),
    "contact_gap": _contact_gap,
}
"""Point data: name -> f(run, state) giving (n_nodes,) or (n_nodes, 3) values."""

VTK_FROM_VOIGT = [0, 1, 2, 5, 3, 4]
"""Columns of a Voigt stress (xx, yy, zz, yz, xz, xy) in VTK's 6-component order (xx, yy, zz, xy, yz, xz)."""


def von_mises(stress: np.ndarray) -> np.ndarray:
    """Von Mises stress of Voigt stresses (..., 6) xx, yy, zz, yz, xz, xy."""
    sxx, syy, szz, syz, sxz, sxy = np.moveaxis(stress, -1, 0)
    normal = (sxx - syy) ** 2 + (syy - szz) ** 2 + (szz - sxx) ** 2
    return np.sqrt(0.5 * normal + 3.0 * (syz ** 2 + sxz ** 2 + sxy ** 2))


def max_principal(stress: np.ndarray) -> np.ndarray:
    """Largest principal stress of Voigt stresses (..., 6)."""
    sxx, syy, szz, syz, sxz, sxy = np.moveaxis(stress, -1, 0)
    tensor = np.stack([np.stack([sxx, sxy, sxz], -1), np.stack([sxy, syy, syz], -1), np.stack([sxz, syz, szz], -1)],
                      -2)
    return np.linalg.eigvalsh(tensor)[..., -1]


def _element(key: str, derive=None, width: int | None = None):
    def field(run: RunFile, state: dict, index: int, part: str) -> np.ndarray | None:
        stored = state.get("elements")
        if stored is None:
            return None
        n = len(run.parts[part][1])
        values = stored.get(part, {}).get(key)
        if values is None:
            return np.zeros((n, width) if width else n)
        values = np.asarray(values, float)
        return derive(values) if derive else values
    return field


CELL_FIELDS = {
    "part_id": lambda run, state, index, part: np.full(len(run.parts[part][1]), index, dtype=np.int32),
    "stress": _element("stress", lambda s: s[:, VTK_FROM_VOIGT], width=6),
    "von_mises": _element("stress", von_mises),
    "max_principal": _element("stress", max_principal),
    "energy_density": _element("energy_density"),
    "fibre_stress": _element("fibre_stress"),
}
"""Cell data: name -> f(run, state, part index, part name) giving the part's (n_cells,) or
(n_cells, k) values, or None where the run file does not hold the field."""


def export_vtk(run_path: str | Path, out_dir: str | Path) -> dict:
    """Write ``state_<i>.vtu`` per complete state and ``run.pvd`` into ``out_dir``; returns the
    files written and the part names in ``part_id`` order."""
    import meshio

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    files, times = [], []
    with RunFile(run_path) as run:
        parts = list(run.parts)
        cells = [(run.parts[p][0], np.asarray(run.parts[p][1])) for p in parts]
        for i in range(run.n_states):
            state = run.state(i)
            point_data = {name: f(run, state) for name, f in POINT_FIELDS.items()}
            cell_data = {}
            for name, f in CELL_FIELDS.items():
                values = [f(run, state, k, p) for k, p in enumerate(parts)]
                if all(v is not None for v in values):
                    cell_data[name] = values
            path = out / f"state_{i:04d}.vtu"
            meshio.write(path, meshio.Mesh(run.nodes, cells, point_data=point_data, cell_data=cell_data),
                         file_format="vtu")
            files.append(path)
            times.append(float(state["moment_Nm"]) if "moment_Nm" in state else float(i))
        name = run.meta.get("scenario_name")
    order = np.argsort(times, kind="stable")  # ParaView plays a collection by its time values
    entries = "\n".join(f'    <DataSet timestep="{times[k]:.12g}" part="0" file="{files[k].name}"/>' for k in order)
    pvd = out / "run.pvd"
    pvd.write_text('<?xml version="1.0"?>\n'
                   f"<!-- tiknee run {escape(str(name))}; part_id: "
                   f"{escape(', '.join(f'{k} {p}' for k, p in enumerate(parts)))} -->\n"
                   '<VTKFile type="Collection" version="0.1">\n  <Collection>\n'
                   f"{entries}\n  </Collection>\n</VTKFile>\n", encoding="utf-8")
    return {"pvd": pvd, "states": files, "parts": parts}
