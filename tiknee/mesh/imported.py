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


def _keyword(line: str) -> str | None:
    """The keyword of an Abaqus line, upper case (``*ELEMENT``, ``*SURFACE INTERACTION``), or None
    for a data or comment line."""
    s = line.strip()
    if not s.startswith("*") or s.startswith("**"):
        return None
    return " ".join(s.split(",")[0].upper().split())


def read_text(path) -> str:
    with open(path, encoding="utf-8", errors="replace") as f:
        return f.read()


def abaqus_element_blocks(text: str) -> list[dict]:
    """Each ``*ELEMENT`` block of an Abaqus file, in order: its TYPE, its ELSET (or None) and the
    element labels, as meshio makes one cell block of each."""
    blocks, current, numbers = [], None, []
    for line in text.splitlines() + ["*END"]:
        key = _keyword(line)
        if key is None:
            s = line.strip()
            if current is not None and s and not s.startswith("**"):
                numbers += s.strip(",").split(",")
            continue
        if current is not None:
            per = _NODES_PER_TYPE.get(current["type"].upper())
            labels = [int(v) for v in numbers[::per]] if per else []
            blocks.append({**current, "labels": np.array(labels, dtype=np.int64)})
            current, numbers = None, []
        if key == "*ELEMENT":
            params = _params(line.strip())
            current = {"type": params.get("TYPE", ""), "elset": params.get("ELSET")}
    return blocks


# nodes per element of the Abaqus types meshio reads as volume cells, + 1 for the label
_NODES_PER_TYPE = {**{t: 9 for t in ("C3D8", "C3D8R", "C3D8H", "C3D8I", "C3D8IH", "C3D8RH")},
                   **{t: 5 for t in ("C3D4", "C3D4H")}, **{t: 21 for t in ("C3D20", "C3D20H", "C3D20R", "C3D20RH")},
                   **{t: 11 for t in ("C3D10", "C3D10H", "C3D10I", "C3D10M", "C3D10MH")},
                   "C3D6": 7, "C3D15": 16, "S3": 4, "S3R": 4, "S4": 5, "S4R": 5, "CPS3": 4, "CPS4": 5,
                   "CPS4R": 5, "R3D3": 4, "STRI3": 4}


def abaqus_element_sets(text: str) -> list[str]:
    """The ELSET names given on the ``*ELEMENT`` lines, in order: the file's parts (other element
    sets, which may overlap them, stay sets)."""
    names = []
    for b in abaqus_element_blocks(text):
        if b["elset"] and b["elset"] not in names:
            names.append(b["elset"])
    return names


def fix_element_sets(m, blocks: list[dict]) -> None:
    """Set ``m.cell_sets[name]`` of every ELSET named on an ``*ELEMENT`` line to that line's whole
    blocks: meshio pairs the i-th such name with the i-th cell block, which is wrong where a
    block has no ELSET= or one ELSET spans several blocks."""
    if len(blocks) != len(m.cells):
        return  # blocks from *INCLUDE files: left as meshio read them
    sets = dict(m.cell_sets or {})
    for name in {b["elset"] for b in blocks if b["elset"]}:
        sets[name] = [np.arange(len(c.data)) if b["elset"] == name else np.zeros(0, dtype=np.int64)
                      for b, c in zip(blocks, m.cells)]
    m.cell_sets = sets


def abaqus_surfaces(path, m, faces: FaceIndex, text: str | None = None) -> list:
    """The element-based ``*SURFACE`` definitions of the Abaqus file ``path`` (meshio mesh ``m`` of
    it), as Surfaces. Node-based surfaces (TYPE=NODE) are not facets and are refused."""
    text = read_text(path) if text is None else text
    lines = text.splitlines()
    if not any(_keyword(line) == "*SURFACE" for line in lines):
        return []
    blocks = abaqus_element_blocks(text)
    if len(blocks) != len(m.cells):
        raise MeshError(f"{path}: {len(blocks)} *ELEMENT blocks here but {len(m.cells)} cell blocks read (from "
                        "*INCLUDE files?): its *SURFACE element labels cannot be matched")
    labels = {int(label): (b, row) for b, block in enumerate(blocks) for row, label in enumerate(block["labels"])}
    sets = {k.upper(): v for k, v in (m.cell_sets or {}).items()}  # Abaqus names are case-insensitive
    out = []
    i = 0
    while i < len(lines):
        head = lines[i].strip()
        i += 1
        if _keyword(head) != "*SURFACE":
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
            if _keyword(row) is not None:
                break  # the next keyword
            i += 1
            if not row or row.startswith("**"):
                continue
            target, _, face = (s.strip() for s in row.partition(","))
            facets += _facets(target, face.upper(), labels, sets, m, name, f"{path}: line {i}")
        out.append(faces.surface(name, facets, str(path)))
    return out


def _params(head: str) -> dict[str, str]:
    out = {}
    for word in head.split(",")[1:]:
        key, _, value = word.partition("=")
        out[key.strip().upper()] = value.strip()
    return out


def _facets(target: str, face: str, labels, sets, m, name: str, where: str) -> list[np.ndarray]:
    match = re.fullmatch(r"S([1-6])", face)
    if match is None:
        raise MeshError(f"{where}: surface {name!r}: face {face!r}; expected S1..S6")
    k = int(match.group(1)) - 1
    if target.lstrip("-").isdigit():
        label = int(target)
        if label not in labels:
            raise MeshError(f"{where}: surface {name!r} names element {label}, which the file lacks")
        rows = [labels[label]]
    else:
        if target.upper() not in sets:
            raise MeshError(f"{where}: surface {name!r} names element set {target!r}, which the file lacks "
                            f"(it has {sorted(m.cell_sets or {})})")
        rows = [(b, int(r)) for b, idx in enumerate(sets[target.upper()]) for r in np.asarray(idx).ravel()]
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
