"""Surfaces of foreign mesh files: Abaqus ``*SURFACE`` definitions and Gmsh physical surfaces.

meshio reads nodes, cells and sets of both formats but not Abaqus' element-based surfaces (an
element set or label with a face identifier S1..S6), and gives a Gmsh physical surface as bare
facets whose orientation is the mesher's. Here each facet is matched to the face of the volume
cell it bounds, which gives its part and its outward node order (:data:`~tiknee.mesh.mesh.CELL_FACES`).

Abaqus face identifiers (Abaqus Analysis User's Guide, "Three-dimensional solid element
library", face numbering), as node positions of the element, 0-based: C3D8 S1 = 1-2-3-4,
S2 = 5-8-7-6, S3 = 1-5-6-2, S4 = 2-6-7-3, S5 = 3-7-8-4, S6 = 4-8-5-1; C3D4 S1 = 1-2-3, S2 = 1-4-2,
S3 = 2-4-3, S4 = 3-4-1. Only the set of nodes of a face is used (the order comes from the cell).
"""

from __future__ import annotations

import re

import numpy as np

from .errors import MeshError

ABAQUS_FACES = {
    "hexahedron": [(0, 1, 2, 3), (4, 7, 6, 5), (0, 4, 5, 1), (1, 5, 6, 2), (2, 6, 7, 3), (3, 7, 4, 0)],
    "tetra": [(0, 1, 2), (0, 3, 1), (1, 3, 2), (2, 3, 0)],
}
"""Local nodes of Abaqus faces S1, S2, ... per cell type."""


def _list(ids, n: int = 8) -> str:
    ids = list(ids)
    return str(ids[:n])[:-1] + (", ...]" if len(ids) > n else "]")


class FaceIndex:
    """Every face of every volume cell of a mesh, by its sorted node ids."""

    def __init__(self, mesh):
        from .mesh import CELL_FACES

        self.mesh = mesh
        self.index: dict[tuple[int, ...], list[tuple[str, int, int]]] = {}
        for part, block in mesh.blocks.items():
            _, faces = CELL_FACES[block.cell_type]
            conn = np.asarray(block.conn)
            for f, local in enumerate(faces):
                keys = np.sort(conn[:, local], axis=1)
                for cell, key in enumerate(map(tuple, keys.tolist())):
                    self.index.setdefault(key, []).append((part, cell, f))

    def surface(self, name: str, facets: list[np.ndarray], where: str):
        """The :class:`~tiknee.mesh.mesh.Surface` of ``facets`` (node ids each), on the one part
        their faces bound, ordered outward. Raises MeshError naming ``where``, the surface and
        the facets that bound no cell, or the parts when they are several."""
        from .mesh import CELL_FACES, Surface

        if not facets:
            raise MeshError(f"{where}: surface {name!r} names no elements")
        owners, lost, inner = [], [], []
        for k, nodes in enumerate(facets):
            hit = self.index.get(tuple(sorted(int(v) for v in nodes)), [])
            if not hit:
                lost.append(k)
            elif len(hit) > 1:
                inner.append(k)
            else:
                owners.append(hit[0])
        if lost:
            raise MeshError(f"{where}: surface {name!r}: facets {_list(lost)} are not a face of any volume cell "
                            f"(nodes {_list(np.asarray(facets[lost[0]]) + 0)} of the first)")
        if inner:
            parts = sorted({p for k in inner for p, _, _ in self.index[tuple(sorted(facets[k]))]})
            raise MeshError(f"{where}: surface {name!r}: facets {_list(inner)} lie between two cells (parts {parts}), "
                            "not on a boundary")
        parts = sorted({p for p, _, _ in owners})
        if len(parts) > 1:
            raise MeshError(f"{where}: surface {name!r} spans parts {parts}; a surface lies on one part, so split it")
        part = parts[0]
        block = self.mesh.blocks[part]
        kind, faces = CELL_FACES[block.cell_type]
        conn = np.asarray(block.conn)
        out = np.array([conn[cell, faces[f]] for _, cell, f in owners])
        return Surface(name, part, kind, out)


def abaqus_surfaces(path, m, faces: FaceIndex) -> list:
    """The element-based ``*SURFACE`` definitions of the Abaqus file ``path`` (meshio mesh ``m`` of
    it), as Surfaces. Node-based surfaces (TYPE=NODE) are not facets and are refused."""
    text = open(path, encoding="utf-8", errors="replace").read()
    if not re.search(r"^\s*\*SURFACE\b", text, flags=re.IGNORECASE | re.MULTILINE):
        return []
    labels = _element_labels(text, m)
    out, lines = [], text.splitlines()
    i = 0
    while i < len(lines):
        head = lines[i].strip()
        i += 1
        if not re.match(r"\*SURFACE\b", head, flags=re.IGNORECASE):
            continue
        params = _params(head)
        name = params.get("NAME")
        where = f"{path}: line {i}"
        if not name:
            raise MeshError(f"{where}: *SURFACE without NAME=")
        if params.get("TYPE", "ELEMENT").upper() != "ELEMENT":
            raise MeshError(f"{where}: surface {name!r} is TYPE={params['TYPE']}; only element-based surfaces "
                            "(TYPE=ELEMENT, faces S1..S6) are read")
        facets = []
        while i < len(lines):
            row = lines[i].strip()
            if row.startswith("*") and not row.startswith("**"):
                break  # the next keyword
            i += 1
            if not row or row.startswith("**"):
                continue
            target, _, face = (s.strip() for s in row.partition(","))
            facets += _facets(target, face.upper(), labels, m, name, f"{path}: line {i}")
        out.append(faces.surface(name, facets, str(path)))
    return out


def read_meshio(path):
    """``meshio.read(path)``, with a failure as MeshError carrying meshio's reason: meshio itself
    prints the reason and exits the process when its reader fails, so its readers are called
    here directly (meshio's own format lookup by suffix)."""
    import meshio

    try:
        from meshio._helpers import _filetypes_from_path, reader_map
    except ImportError:  # another meshio layout: its public reader (a failure exits there)
        return meshio.read(path)
    if not path.exists():
        raise MeshError("no such file")
    try:
        formats = _filetypes_from_path(path)
    except Exception as exc:
        raise MeshError(f"cannot be read by meshio ({exc})") from None
    reasons = []
    for fmt in formats:
        try:
            return reader_map[fmt](str(path))
        except Exception as exc:  # meshio raises ReadError, KeyError, ValueError, RuntimeError...
            reasons.append(f"as {fmt}: {str(exc).strip() or type(exc).__name__}".replace("\n", " "))
    raise MeshError(f"cannot be read by meshio ({'; '.join(reasons)})")


def abaqus_element_sets(path) -> list[str]:
    """The ELSET names given on the ``*ELEMENT`` lines of an Abaqus file, in order: the file's
    parts (other element sets, which may overlap them, stay sets)."""
    names = []
    for line in open(path, encoding="utf-8", errors="replace"):
        if re.match(r"\s*\*ELEMENT\b", line, flags=re.IGNORECASE):
            name = _params(line.strip()).get("ELSET")
            if name and name not in names:
                names.append(name)
    return names


def _params(head: str) -> dict[str, str]:
    out = {}
    for word in head.split(",")[1:]:
        key, _, value = word.partition("=")
        out[key.strip().upper()] = value.strip()
    return out


def _element_labels(text: str, m) -> dict[int, tuple[int, int]]:
    """Abaqus element label -> (meshio cell block, row), the blocks in the order of *ELEMENT."""
    out: dict[int, tuple[int, int]] = {}
    block = -1
    reading = False
    numbers: list[int] = []
    for line in text.splitlines():
        s = line.strip()
        if s.startswith("**"):
            continue
        if s.startswith("*"):
            if reading:
                _label_rows(numbers, m, block, out)
            reading = bool(re.match(r"\*ELEMENT\b", s, flags=re.IGNORECASE))
            if reading:
                block += 1
                numbers = []
            continue
        if reading and s:
            numbers += [int(v) for v in s.strip(",").split(",") if v.strip()]
    if reading:
        _label_rows(numbers, m, block, out)
    return out


def _label_rows(numbers: list[int], m, block: int, out: dict) -> None:
    if block >= len(m.cells):
        return
    per = m.cells[block].data.shape[1] + 1
    for row, label in enumerate(numbers[::per]):
        out[int(label)] = (block, row)


def _facets(target: str, face: str, labels, m, name: str, where: str) -> list[np.ndarray]:
    match = re.fullmatch(r"S(\d)", face)
    if match is None:
        raise MeshError(f"{where}: surface {name!r}: face {face!r}; expected S1..S6")
    k = int(match.group(1)) - 1
    if target.lstrip("-").isdigit():
        label = int(target)
        if label not in labels:
            raise MeshError(f"{where}: surface {name!r} names element {label}, which the file lacks")
        rows = [labels[label]]
    else:
        sets = m.cell_sets or {}
        if target not in sets:
            raise MeshError(f"{where}: surface {name!r} names element set {target!r}, which the file lacks "
                            f"(it has {sorted(sets)})")
        rows = [(b, int(r)) for b, idx in enumerate(sets[target]) for r in np.asarray(idx).ravel()]
        if not rows:
            raise MeshError(f"{where}: surface {name!r}: element set {target!r} names no elements")
    out = []
    for b, r in rows:
        kind = m.cells[b].type.replace("tetra4", "tetra")
        if kind not in ABAQUS_FACES or k >= len(ABAQUS_FACES[kind]):
            raise MeshError(f"{where}: surface {name!r}: face S{k + 1} of a {kind} cell does not exist")
        out.append(np.asarray(m.cells[b].data[r])[list(ABAQUS_FACES[kind][k])])
    return out


def gmsh_surfaces(m, faces: FaceIndex, where: str) -> tuple[list, set[int]]:
    """Gmsh physical surfaces (dimension 2) as Surfaces, and the indices of the cell blocks they
    came from."""
    physical = (m.cell_data or {}).get("gmsh:physical")
    if physical is None:
        return [], set()
    out, used = [], set()
    for name, value in (m.field_data or {}).items():
        if np.size(value) != 2 or int(np.ravel(value)[1]) != 2:
            continue
        tag = int(np.ravel(value)[0])
        facets = []
        for b, (cells, ids) in enumerate(zip(m.cells, physical)):
            if cells.type in ("triangle", "quad"):
                hit = np.flatnonzero(np.asarray(ids) == tag)
                if hit.size:
                    used.add(b)
                    facets += list(np.asarray(cells.data)[hit])
        out.append(faces.surface(name, facets, where))
    return out, used
