"""Mesh container: nodes, one element block per part, node sets and surfaces.

Everything here is NumPy; nothing imports Taichi. Lengths are in mm.

Node ordering follows VTK (and meshio):

* ``tetra`` nodes 0-3 are positive when ``(x1-x0) . ((x2-x0) x (x3-x0)) > 0``.
* ``hexahedron`` nodes 0-3 are the bottom face counter-clockwise seen from +z,
  4-7 the nodes above them; natural coordinates (-1,-1,-1), (1,-1,-1),
  (1,1,-1), (-1,1,-1), (-1,-1,1), (1,-1,1), (1,1,1), (-1,1,1).
* Surface facets (``triangle``, ``quad``) are ordered so that the right-hand
  rule gives the outward normal.

File convention
---------------
`Mesh.to_meshio` stores parts, surfaces and node sets in one of two encodings;
`Mesh.from_meshio` reads both (and plain foreign files):

``encoding="sets"`` (in memory, Abaqus ``.inp``)
    One volume cell block per part, listed in ``cell_sets[<part>]``
    (an ``*ELSET`` in Abaqus); one triangle/quad cell block per surface,
    listed in ``cell_sets["surface:<part>:<name>"]``; node sets in
    ``point_sets[<name>]`` (``*NSET``).
``encoding="data"`` (VTU, XDMF and every other format)
    The same cell blocks, tagged by ``uint8`` masks (1 = member):
    ``cell_data["part:<part>"]``, ``cell_data["surface:<part>:<name>"]`` and
    ``point_data["nset:<name>"]``. VTU merges consecutive blocks of one cell
    type, which is why parts are tagged rather than told apart by block.

Hence part, surface and node-set names may not contain ``:``, ``,`` or ``=``.
Empty parts and surfaces are not written. In a foreign file, parts come from
the cell sets (or gmsh physical volumes) that hold volume cells, or from the
``part_sets`` named by the caller; volume cells in no such set form one
part per volume cell block, ``block0``, ``block1``, ... (numbered among the
volume blocks). Untagged facets and lower-dimensional cells (gmsh ``line``,
``vertex``) are ignored with a warning; unsupported volume cells (``tetra10``,
``wedge``, ...) raise `MeshError`.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field
from pathlib import Path

import meshio
import numpy as np

from .errors import MeshError
from .imported import (FaceIndex, abaqus_element_blocks, abaqus_element_sets, abaqus_surfaces, fix_element_sets,
                       gmsh_surfaces, read_meshio, read_text)
from .validate import validate_mesh

CELL_NODES: dict[str, int] = {"tetra": 4, "hexahedron": 8}
"""Nodes per volume cell, by meshio cell-type name."""

FACET_NODES: dict[str, int] = {"triangle": 3, "quad": 4}
"""Nodes per surface facet, by meshio cell-type name."""

CELL_FACES: dict[str, tuple[str, np.ndarray]] = {
    # Local faces, ordered so that the right-hand rule points out of a positive cell.
    "tetra": ("triangle", np.array([[0, 2, 1], [0, 1, 3], [1, 2, 3], [0, 3, 2]])),
    "hexahedron": (
        "quad",
        np.array(
            [[0, 3, 2, 1], [4, 5, 6, 7], [0, 1, 5, 4], [1, 2, 6, 5], [2, 3, 7, 6], [3, 0, 4, 7]]
        ),
    ),
}
"""Facet type and local outward faces (n_face, k) of each volume cell type."""

_VOLUME_PREFIXES = ("tetra", "hexahedron", "wedge", "pyramid", "polyhedron")
_SURFACE_TAG = "surface"
_PART_TAG = "part"
_NSET_TAG = "nset"


def _check_name(owner: str, field_name: str, value: object) -> None:
    if not isinstance(value, str) or not value or any(c in value for c in ":,=\n"):
        raise MeshError(
            f"{owner}: {field_name} = {value!r}, but expected a non-empty str "
            "without ':', ',', '=' or newlines"
        )


def _index_array(owner: str, field_name: str, value: object, ncols: int | None) -> np.ndarray:
    """Return `value` as a read-only int64 copy of shape (n,) or (n, ncols)."""
    arr = np.array(value)
    if arr.size == 0:
        arr = arr.reshape((0,) if ncols is None else (0, ncols))
    if arr.dtype.kind not in "iu":
        raise MeshError(f"{owner}: {field_name}.dtype = {arr.dtype}, but expected an integer dtype")
    want = "(n,)" if ncols is None else f"(n, {ncols})"
    if (ncols is None and arr.ndim != 1) or (ncols is not None and (arr.ndim != 2 or arr.shape[1] != ncols)):
        raise MeshError(f"{owner}: {field_name}.shape = {arr.shape}, but expected {want}")
    arr = arr.astype(np.int64)
    arr.flags.writeable = False
    return arr


@dataclass(frozen=True, eq=False)
class ElementBlock:
    """Elements of one part, all of one cell type.

    Attributes
    ----------
    part : str
        Part name (e.g. ``"femur_cartilage"``).
    cell_type : str
        ``"tetra"`` or ``"hexahedron"`` (see `CELL_NODES`).
    conn : numpy.ndarray
        (n_elem, k) int64, read-only. 0-based indices into `Mesh.nodes`, VTK order.
    """

    part: str
    cell_type: str
    conn: np.ndarray

    def __post_init__(self) -> None:
        _check_name("ElementBlock", "part", self.part)
        owner = f"ElementBlock(part={self.part!r})"
        if self.cell_type not in CELL_NODES:
            raise MeshError(f"{owner}: cell_type = {self.cell_type!r}, but expected one of {sorted(CELL_NODES)}")
        object.__setattr__(self, "conn", _index_array(owner, "conn", self.conn, CELL_NODES[self.cell_type]))

    @property
    def n_elements(self) -> int:
        """Number of elements in the block."""
        return int(self.conn.shape[0])


@dataclass(frozen=True, eq=False)
class Surface:
    """A named set of boundary facets of one part.

    Attributes
    ----------
    name : str
        Surface name (e.g. ``"femur_contact"``).
    part : str
        Part whose boundary the facets lie on.
    cell_type : str
        ``"triangle"`` or ``"quad"`` (see `FACET_NODES`).
    facets : numpy.ndarray
        (n_facet, k) int64, read-only. Node ids; the right-hand rule gives the outward normal.
    """

    name: str
    part: str
    cell_type: str
    facets: np.ndarray

    def __post_init__(self) -> None:
        _check_name("Surface", "name", self.name)
        owner = f"Surface(name={self.name!r})"
        _check_name(owner, "part", self.part)
        if self.cell_type not in FACET_NODES:
            raise MeshError(f"{owner}: cell_type = {self.cell_type!r}, but expected one of {sorted(FACET_NODES)}")
        object.__setattr__(
            self, "facets", _index_array(owner, "facets", self.facets, FACET_NODES[self.cell_type])
        )

    @property
    def n_facets(self) -> int:
        """Number of facets."""
        return int(self.facets.shape[0])

    @property
    def nodes(self) -> np.ndarray:
        """(n_surface_nodes,) int64 sorted unique node ids of the surface."""
        return np.unique(self.facets)

    def _gauss(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Shape functions (n_gp, k) and area weights (n_facet, n_gp) of the facets."""
        x = np.asarray(points, dtype=np.float64)[self.facets]  # (n_facet, k, 3)
        if self.cell_type == "triangle":
            w = 0.5 * np.linalg.norm(np.cross(x[:, 1] - x[:, 0], x[:, 2] - x[:, 0]), axis=1)
            return np.full((1, 3), 1.0 / 3.0), w[:, None]
        # Bilinear quad, 2x2 Gauss on the actual (possibly warped) facet.
        g = 1.0 / np.sqrt(3.0)
        gp = np.array([[-g, -g], [g, -g], [g, g], [-g, g]])
        xi_a = np.array([[-1.0, -1.0], [1.0, -1.0], [1.0, 1.0], [-1.0, 1.0]])
        n = 0.25 * (1 + gp[:, None, 0] * xi_a[:, 0]) * (1 + gp[:, None, 1] * xi_a[:, 1])  # (4 gp, 4 nodes)
        dxi = 0.25 * xi_a[:, 0] * (1 + gp[:, None, 1] * xi_a[:, 1])
        deta = 0.25 * xi_a[:, 1] * (1 + gp[:, None, 0] * xi_a[:, 0])
        t1 = np.einsum("ga,fai->fgi", dxi, x)  # (n_facet, 4 gp, 3)
        t2 = np.einsum("ga,fai->fgi", deta, x)
        return n, np.linalg.norm(np.cross(t1, t2), axis=2)  # unit Gauss weights

    def normals(self, points: np.ndarray) -> np.ndarray:
        """Unit outward normals.

        Parameters
        ----------
        points : numpy.ndarray
            (n_nodes, 3) float64 node coordinates, mm.

        Returns
        -------
        numpy.ndarray
            (n_facet, 3) float64 unit normals; for quads the normal of the
            diagonals' cross product, the mean normal of a warped facet.
        """
        x = np.asarray(points, dtype=np.float64)[self.facets]
        if self.cell_type == "triangle":
            n = np.cross(x[:, 1] - x[:, 0], x[:, 2] - x[:, 0])
        else:
            n = np.cross(x[:, 2] - x[:, 0], x[:, 3] - x[:, 1])
        return n / np.linalg.norm(n, axis=1, keepdims=True)

    def areas(self, points: np.ndarray) -> np.ndarray:
        """(n_facet,) float64 facet areas, mm^2 (quads: 2x2 Gauss, exact when planar)."""
        return self._gauss(points)[1].sum(axis=1)

    def node_areas(self, points: np.ndarray) -> np.ndarray:
        """Tributary area of each surface node.

        Row sums of the consistent surface mass matrix, ``int N_a dA``: a third
        of a triangle to each of its nodes; 2x2 Gauss on each bilinear quad.

        Parameters
        ----------
        points : numpy.ndarray
            (n_nodes, 3) float64 node coordinates, mm.

        Returns
        -------
        numpy.ndarray
            (n_surface_nodes,) float64 areas in mm^2, aligned with `nodes`.
        """
        n, w = self._gauss(points)
        contrib = w @ n  # (n_facet, k)
        ids, inverse = np.unique(self.facets, return_inverse=True)
        out = np.zeros(ids.size)
        np.add.at(out, inverse.reshape(-1), contrib.reshape(-1))
        return out

    def subset(self, selection: np.ndarray, name: str) -> Surface:
        """Return the facets picked by `selection` as a new surface of the same part.

        Parameters
        ----------
        selection : numpy.ndarray
            (n_facet,) bool mask or (m,) int facet indices.
        name : str
            Name of the new surface.
        """
        sel = np.asarray(selection)
        if sel.dtype != bool:
            sel = sel.astype(np.int64).reshape(-1)
        elif sel.shape != (self.n_facets,):
            raise MeshError(
                f"Surface(name={self.name!r}).subset: selection.shape = {sel.shape}, "
                f"but a mask needs ({self.n_facets},)"
            )
        return Surface(name, self.part, self.cell_type, self.facets[sel])


@dataclass(eq=False)
class Mesh:
    """Nodes shared by all parts, element blocks, node sets and surfaces.

    Attributes
    ----------
    nodes : numpy.ndarray
        (n_nodes, 3) float64 reference coordinates, mm.
    blocks : dict[str, ElementBlock]
        Element blocks keyed by their part name.
    node_sets : dict[str, numpy.ndarray]
        Sorted unique (n,) int64 node ids, by name.
    surfaces : dict[str, Surface]
        Surfaces keyed by their name.
    """

    nodes: np.ndarray
    blocks: dict[str, ElementBlock]
    node_sets: dict[str, np.ndarray] = field(default_factory=dict)
    surfaces: dict[str, Surface] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.nodes = np.array(self.nodes, dtype=np.float64)
        if self.nodes.size == 0:
            self.nodes = self.nodes.reshape(0, 3)
        if self.nodes.ndim != 2 or self.nodes.shape[1] != 3:
            raise MeshError(f"Mesh: nodes.shape = {self.nodes.shape}, but expected (n_nodes, 3)")
        for key, block in self.blocks.items():
            if key != block.part:
                raise MeshError(f"Mesh: blocks[{key!r}].part = {block.part!r}, but expected {key!r}")
        for key, surf in self.surfaces.items():
            if key != surf.name:
                raise MeshError(f"Mesh: surfaces[{key!r}].name = {surf.name!r}, but expected {key!r}")
        sets = dict(self.node_sets)
        self.node_sets = {}
        for key, ids in sets.items():
            self.add_node_set(key, ids, check=False)

    @property
    def n_nodes(self) -> int:
        """Number of nodes."""
        return int(self.nodes.shape[0])

    @property
    def n_elements(self) -> int:
        """Number of elements over all parts."""
        return sum(b.n_elements for b in self.blocks.values())

    def _block(self, part: str) -> ElementBlock:
        if part not in self.blocks:
            raise MeshError(f"Mesh: part = {part!r}, but the parts are {list(self.blocks)}")
        return self.blocks[part]

    def part_nodes(self, part: str) -> np.ndarray:
        """(n,) int64 sorted unique ids of the nodes of `part`."""
        return np.unique(self._block(part).conn)

    def boundary_surface(self, part: str, name: str | None = None) -> Surface:
        """Facets of `part` that belong to exactly one of its elements, outward.

        Parameters
        ----------
        part : str
            Part name.
        name : str, optional
            Surface name; ``f"{part}_boundary"`` by default.
        """
        block = self._block(part)
        facet_type, local = CELL_FACES[block.cell_type]
        faces = block.conn[:, local].reshape(-1, local.shape[1])  # (n_elem * n_face, k)
        first, counts = unique_rows(np.sort(faces, axis=1))
        keep = np.sort(first[counts == 1])
        return Surface(name or f"{part}_boundary", part, facet_type, faces[keep])

    def add_node_set(self, name: str, ids: np.ndarray, replace: bool = False, check: bool = True) -> None:
        """Store node ids (sorted, unique) under `name`.

        Parameters
        ----------
        name : str
            Node-set name.
        ids : numpy.ndarray
            (n,) integer node ids.
        replace : bool
            Allow overwriting an existing set of that name.
        check : bool
            Reject ids outside ``[0, n_nodes)`` now rather than in `validate`.
        """
        _check_name("Mesh.add_node_set", "name", name)
        owner = f"Mesh.add_node_set(name={name!r})"
        if name in self.node_sets and not replace:
            raise MeshError(f"{owner}: a node set of that name exists; pass replace=True")
        arr = np.unique(_index_array(owner, "ids", ids, None))
        bad = arr[(arr < 0) | (arr >= self.n_nodes)]
        if check and bad.size:
            raise MeshError(f"{owner}: ids {bad[:10].tolist()} are outside [0, {self.n_nodes})")
        arr.flags.writeable = False
        self.node_sets[name] = arr

    def add_surface(self, surface: Surface, replace: bool = False) -> None:
        """Store `surface` under its name; its part must exist."""
        self._block(surface.part)
        if surface.name in self.surfaces and not replace:
            raise MeshError(f"Mesh.add_surface: a surface named {surface.name!r} exists; pass replace=True")
        self.surfaces[surface.name] = surface

    def validate(self, rel_tol: float = 1e-9, interface_nodes: np.ndarray | None = None) -> None:
        """Raise `MeshError` unless the mesh passes `tiknee.mesh.validate.validate_mesh`."""
        validate_mesh(self, rel_tol=rel_tol, interface_nodes=interface_nodes)

    def copy(self, nodes: np.ndarray | None = None) -> Mesh:
        """Return a new mesh sharing the immutable blocks and surfaces, optionally with new nodes."""
        return Mesh(
            self.nodes.copy() if nodes is None else nodes,
            dict(self.blocks),
            dict(self.node_sets),
            dict(self.surfaces),
        )

    # ---------------------------------------------------------------- meshio

    def to_meshio(self, encoding: str = "sets") -> meshio.Mesh:
        """Return a `meshio.Mesh`; see the module docstring for `encoding` ("sets" or "data")."""
        if encoding not in ("sets", "data"):
            raise MeshError(f"Mesh.to_meshio: encoding = {encoding!r}, but expected 'sets' or 'data'")
        # Empty blocks and surfaces are left out: no file format keeps an empty cell set.
        tagged = [(b.part, b.cell_type, b.conn) for b in self.blocks.values() if b.n_elements]
        tagged += [
            (f"{_SURFACE_TAG}:{s.part}:{s.name}", s.cell_type, s.facets) for s in self.surfaces.values() if s.n_facets
        ]
        cells = [meshio.CellBlock(t, np.asarray(c)) for _, t, c in tagged]
        n_blocks = len(cells)
        if encoding == "sets":
            cell_sets = {
                tag: [np.arange(len(c)) if j == i else np.zeros(0, dtype=np.int64) for j in range(n_blocks)]
                for i, (tag, _, c) in enumerate(tagged)
            }
            sets = {k: np.asarray(v) for k, v in self.node_sets.items()}
            return meshio.Mesh(self.nodes, cells, point_sets=sets, cell_sets=cell_sets)
        cell_data = {}
        for i, (tag, _, _) in enumerate(tagged):
            key = tag if tag.startswith(f"{_SURFACE_TAG}:") else f"{_PART_TAG}:{tag}"
            cell_data[key] = [np.full(len(c), j == i, dtype=np.uint8) for j, (_, _, c) in enumerate(tagged)]
        point_data = {}
        for name, ids in self.node_sets.items():
            mask = np.zeros(self.n_nodes, dtype=np.uint8)
            mask[ids] = 1
            point_data[f"{_NSET_TAG}:{name}"] = mask
        return meshio.Mesh(self.nodes, cells, point_data=point_data, cell_data=cell_data)

    @classmethod
    def from_meshio(cls, m: meshio.Mesh, validate: bool = True, part_sets: list[str] | None = None) -> Mesh:
        """Build a mesh from a `meshio.Mesh` written by `to_meshio` or by another tool.

        Parameters
        ----------
        m : meshio.Mesh
            Source mesh; points must be 3-D.
        validate : bool
            Run `validate` on the result.
        part_sets : list of str, optional
            Cell sets to use as parts (foreign files); by default every cell
            set that holds volume cells and is not a surface tag.
        """
        points = np.asarray(m.points, dtype=np.float64)
        if points.ndim != 2 or points.shape[1] != 3:
            raise MeshError(f"Mesh.from_meshio: points.shape = {points.shape}, but expected (n_nodes, 3)")
        m.cells = [meshio.CellBlock("tetra", c.data) if c.type == "tetra4" else c for c in m.cells]  # an alias
        tags = _collect_tags(m)  # tag -> list of per-block index arrays
        for i, t in enumerate(c.type for c in m.cells):
            if t not in CELL_NODES and t.startswith(_VOLUME_PREFIXES):
                sets = sorted(k for k, v in tags.items() if i < len(v) and v[i].size)
                raise MeshError(
                    f"Mesh.from_meshio: cell type {t!r} (cell block {i}, {len(m.cells[i].data)} cells"
                    + (f", in sets {sets}" if sets else "") + f") is not supported; volume cells must be "
                    f"{sorted(CELL_NODES)}"
                )
        mesh = cls(points, _blocks_from_tags(m, tags, part_sets), node_sets=_collect_node_sets(m))
        used = [c.type in CELL_NODES for c in m.cells]
        for tag, per_block in tags.items():
            if tag.startswith(f"{_SURFACE_TAG}:"):
                mesh.add_surface(_surface_from_tag(m, tag, per_block))
                used = [u or idx.size > 0 for u, idx in zip(used, per_block)]
        surfaces, from_blocks = gmsh_surfaces(m, FaceIndex(mesh), "Mesh.from_meshio")
        for surface in surfaces:
            mesh.add_surface(surface)
        used = [u or i in from_blocks for i, u in enumerate(used)]
        ignored = sorted({c.type for c, u in zip(m.cells, used) if not u})
        if ignored:
            warnings.warn(f"Mesh.from_meshio: ignoring untagged cells of types {ignored}", stacklevel=2)
        if validate:
            mesh.validate()
        return mesh

    @classmethod
    def read(cls, path: str | Path, validate: bool = True, **kwargs) -> Mesh:
        """Read any file meshio reads (``.vtu``, ``.inp``, ``.msh``, ...); `kwargs` go to `from_meshio`.

        An Abaqus file's parts are the element sets its ``*ELEMENT`` lines name (``ELSET=``), unless
        ``part_sets`` says otherwise; its element-based ``*SURFACE`` definitions and a Gmsh file's physical
        surfaces become surfaces, on the part their faces bound, ordered outward
        (:mod:`tiknee.mesh.imported`). Every error names the file: a file meshio cannot read,
        an unsupported cell type, a part or set that is not there, a surface naming no elements,
        an inverted or degenerate element (with its part and ids).
        """
        path = Path(path)
        try:
            m = read_meshio(path)
            abaqus = path.suffix.lower() == ".inp"
            if abaqus:
                text = read_text(path)
                fix_element_sets(m, abaqus_element_blocks(text))
                if "part_sets" not in kwargs and abaqus_element_sets(text):
                    kwargs["part_sets"] = abaqus_element_sets(text)  # *ELEMENT, ELSET=...: the parts
            mesh = cls.from_meshio(m, validate=False, **kwargs)
            if abaqus:
                faces = FaceIndex(mesh)
                for surface in abaqus_surfaces(path, m, faces, text):
                    mesh.add_surface(surface, replace=True)
            if validate:
                mesh.validate()
        except MeshError as exc:
            text = str(exc).removeprefix("Mesh.from_meshio: ")
            if text.startswith(str(path)):
                raise
            raise MeshError(f"{path}: {text}") from None
        return mesh

    def write(self, path: str | Path, encoding: str | None = None, **kwargs) -> None:
        """Write with meshio; ``encoding`` defaults to "sets" for ``.inp`` and "data" otherwise."""
        if encoding is None:
            abaqus = Path(path).suffix.lower() == ".inp" or kwargs.get("file_format") == "abaqus"
            encoding = "sets" if abaqus else "data"
        meshio.write(path, self.to_meshio(encoding), **kwargs)


def unique_rows(keys: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Index of one occurrence of each distinct row of `keys` (m, k) int, and its count.

    A lexsort and a run-length count: several times faster than ``np.unique(axis=0)``.
    """
    if len(keys) == 0:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    order = np.lexsort(keys.T[::-1])
    srt = keys[order]
    start = np.flatnonzero(np.r_[True, (srt[1:] != srt[:-1]).any(axis=1)])
    return order[start], np.diff(np.r_[start, len(keys)])


def _collect_tags(m: meshio.Mesh) -> dict[str, list[np.ndarray]]:
    """Cell sets, gmsh physical volumes and tiknee cell-data masks as per-block int64 index arrays."""
    empty = np.zeros(0, dtype=np.int64)
    tags = {}
    for key, per_block in (m.cell_sets or {}).items():
        per_block = [empty if idx is None else np.asarray(idx, dtype=np.int64).reshape(-1) for idx in per_block]
        tags[key] = per_block + [empty] * (len(m.cells) - len(per_block))
    physical = (m.cell_data or {}).get("gmsh:physical")
    for name, (tag, dim) in ((k, v) for k, v in (m.field_data or {}).items() if np.size(v) == 2):
        if physical is not None and dim == 3 and name not in tags:
            tags[name] = [np.flatnonzero(np.asarray(d) == tag) for d in physical]
    for key, per_block in (m.cell_data or {}).items():
        head, _, rest = key.partition(":")
        if head == _PART_TAG and rest:
            tags[rest] = [np.flatnonzero(np.asarray(d)) for d in per_block]
        elif head == _SURFACE_TAG and rest:
            tags[key] = [np.flatnonzero(np.asarray(d)) for d in per_block]
    return tags


def _blocks_from_tags(
    m: meshio.Mesh, tags: dict[str, list[np.ndarray]], part_sets: list[str] | None
) -> dict[str, ElementBlock]:
    """Group the volume cells of `m` into parts by tag, the untagged ones by block."""
    if part_sets is not None:
        missing = [p for p in part_sets if p not in tags]
        if missing:
            raise MeshError(f"Mesh.from_meshio: part_sets = {missing}, but the file has cell sets {list(tags)}")
        candidates = list(part_sets)
    else:
        candidates = [t for t in tags if ":" not in t and "," not in t and "=" not in t]
    vol = [i for i, c in enumerate(m.cells) if c.type in CELL_NODES]
    owner = {i: np.full(len(m.cells[i]), -1) for i in vol}  # part index per cell
    part_names: list[str] = []
    for tag in candidates:
        if not any(tags[tag][i].size for i in vol):
            continue
        for i in vol:
            idx = tags[tag][i]
            clash = idx[owner[i][idx] >= 0]
            if clash.size:
                raise MeshError(
                    f"Mesh.from_meshio: cell sets {part_names[owner[i][clash[0]]]!r} and {tag!r} "
                    f"share cell {int(clash[0])} of block {i}; pick disjoint ones with part_sets=[...]"
                )
            owner[i][idx] = len(part_names)
        part_names.append(tag)
    pieces: dict[str, list[tuple[str, np.ndarray]]] = {}
    for k, i in enumerate(vol):
        data = np.asarray(m.cells[i].data)
        for p in np.unique(owner[i]):
            name = part_names[p] if p >= 0 else f"block{k}"
            pieces.setdefault(name, []).append((m.cells[i].type, data[owner[i] == p]))
    blocks = {}
    for name, parts in pieces.items():
        kinds = sorted({t for t, _ in parts})
        if len(kinds) > 1:
            raise MeshError(f"Mesh.from_meshio: part {name!r} mixes cell types {kinds}; split it into parts")
        blocks[name] = ElementBlock(name, kinds[0], np.concatenate([c for _, c in parts]))
    return blocks


def _surface_from_tag(m: meshio.Mesh, tag: str, per_block: list[np.ndarray]) -> Surface:
    _, part, name = tag.split(":", 2)
    hit = [i for i, idx in enumerate(per_block) if idx.size]
    kinds = sorted({m.cells[i].type for i in hit})
    if len(kinds) != 1 or kinds[0] not in FACET_NODES:
        raise MeshError(
            f"Mesh.from_meshio: surface {name!r} has cell types {kinds}, but expected one of {sorted(FACET_NODES)}"
        )
    facets = np.concatenate([np.asarray(m.cells[i].data)[per_block[i]] for i in hit])
    return Surface(name, part, kinds[0], facets)


def _collect_node_sets(m: meshio.Mesh) -> dict[str, np.ndarray]:
    sets = {k: np.asarray(v, dtype=np.int64).reshape(-1) for k, v in (m.point_sets or {}).items()}
    for key, data in (m.point_data or {}).items():
        head, _, rest = key.partition(":")
        if head == _NSET_TAG and rest:
            sets[rest] = np.flatnonzero(np.asarray(data))
    return sets


def merge_coincident_nodes(mesh: Mesh, tol: float) -> Mesh:
    """Return a copy of `mesh` in which nodes closer than `tol` are one node.

    Each cluster of coincident nodes keeps its lowest id and coordinates;
    connectivity, node sets and surfaces are renumbered to the compacted nodes.

    Parameters
    ----------
    mesh : Mesh
        Source mesh (unchanged).
    tol : float
        Absolute distance, mm, at or below which two nodes are merged.
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components
    from scipy.spatial import cKDTree

    n = mesh.n_nodes
    pairs = cKDTree(mesh.nodes).query_pairs(r=tol, output_type="ndarray")  # (n_pair, 2)
    graph = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
    _, label = connected_components(graph, directed=False)
    lowest = np.full(n, n, dtype=np.int64)
    np.minimum.at(lowest, label, np.arange(n))
    rep = lowest[label]  # (n,) lowest id of each node's cluster
    keep = np.flatnonzero(rep == np.arange(mesh.n_nodes))
    new_id = np.full(mesh.n_nodes, -1, dtype=np.int64)
    new_id[keep] = np.arange(keep.size)
    old_to_new = new_id[rep]
    blocks = {p: ElementBlock(p, b.cell_type, old_to_new[b.conn]) for p, b in mesh.blocks.items()}
    surfaces = {n: Surface(n, s.part, s.cell_type, old_to_new[s.facets]) for n, s in mesh.surfaces.items()}
    node_sets = {n: old_to_new[ids] for n, ids in mesh.node_sets.items()}
    return Mesh(mesh.nodes[keep], blocks, node_sets, surfaces)
