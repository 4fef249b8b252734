"""A tiknee model as an FEBio 4 input file (``.feb``, ``<febio_spec version="4.0">``).

The writer takes what :meth:`tiknee.solver.Model.from_mesh` takes (the mesh, the materials, the
fibres, the fixed DOFs, the rigid bodies, the springs, the contacts and the ties) and a
:class:`LoadProgram`: the loads and moduli at a list of times, which become FEBio load curves of
one static step. Each time is a must point, so FEBio's plot file holds a state at each of them.

The mapping (``docs/interop.md`` gives what differs and why):

- nodes and elements keep their order, 1-based; a part is an ``Elements`` block and a
  ``SolidDomain`` of the same name; ``hexahedron`` -> ``hex8``, ``tetra`` -> ``tet4`` (the node
  orders are the same); surfaces are ``Surface`` blocks of ``quad4`` / ``tri3`` facets;
- :class:`~tiknee.materials.NeoHookean` (Abaqus' W = C10 (I1bar - 3) + (J - 1)^2 / D1) ->
  ``Mooney-Rivlin`` with c1 = C10, c2 = 0, k = 2 / D1 and ``pressure_model`` Abaqus, which is the
  same law (FEBio's U(J) = k/2 (J - 1)^2 in that model); or, with ``isotropic="neo-Hookean"``,
  FEBio's ``neo-Hookean`` with the same E and v (the same small-strain response, a different
  finite-strain one: mu/2 (I1 - 3) - mu ln J + lambda/2 (ln J)^2);
  :class:`~tiknee.materials.StVenantKirchhoff` -> ``isotropic elastic`` (the same law);
  :class:`~tiknee.materials.TransverselyIsotropic` -> ``orthotropic elastic`` with E3 = E2,
  G31 = G12 and the material axis per element (``ElementData type="mat_axis"``): both laws are
  the general quadratic form in the Green strain of their symmetry, so the mapping is exact;
- a rigid body is a ``rigid body`` material on its parts (``center_of_mass`` at its reference
  point, where tiknee applies its loads), the nodes it slaves are a ``rigid`` node set, its fixed
  DOFs a ``rigid_fixed``; loads on it are ``rigid_force`` / ``rigid_moment`` with load curves;
- :class:`~tiknee.solver.FixedDofs` -> ``zero displacement``; nodal forces -> ``nodal_force``
  per group of nodes that carry the same force, scaled by one load curve;
- :class:`~tiknee.solver.Springs` between nodes -> ``linear spring`` or ``tension-only linear
  spring`` (E = the spring's stiffness, N/mm; both codes take the reference length as the rest
  length);
- :class:`~tiknee.solver.ContactPair` -> ``sliding-elastic`` (frictionless, augmented Lagrangian,
  the slave surfaces the primary); a mortar :class:`~tiknee.solver.Tie` -> ``tied-elastic``.

What FEBio cannot express as tiknee does is refused with :class:`FebioExportError` naming the
item: a rigid body without a part, springs to the ground or with a rest length of their own,
node ties, a change of a law's parameters other than an isotropic E. A :class:`LoadProgram`
holds forces, moments and moduli, not prescribed motions: fixed DOFs are written as fixed.
A rigid body's ``slide_nodes`` (nodes that follow it across an axis and slide along it) become
part of its rigid node set: FEBio has no such coupling, so they are fully attached there.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

FEBIO_ELEMENT = {"hexahedron": "hex8", "tetra": "tet4"}
"""FEBio element type of each volume cell type (the node orders agree)."""

FEBIO_FACET = {"quad": "quad4", "triangle": "tri3"}
"""FEBio facet type of each surface facet type."""

RIGID_DOFS = ("Rx", "Ry", "Rz", "Ru", "Rv", "Rw")
"""FEBio's names of a rigid body's DOFs 0..5 (translations x, y, z, rotations about them)."""

PLOT_VARIABLES = ("displacement", "stress", "strain energy density", "contact pressure", "contact gap",
                  "contact force", "rigid force", "rigid torque")
"""What the plot file records (FEBio 4.11's registered plot-variable names)."""


ISOTROPIC = ("abaqus", "neo-Hookean")
"""FEBio laws for a :class:`~tiknee.materials.NeoHookean` part (module docstring)."""


class FebioExportError(ValueError):
    """The model holds something the FEBio file cannot express as tiknee solves it."""


@dataclass
class LoadProgram:
    """Loads and moduli at a list of times (FEBio's time axis; 0 is the unloaded reference).

    Attributes
    ----------
    times : (n_t,) increasing times > 0
    body_force, body_moment : body name -> (n_t, 3) N and N mm at each time, at the body's
        reference point
    node_force : optional (n_t, n_nodes, 3) N; must be one pattern times a scalar per time
    materials : part name -> the part's material at each time (a list of n_t materials of one
        law differing only in E), for moduli that change along the program
    labels : optional name of each time (for the file's comments)
    """

    times: np.ndarray
    body_force: dict[str, np.ndarray] = field(default_factory=dict)
    body_moment: dict[str, np.ndarray] = field(default_factory=dict)
    node_force: np.ndarray | None = None
    materials: dict[str, list] = field(default_factory=dict)
    labels: list[str] | None = None

    def __post_init__(self) -> None:
        self.times = np.asarray(self.times, float)
        if self.times.ndim != 1 or not self.times.size or self.times[0] <= 0 or np.any(np.diff(self.times) <= 0):
            raise FebioExportError(f"LoadProgram.times = {self.times.tolist()}: expected increasing times > 0")
        n = self.times.size
        for what, table in (("body_force", self.body_force), ("body_moment", self.body_moment)):
            for name, values in table.items():
                if np.shape(values) != (n, 3):
                    raise FebioExportError(f"LoadProgram.{what}[{name!r}] has shape {np.shape(values)}, "
                                           f"expected ({n}, 3)")
        for part, mats in self.materials.items():
            if len(mats) != n:
                raise FebioExportError(f"LoadProgram.materials[{part!r}] has {len(mats)} entries, expected {n}")


def _voigt_stiffness(mat) -> np.ndarray:
    """(6, 6) small-strain stiffness of a transversely isotropic law with its fibre along x (Voigt
    order xx, yy, zz, yz, xz, xy, engineering shears), from the law's own stress function, which
    is linear in the Green strain."""
    out = np.empty((6, 6))
    pairs = ((0, 0), (1, 1), (2, 2), (1, 2), (0, 2), (0, 1))
    for j, (a, b) in enumerate(pairs):
        E = np.zeros((3, 3))
        E[a, b] = E[b, a] = 1.0 if a == b else 0.5
        S = mat._stress_np(E, np.array([1.0, 0.0, 0.0]))
        out[:, j] = [S[i, k] for i, k in pairs]
    return out


def _text(x: np.ndarray | Sequence[float]) -> str:
    return ",".join(f"{float(v):.17g}" for v in np.ravel(x))


def _ids(x: np.ndarray) -> str:
    return ",".join(str(int(v) + 1) for v in np.ravel(x))


def _sub(parent: ET.Element, tag: str, text: str | None = None, **attrs: object) -> ET.Element:
    e = ET.SubElement(parent, tag, {k: str(v) for k, v in attrs.items()})
    if text is not None:
        e.text = text
    return e


class _Writer:
    """Builds the XML tree; one method per FEBio section."""

    def __init__(self, mesh, materials, fibres, fixed, bodies, springs, contacts, ties, program, isotropic):
        if isotropic not in ISOTROPIC:
            raise FebioExportError(f"isotropic = {isotropic!r}: expected one of {list(ISOTROPIC)}")
        self.mesh, self.materials, self.fibres = mesh, dict(materials), dict(fibres or {})
        self.fixed, self.bodies, self.springs = list(fixed), list(bodies), list(springs)
        self.contacts, self.ties, self.program, self.isotropic = list(contacts), list(ties), program, isotropic
        self.root = ET.Element("febio_spec", version="4.0")
        self.curves: list[tuple[str, np.ndarray, np.ndarray]] = []  # (name, times, values)
        self.node_sets: dict[str, np.ndarray] = {}
        self.surfaces: dict[str, list[tuple[str, np.ndarray]]] = {}
        self.rigid_parts = {}
        for b in self.bodies:
            if b.part is None:
                raise FebioExportError(f"RigidBody {b.name!r} has no part: an FEBio rigid body is a rigid material "
                                       "on elements; give the body a part")
            for p in (b.part,) if isinstance(b.part, str) else b.part:
                self.rigid_parts[p] = b.name
        missing = [p for p in mesh.blocks if p not in self.materials and p not in self.rigid_parts]
        if missing:
            raise FebioExportError(f"parts {missing} have no material and are in no rigid body")
        self.mat_id: dict[str, int] = {}  # deformable part or rigid body name -> material id

    # -- helpers ------------------------------------------------------------------------------
    def curve(self, name: str, values: np.ndarray) -> int:
        """A new load curve through (0, values[0]) and (times[k], values[k + 1]); returns its id."""
        t = np.concatenate([[0.0], self.program.times])
        self.curves.append((name, t, np.asarray(values, float)))
        return len(self.curves)

    def node_ids(self, nodes, owner: str) -> np.ndarray:
        if isinstance(nodes, str):
            if nodes not in self.mesh.node_sets:
                raise FebioExportError(f"{owner}: node set {nodes!r} is not in the mesh")
            return np.asarray(self.mesh.node_sets[nodes], dtype=np.int64)
        return np.unique(np.asarray(nodes, dtype=np.int64))

    def node_set(self, name: str, ids: np.ndarray) -> str:
        self.node_sets[name] = np.unique(ids)
        return name

    def surface(self, names: str | tuple[str, ...], owner: str, as_name: str) -> str:
        names = (names,) if isinstance(names, str) else tuple(names)
        pieces = []
        for n in names:
            if n not in self.mesh.surfaces:
                raise FebioExportError(f"{owner}: surface {n!r} is not in the mesh")
            s = self.mesh.surfaces[n]
            pieces.append((FEBIO_FACET[s.cell_type], np.asarray(s.facets)))
        name = names[0] if len(names) == 1 else as_name
        self.surfaces[name] = pieces
        if len(names) > 1:  # each piece on its own too, for FEBio's surface output (face_data)
            for n, piece in zip(names, pieces):
                self.surfaces.setdefault(n, [piece])
        return name

    # -- sections -----------------------------------------------------------------------------
    def control(self) -> None:
        c = _sub(self.root, "Control")
        _sub(c, "analysis", "STATIC")
        t_end = float(self.program.times[-1])
        n = int(np.ceil(t_end * 10.0 - 1e-9))  # steps of at most 0.1 that end on the last time
        step = t_end / n
        _sub(c, "time_steps", str(n))
        _sub(c, "step_size", f"{step:.17g}")
        _sub(c, "plot_level", "PLOT_MUST_POINTS")
        ts = _sub(c, "time_stepper", type="default")
        _sub(ts, "max_retries", "10")
        _sub(ts, "opt_iter", "15")
        _sub(ts, "dtmin", f"{1e-4:.17g}")
        # the must points: every time of the program is a point of the dtmax curve, whose values
        # are then the largest step (FEBio ignores dtmax's own value beside a curve: 0 here)
        must = self.curve("must points", np.full(self.program.times.size + 1, step))
        _sub(ts, "dtmax", "0", lc=must)
        _sub(ts, "aggressiveness", "0")
        _sub(ts, "cutback", "0.5")
        solver = _sub(c, "solver", type="solid")
        _sub(solver, "symmetric_stiffness", "symmetric")
        _sub(solver, "max_refs", "25")
        _sub(solver, "dtol", "0.001")
        _sub(solver, "etol", "0.01")
        _sub(solver, "rtol", "0")
        _sub(solver, "lstol", "0.9")
        qn = _sub(solver, "qn_method", type="BFGS")
        _sub(qn, "max_ups", "10")

    def material_section(self) -> None:
        from ..materials import NeoHookean, StVenantKirchhoff, TransverselyIsotropic
        from ..materials.conversions import c10_d1_from_e_nu

        sec = _sub(self.root, "Material")
        k = 0
        for part in self.mesh.blocks:
            if part in self.rigid_parts:
                continue
            mat = self.materials[part]
            k += 1
            self.mat_id[part] = k
            changing = self.program.materials.get(part)
            moduli = None
            if changing is not None:
                if not hasattr(mat, "E") or not hasattr(mat, "nu"):
                    raise FebioExportError(f"LoadProgram.materials[{part!r}]: the moduli of {type(mat).__name__} "
                                           "cannot change along the program (only an isotropic E may)")
                bad = [m for m in changing if type(m) is not type(mat) or
                       any(getattr(m, f) != getattr(mat, f) for f in ("nu", "density"))]
                if bad:
                    raise FebioExportError(f"LoadProgram.materials[{part!r}]: only E may change along the program "
                                           f"(the law and the other parameters of {type(mat).__name__} stay)")
                moduli = np.array([mat.E] + [m.E for m in changing]) if changing else None
            if isinstance(mat, NeoHookean) and self.isotropic == "abaqus":
                # W = c1 (I1bar - 3) + k/2 (J - 1)^2: Abaqus' form with C10 = c1, D1 = 2 / k
                m = _sub(sec, "material", id=k, name=part, type="Mooney-Rivlin")
                c10, d1 = c10_d1_from_e_nu(mat.E, mat.nu)
                _sub(m, "density", f"{mat.density:.17g}")
                scale = None if moduli is None else {"lc": self.curve(f"E of {part} / {mat.E:g} MPa", moduli / mat.E)}
                _sub(m, "c1", f"{c10:.17g}", **(scale or {}))
                _sub(m, "c2", "0")
                _sub(m, "k", f"{2.0 / d1:.17g}", **(scale or {}))  # c1 and k both scale with E at fixed nu
                _sub(m, "pressure_model", "Abaqus")
                continue
            if isinstance(mat, NeoHookean):
                m = _sub(sec, "material", id=k, name=part, type="neo-Hookean")
            elif isinstance(mat, StVenantKirchhoff):
                m = _sub(sec, "material", id=k, name=part, type="isotropic elastic")
            elif isinstance(mat, TransverselyIsotropic):
                if moduli is not None:
                    raise FebioExportError(f"part {part!r}: the transversely isotropic moduli cannot change along "
                                           "the program")
                if part not in self.fibres:
                    raise FebioExportError(f"part {part!r}: TransverselyIsotropic needs its fibres")
                S = np.linalg.inv(_voigt_stiffness(mat))  # the law's own constants (E2 follows from G23)
                m = _sub(sec, "material", id=k, name=part, type="orthotropic elastic")
                _sub(m, "density", f"{mat.density:.17g}")
                e1, e2, e3 = 1.0 / S[0, 0], 1.0 / S[1, 1], 1.0 / S[2, 2]
                for tag, v in (("E1", e1), ("E2", e2), ("E3", e3), ("G12", 1.0 / S[5, 5]), ("G23", 1.0 / S[3, 3]),
                               ("G31", 1.0 / S[4, 4]), ("v12", -S[0, 1] * e1), ("v23", -S[1, 2] * e2),
                               ("v31", -S[0, 2] * e3)):
                    _sub(m, tag, f"{v:.17g}")
                continue
            else:
                raise FebioExportError(f"part {part!r}: material {type(mat).__name__} has no FEBio counterpart here")
            _sub(m, "density", f"{mat.density:.17g}")
            if moduli is not None:
                _sub(m, "E", "1", lc=self.curve(f"E of {part}", moduli))
            else:
                _sub(m, "E", f"{mat.E:.17g}")
            _sub(m, "v", f"{mat.nu:.17g}")
        for b in self.bodies:
            k += 1
            self.mat_id[b.name] = k
            parts = (b.part,) if isinstance(b.part, str) else tuple(b.part)
            density = b.density if b.density is not None else getattr(self.materials.get(parts[0]), "density", 1e-9)
            m = _sub(sec, "material", id=k, name=b.name, type="rigid body")
            _sub(m, "density", f"{density:.17g}")
            if b.ref_point is not None:
                _sub(m, "center_of_mass", _text(b.ref_point))

    def mesh_section(self) -> None:
        mesh = self.mesh
        sec = _sub(self.root, "Mesh")
        nodes = _sub(sec, "Nodes", name="nodes")
        for i, x in enumerate(mesh.nodes):
            _sub(nodes, "node", _text(x), id=i + 1)
        eid = 0
        for part, block in mesh.blocks.items():
            el = _sub(sec, "Elements", type=FEBIO_ELEMENT[block.cell_type], name=part)
            for row in np.asarray(block.conn):
                eid += 1
                _sub(el, "elem", _ids(row), id=eid)
        for name, ids in self.node_sets.items():
            _sub(sec, "NodeSet", _ids(ids), name=name)
        for name, pieces in self.surfaces.items():
            s = _sub(sec, "Surface", name=name)
            fid = 0
            for kind, facets in pieces:
                for row in facets:
                    fid += 1
                    _sub(s, kind, _ids(row), id=fid)
        for name, (primary, secondary) in self.pairs.items():
            p = _sub(sec, "SurfacePair", name=name)
            _sub(p, "primary", primary)
            _sub(p, "secondary", secondary)
        for name, (a, b) in self.discrete_sets.items():
            d = _sub(sec, "DiscreteSet", name=name)
            for i, j in zip(a, b):
                _sub(d, "delem", f"{int(i) + 1},{int(j) + 1}")

    def domains(self) -> None:
        sec = _sub(self.root, "MeshDomains")
        for part in self.mesh.blocks:
            mid = self.mat_id[self.rigid_parts.get(part, part)]
            _sub(sec, "SolidDomain", name=part, mat=self.materials_name(mid))

    def materials_name(self, mid: int) -> str:
        return next(e.get("name") for e in self.root.find("Material") if e.get("id") == str(mid))

    def mesh_data(self) -> None:
        parts = [p for p in self.mesh.blocks if p not in self.rigid_parts and getattr(
            self.materials[p], "needs_fibre", False)]
        if not parts:
            return
        sec = _sub(self.root, "MeshData")
        for part in parts:
            a = np.asarray(self.fibres[part], float)
            a = a / np.linalg.norm(a, axis=1)[:, None]
            # d: any direction not along a (FEBio builds the local frame from a and d)
            trial = np.where(np.abs(a[:, [0]]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]])
            d = np.cross(a, np.cross(trial, a))
            d /= np.linalg.norm(d, axis=1)[:, None]
            data = _sub(sec, "ElementData", type="mat_axis", elem_set=part)
            for i in range(a.shape[0]):
                e = _sub(data, "elem", lid=i + 1)
                _sub(e, "a", _text(a[i]))
                _sub(e, "d", _text(d[i]))

    def prepare(self) -> None:
        """Node sets, surfaces, pairs and discrete sets, named before the Mesh section is written."""
        mesh = self.mesh
        self.pairs: dict[str, tuple[str, str]] = {}
        self.discrete_sets: dict[str, tuple[np.ndarray, np.ndarray]] = {}
        self.fixed_sets = []
        for k, f in enumerate(self.fixed):
            name = f.nodes if isinstance(f.nodes, str) else f"fixed_{k}"
            self.fixed_sets.append((self.node_set(name, self.node_ids(f.nodes, "FixedDofs")), tuple(f.dofs)))
        self.rigid_sets = []
        for b in self.bodies:
            ids = [] if b.nodes is None else [self.node_ids(b.nodes, f"RigidBody {b.name!r}")]
            if b.slide_nodes is not None:
                ids.append(self.node_ids(b.slide_nodes, f"RigidBody {b.name!r} slide_nodes"))
            if ids:
                ids = np.unique(np.concatenate(ids))
                own = [mesh.part_nodes(p) for p, body in self.rigid_parts.items() if body == b.name]
                ids = np.setdiff1d(ids, np.concatenate(own)) if own else ids  # already rigid with the part
                if ids.size:
                    self.rigid_sets.append((b.name, self.node_set(f"{b.name}_attached", ids)))
        for c in self.contacts:
            primary = self.surface(c.slave, f"ContactPair {c.name!r}", f"{c.name}_primary")
            secondary = self.surface(c.master, f"ContactPair {c.name!r}", f"{c.name}_secondary")
            self.pairs[c.name] = (primary, secondary)
        for t in self.ties:
            if t.method != "mortar":
                raise FebioExportError(f"Tie {t.name!r}: method {t.method!r} (a node tie) has no FEBio counterpart "
                                       "here; only surface (mortar) ties are exported")
            self.pairs[t.name] = (self.surface(t.slave, f"Tie {t.name!r}", f"{t.name}_primary"),
                                  self.surface(t.master, f"Tie {t.name!r}", f"{t.name}_secondary"))
        for s in self.springs:
            if s.nodes_b is None:
                raise FebioExportError(f"Springs {s.name!r}: springs to the ground have no FEBio discrete element; "
                                       "give them nodes_b")
            a, b = np.asarray(s.nodes_a, np.int64), np.asarray(s.nodes_b, np.int64)
            if s.rest_length is not None and not np.allclose(s.rest_length, np.linalg.norm(
                    mesh.nodes[b] - mesh.nodes[a], axis=1), rtol=1e-12, atol=0.0):
                raise FebioExportError(f"Springs {s.name!r}: a rest length other than the reference length has no "
                                       "FEBio spring counterpart")
            k = np.broadcast_to(np.asarray(s.stiffness, float), a.shape)
            if np.ptp(k) > 1e-12 * np.abs(k).max():
                raise FebioExportError(f"Springs {s.name!r}: stiffnesses differ from spring to spring; "
                                       "export one Springs per stiffness")
            self.discrete_sets[s.name] = (a, b)

    def boundary(self) -> None:
        sec = _sub(self.root, "Boundary")
        for name, dofs in self.fixed_sets:
            bc = _sub(sec, "bc", name=f"fix {name}", type="zero displacement", node_set=name)
            for k, tag in enumerate(("x_dof", "y_dof", "z_dof")):
                _sub(bc, tag, "1" if k in dofs else "0")
        for body, name in self.rigid_sets:
            bc = _sub(sec, "bc", name=f"{name}", type="rigid", node_set=name)
            _sub(bc, "rb", self.materials_name(self.mat_id[body]))

    def loads(self) -> None:
        f = self.program.node_force
        if f is None or not np.any(f):
            return
        f = np.asarray(f, float)
        pattern = f[int(np.argmax(np.abs(f).reshape(f.shape[0], -1).max(axis=1)))]
        scale = np.einsum("tij,ij->t", f, pattern) / np.einsum("ij,ij->", pattern, pattern)
        if not np.allclose(f, scale[:, None, None] * pattern[None], rtol=1e-12, atol=1e-12 * np.abs(f).max()):
            raise FebioExportError("LoadProgram.node_force is not one pattern of nodal forces times a scale per time")
        lc = self.curve("nodal forces", np.concatenate([[0.0], scale]))
        loaded = np.flatnonzero(np.any(pattern != 0.0, axis=1))
        values, group = np.unique(pattern[loaded], axis=0, return_inverse=True)
        sec = _sub(self.root, "Loads")
        for g, v in enumerate(values):
            name = self.node_set(f"nodal_force_{g}", loaded[np.ravel(group) == g])
            load = _sub(sec, "nodal_load", name=name, type="nodal_force", node_set=name)
            _sub(load, "value", _text(v), lc=lc)
            _sub(load, "shell_bottom", "0")

    def contact(self) -> None:
        if not self.contacts and not self.ties:
            return
        sec = _sub(self.root, "Contact")
        for c in self.contacts:
            e = _sub(sec, "contact", name=c.name, type="sliding-elastic", surface_pair=c.name)
            for tag, v in (("laugon", "AUGLAG"), ("tolerance", "0.2"), ("gaptol", "0"), ("penalty", "1"),
                           ("auto_penalty", "1"), ("two_pass", "1" if c.two_pass else "0"), ("search_tol", "0.01"),
                           ("symmetric_stiffness", "0"), ("search_radius", "1"), ("fric_coeff", "0"),
                           ("minaug", "0"), ("maxaug", "10")):
                _sub(e, tag, v)
        for t in self.ties:
            e = _sub(sec, "contact", name=t.name, type="tied-elastic", surface_pair=t.name)
            for tag, v in (("laugon", "AUGLAG"), ("tolerance", "0.1"), ("penalty", "1"), ("auto_penalty", "1"),
                           ("two_pass", "0"), ("search_tol", "0.01"), ("symmetric_stiffness", "0")):
                _sub(e, tag, v)

    def discrete(self) -> None:
        if not self.springs:
            return
        sec = _sub(self.root, "Discrete")
        for k, s in enumerate(self.springs, start=1):
            m = _sub(sec, "discrete_material", id=k, name=s.name,
                     type="tension-only linear spring" if s.tension_only else "linear spring")
            _sub(m, "E", f"{float(np.ravel(s.stiffness)[0]):.17g}")
        for k, s in enumerate(self.springs, start=1):
            _sub(sec, "discrete", dmat=k, discrete_set=s.name)

    def rigid(self) -> None:
        sec = _sub(self.root, "Rigid")
        prog = self.program
        for b in self.bodies:
            rb = self.materials_name(self.mat_id[b.name])
            if b.fixed_dofs:
                bc = _sub(sec, "rigid_bc", name=f"fix {b.name}", type="rigid_fixed")
                _sub(bc, "rb", rb)
                for k, dof in enumerate(RIGID_DOFS):
                    _sub(bc, f"{dof}_dof", "1" if k in b.fixed_dofs else "0")
            for kind, table, dofs in (("rigid_force", prog.body_force, RIGID_DOFS[:3]),
                                      ("rigid_moment", prog.body_moment, RIGID_DOFS[3:])):
                values = table.get(b.name)
                if values is None:
                    continue
                for k, dof in enumerate(dofs):
                    if k + (3 if kind == "rigid_moment" else 0) in b.fixed_dofs or not np.any(values[:, k]):
                        continue
                    lc = self.curve(f"{kind} {dof} on {b.name}", np.concatenate([[0.0], values[:, k]]))
                    load = _sub(sec, "rigid_load", name=f"{kind} {dof} {b.name}", type=kind)
                    _sub(load, "rb", rb)
                    _sub(load, "dof", dof)
                    _sub(load, "value", "1", lc=lc)
                    _sub(load, "relative", "0")
                    if kind == "rigid_force":
                        _sub(load, "load_type", "LOAD")
        unknown = sorted((set(prog.body_force) | set(prog.body_moment)) - {b.name for b in self.bodies})
        if unknown:
            raise FebioExportError(f"LoadProgram: loads on {unknown}, which are not rigid bodies of the model")

    def load_data(self) -> None:
        sec = _sub(self.root, "LoadData")
        for k, (name, t, v) in enumerate(self.curves, start=1):
            lc = _sub(sec, "load_controller", id=k, name=name, type="loadcurve")
            _sub(lc, "interpolate", "LINEAR")
            _sub(lc, "extend", "CONSTANT")
            pts = _sub(lc, "points")
            for ti, vi in zip(t, v):
                _sub(pts, "pt", f"{ti:.17g},{vi:.17g}")

    def output(self) -> None:
        plot = _sub(_sub(self.root, "Output"), "plotfile", type="febio")
        for var in PLOT_VARIABLES:
            _sub(plot, "var", type=var)

    def build(self) -> ET.Element:
        _sub(self.root, "Module", type="solid")
        self.prepare()
        self.control()
        self.material_section()
        # Loads names node sets of its own, which the Mesh section must list: it is built first,
        # aside, and placed after Boundary
        loads, self.root = self.root, ET.Element("aside")
        self.loads()
        aside, self.root = self.root, loads
        self.mesh_section()
        self.domains()
        self.mesh_data()
        self.boundary()
        for e in aside:
            self.root.append(e)
        self.rigid()
        self.contact()
        self.discrete()
        self.load_data()
        self.output()
        return self.root


def write_febio(path: str | Path, mesh, materials: Mapping[str, object], program: LoadProgram, *,
                fibres: Mapping[str, np.ndarray] | None = None, fixed=(), bodies=(), springs=(), contacts=(),
                ties=(), isotropic: str = "abaqus", comment: str | None = None) -> dict:
    """Write the model and its load program as an FEBio 4 file; returns the file, the number of
    nodes and elements, and each program time's must point (the FEBio time of each state).

    The keyword arguments are those of :meth:`tiknee.solver.Model.from_mesh` (formulations and
    time-step settings have no FEBio meaning and are not taken); ``isotropic`` picks the FEBio
    law of the neo-Hookean parts (module docstring).
    """
    root = _Writer(mesh, materials, fibres, fixed, bodies, springs, contacts, ties, program, isotropic).build()
    if comment:
        root.insert(0, ET.Comment(f" {comment} "))
    ET.indent(root, space=" ")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    ET.ElementTree(root).write(path, encoding="ISO-8859-1", xml_declaration=True)
    return {"file": path, "n_nodes": int(mesh.n_nodes), "n_elements": int(mesh.n_elements),
            "times": program.times.tolist(), "labels": program.labels}
