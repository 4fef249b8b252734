"""Meshes as NumPy arrays: container, checks, generators and meshio I/O (no Taichi)."""

from .generate import FACE_NAMES, box_hex, box_tet, distort, graded_axis, grid_hex
from .mesh import CELL_FACES, CELL_NODES, FACET_NODES, ElementBlock, Mesh, MeshError, Surface, merge_coincident_nodes
from .join import Assembly, join_meshes
from .reorder import Renumbering, locality_order, median_node_span, morton_codes
from .validate import element_volumes, validate_mesh

__all__ = [
    "CELL_FACES",
    "CELL_NODES",
    "FACET_NODES",
    "FACE_NAMES",
    "ElementBlock",
    "Mesh",
    "Renumbering",
    "MeshError",
    "Surface",
    "box_hex",
    "box_tet",
    "distort",
    "graded_axis",
    "grid_hex",
    "Assembly",
    "join_meshes",
    "locality_order",
    "median_node_span",
    "morton_codes",
    "element_volumes",
    "merge_coincident_nodes",
    "validate_mesh",
]
