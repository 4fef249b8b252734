"""One part's elements of one type and one material, with their constant reference data."""

from __future__ import annotations

import numpy as np
import taichi as ti

from . import hex8, hex8r, tet4
from .launch import serial_loop
from .types import int_array, mat3_array, real_array, vec3_array

ELEMENT_MODULES = {"tetra": tet4, "hexahedron": hex8}

# --- element formulation choice (H8R) -------------------------------------------------------
# cell type -> formulation name -> module; the first entry is the default.
FORMULATIONS = {"tetra": {"t4": tet4}, "hexahedron": {"h8": hex8, "h8r": hex8r}}


def element_module(part: str, cell_type: str, formulation: str | None = None):
    """The element module of a part: its cell type's default, or the named ``formulation``."""
    allowed = FORMULATIONS[cell_type]
    if formulation is None:
        return next(iter(allowed.values()))
    if formulation not in allowed:
        raise ValueError(f"part '{part}': formulation {formulation!r} is not available for {cell_type} cells; "
                         f"allowed: {sorted(allowed)}")
    return allowed[formulation]
# --- end of the formulation choice ----------------------------------------------------------


class ElementGroup:
    """Constant device data of one part and the calls of its (shared, cached) kernels.

    Attributes
    ----------
    part : str
    cell_type : str  ("tetra" or "hexahedron")
    formulation : str  ("t4"; "h8" F-bar or "h8r" uniform strain with hourglass control)
    material : a material dataclass of :mod:`tiknee.materials`
    n_elem, nodes_per_elem : int
    conn : ndarray i32 (n_elem, k), node ids
    data : list of reference-data ndarrays in kernel order (tet: Dm_inv (n_elem, 3x3), vol (n_elem,)
        mm^3; hex: Jinv (n_elem, 8, 3x3), wdet (n_elem, 8) mm^3, J0inv (n_elem, 3x3), dn (64, vec3);
        h8r: B (n_elem, 24) 1/mm, hx (n_elem, 12) mm, vol (n_elem,) mm^3, hg (n_elem,) mm)
    slot_offset : int, first slot of this group in the model's slot-force array
    params : ndarray (n_params,), the reference material's kernel parameters (h8r: then the
        P-wave modulus, MPa, of the hourglass stiffness); a solve's own copy, which a step's
        Control may change (moment-dependent moduli), is in the State
    fibre : ndarray vec3 (n_elem,) unit fibre axes ((1,) placeholder for isotropic laws)
    ref : dict of the NumPy reference data the host still needs (volumes, lengths, lumped node
        volumes); the per-Gauss-point data live only on the device
    """

    def __init__(self, part: str, cell_type: str, conn: np.ndarray, nodes: np.ndarray, material,
                 slot_offset: int, fibre: np.ndarray | None = None, formulation: str | None = None,
                 hourglass_coefficient: float | None = None):
        # formulation: None (the cell type's default: "t4", "h8" F-bar) or a name of FORMULATIONS;
        # hourglass_coefficient: H8R only (None: hex8r.HOURGLASS_COEFFICIENT)
        module = element_module(part, cell_type, formulation)
        if hourglass_coefficient is not None and module is not hex8r:
            raise ValueError(f"part '{part}': hourglass_coefficient applies to formulation 'h8r' only")
        options = {} if hourglass_coefficient is None else {"coefficient": hourglass_coefficient}
        self._kernel_params = getattr(module, "kernel_params", lambda m: np.asarray(m.params(), dtype=float))
        self.part, self.cell_type, self.material = part, cell_type, material
        self.formulation = formulation or next(iter(FORMULATIONS[cell_type]))
        self.n_elem, self.nodes_per_elem = conn.shape
        self.slot_offset = slot_offset
        self.ref = module.reference_data(nodes, conn, **options)
        self.conn = int_array(np.asarray(conn))
        # names ending in "inv" are 3x3 matrices, "dn" holds vectors, the rest are scalars
        self.data = [mat3_array(self.ref[k]) if k.endswith("inv") else
                     vec3_array(self.ref[k]) if k == "dn" else real_array(self.ref[k])
                     for k in module.DEVICE_FIELDS]
        for k in module.DEVICE_FIELDS:  # the device holds them now; keep only what the host uses
            if k not in ("vol",):
                del self.ref[k]
        self.params = real_array(self._kernel_params(material))
        self.fibre = vec3_array(self._checked_fibre(fibre) if material.needs_fibre else np.array([[1.0, 0.0, 0.0]]))
        self._forces, self._energies, self._stresses = module.kernels_for(type(material))
        self._serial = serial_loop(self.n_elem, module.NS_PER_ELEMENT)  # one thread for a small group

    def _checked_fibre(self, fibre: np.ndarray | None) -> np.ndarray:
        name = type(self.material).__name__
        if fibre is None:
            raise ValueError(f"part '{self.part}': material {name} needs a fibre axis per element; "
                             f"pass fibres={{'{self.part}': ({self.n_elem}, 3) array}}")
        fibre = np.asarray(fibre, dtype=float)
        if fibre.shape != (self.n_elem, 3):
            raise ValueError(f"part '{self.part}': fibre array has shape {fibre.shape}; expected ({self.n_elem}, 3)")
        norm = np.linalg.norm(fibre, axis=1)
        bad = np.flatnonzero(~np.isfinite(norm) | (norm < 1e-12))
        if bad.size:
            raise ValueError(f"part '{self.part}': fibre of elements {bad[:10].tolist()} is zero or NaN")
        return fibre / norm[:, None]

    @property
    def n_slots(self) -> int:
        return self.n_elem * self.nodes_per_elem

    def compute_forces(self, u, slot, params=None) -> None:
        """Internal nodal forces (N) of every element into ``slot`` (from ``slot_offset``), with the
        kernel parameters ``params`` (a State's; None: the reference material's)."""
        self._forces(self.conn, *self.data, self.params if params is None else params, self.fibre, u, slot,
                     self.slot_offset, self._serial)

    def kernel_params(self, material) -> np.ndarray:
        """The kernel parameters of ``material``, which must be of the group's law (a change of
        moduli between steps, not of law: the kernels are compiled for one)."""
        if type(material) is not type(self.material):
            raise ValueError(f"part '{self.part}': cannot change the law from {type(self.material).__name__} "
                             f"to {type(material).__name__} after the model is built")
        if material.density != self.material.density:  # the mass (and time step) is the model's
            raise ValueError(f"part '{self.part}': density {material.density:g} differs from the model's "
                             f"{self.material.density:g}; a step may change moduli, not the mass")
        return self._kernel_params(material)

    def new_scratch(self) -> tuple:
        """Device arrays (energy mJ, centre J) per element for :meth:`energies`."""
        return ti.ndarray(float, self.n_elem), ti.ndarray(float, self.n_elem)

    def energies(self, u, scratch=None, params=None) -> np.ndarray:
        """Strain energy per element (n_elem,) in mJ; ``scratch`` (:meth:`new_scratch`, a new one if
        None) also receives J at each element's centre."""
        energy, J = scratch if scratch is not None else self.new_scratch()
        self._energies(self.conn, *self.data, self.params if params is None else params, self.fibre, u, energy, J)
        return energy.to_numpy()

    def stresses(self, u, params=None) -> dict[str, np.ndarray]:
        """Each element's Cauchy stress and strain energy density at displacements ``u``.

        Returns ``stress`` (n_elem, 6) MPa, Voigt order xx, yy, zz, yz, xz, xy, the average over
        the element's integration points weighted by their deformed volumes; ``energy_density``
        (n_elem,) MPa = mJ/mm^3 of reference volume, the material's alone (without H8R's hourglass
        energy); and, for a fibre-reinforced law, ``fibre_stress`` (n_elem,) MPa, the normal
        Cauchy stress along the deformed fibre, n.sigma.n with n = F a0 / |F a0|.
        """
        sigma = ti.Matrix.ndarray(3, 3, float, self.n_elem)
        fibre, w = ti.ndarray(float, self.n_elem), ti.ndarray(float, self.n_elem)
        self._stresses(self.conn, *self.data, self.params if params is None else params, self.fibre, u,
                       sigma, fibre, w)
        s = sigma.to_numpy()
        out = {"stress": np.stack([s[:, 0, 0], s[:, 1, 1], s[:, 2, 2], s[:, 1, 2], s[:, 0, 2], s[:, 0, 1]], axis=1),
               "energy_density": w.to_numpy()}
        if self.material.needs_fibre:
            out["fibre_stress"] = fibre.to_numpy()
        return out
