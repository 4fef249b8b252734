"""Meshing of the parametric knee (:mod:`tiknee.geometry.knee`): soft tissues H8, bones T4.

Parts: femur, tibia, fibula (T4); femoral_cartilage, medial/lateral_tibial_cartilage,
medial/lateral_meniscus, mcl, lcl, acl, pcl (H8); medial/lateral_meniscus_anchor (H8 rings
fixed to the tibia that carry the meniscal rim springs, standing in for the capsule).

* Femoral cartilage: a shell on each condyle (a torus about the flexion axis), covering the
  tibial footprint and menisci, ``cartilage_layers`` elements through its thickness.
* Tibial cartilage: an O-grid over the elliptical footprint (a core square and four ring
  blocks, merged), extruded from the flat subchondral plane z = 0 to the dished articular surface.
* Menisci: wedges filling the space between the tibial and femoral articular surfaces from the
  inner rim (a fraction of the footprint) to the footprint's edge, over the arc between the
  horns; their height follows from the two surfaces, so they fit the joint without overlap.
  The thin inner edge is truncated at the inner rim, as the paper truncated thin edges (Fig. 5).
* Ligaments: straight bundles of rectangular section between the insertion centres.
* Bones: structured grids of hexahedra cut into six tetrahedra each (femur: condylar blocks
  under the cartilage and a shaft; tibia: proximal block and shaft; fibula: a column beside it).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..mesh import Assembly, Mesh
from .blocks import mapped_block, split_tets
from .knee import Compartment, KneeGeometry
from .mesh_settings import KneeMeshSettings


@dataclass
class KneeMesh:
    """The assembled mesh and what the model needs beyond it.

    Attributes
    ----------
    mesh : the mesh (parts, node sets, surfaces)
    fibres : part -> (n_elem, 3) circumferential fibre of each meniscus element, and each ligament's
        axis (tibial to femoral insertion) for the bundle laws that need it
    springs : name -> (rim nodes, anchor nodes) of the meniscal rim springs
    landmarks : Grood-Suntay landmarks (mm, reference pose)
    geometry, settings : what was meshed
    """

    mesh: Mesh
    fibres: dict[str, np.ndarray]
    springs: dict[str, tuple[np.ndarray, np.ndarray]]
    landmarks: dict[str, np.ndarray]
    geometry: KneeGeometry
    settings: KneeMeshSettings
    info: dict = field(default_factory=dict)


def _n(length: float, h: float, minimum: int = 1) -> int:
    return max(minimum, int(np.ceil(length / h - 1e-9)))


def _compact(nodes: np.ndarray, cells: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    used, inv = np.unique(cells, return_inverse=True)
    return nodes[used], inv.reshape(cells.shape)


def _voxel_tets(xs, ys, zs, inside) -> tuple[np.ndarray, np.ndarray]:
    """T4 mesh of the cells of a tensor grid whose centres satisfy ``inside(x, y, z)``."""
    blk = mapped_block(lambda S, T, R: np.stack([np.interp(S, np.linspace(0, 1, len(xs)), xs),
                                                 np.interp(T, np.linspace(0, 1, len(ys)), ys),
                                                 np.interp(R, np.linspace(0, 1, len(zs)), zs)], -1),
                       (len(xs) - 1, len(ys) - 1, len(zs) - 1), "bone")
    c = blk.nodes[blk.cells].mean(axis=1)
    keep = inside(c[:, 0], c[:, 1], c[:, 2])
    nodes, cells = _compact(blk.nodes, blk.cells[keep])
    return nodes, split_tets(cells, nodes)


def _axis(lo: float, hi: float, h: float) -> np.ndarray:
    return np.linspace(lo, hi, _n(hi - lo, h) + 1)


# ---- tibial cartilage: O-grid of the footprint -------------------------------------------------
def _ogrid_disk(n_core: int, n_ring: int, q: float = 0.45) -> tuple[np.ndarray, np.ndarray]:
    """Unit-disk quad mesh (points (n, 2), quads (m, 4) counter-clockwise), merged O-grid."""
    pts, quads = [], []

    def add(P):  # P (ni+1, nj+1, 2) structured, counter-clockwise in (i, j)
        ni, nj = P.shape[0] - 1, P.shape[1] - 1
        base = sum(len(p) for p in pts)
        pts.append(P.reshape(-1, 2))
        idx = lambda i, j: base + i * (nj + 1) + j  # noqa: E731
        i, j = np.meshgrid(np.arange(ni), np.arange(nj), indexing="ij")
        i, j = i.ravel(), j.ravel()
        q4 = np.stack([idx(i, j), idx(i + 1, j), idx(i + 1, j + 1), idx(i, j + 1)], -1)
        quads.append(q4)

    u = np.linspace(-q, q, n_core + 1)
    U, V = np.meshgrid(u, u, indexing="ij")
    bulge = 1.0 + 0.15 * (1.0 - (U / q) ** 2) * (1.0 - (V / q) ** 2) * 0  # straight core
    add(np.stack([U * bulge, V * bulge], -1))
    s = np.linspace(0.0, 1.0, n_core + 1)
    t = np.linspace(0.0, 1.0, n_ring + 1)
    corners = np.array([[q, -q], [q, q], [-q, q], [-q, -q]])
    for k in range(4):
        c0, c1 = corners[k], corners[(k + 1) % 4]
        th = np.radians(-45.0 + 90.0 * k) + s * np.pi / 2
        sq = c0[None, :] + s[:, None] * (c1 - c0)[None, :]
        arc = np.stack([np.cos(th), np.sin(th)], -1)
        P = (1.0 - t[None, :, None]) * sq[:, None, :] + t[None, :, None] * arc[:, None, :]  # (s, t, 2)
        add(P)
    P = np.concatenate(pts)
    Q = np.concatenate(quads)
    key = np.round(P / 1e-9).astype(np.int64)
    _, first, inv = np.unique(key, axis=0, return_index=True, return_inverse=True)
    P, Q = P[first], inv.ravel()[Q]
    a = P[Q]
    area = 0.5 * ((a[:, 1, 0] - a[:, 0, 0]) * (a[:, 3, 1] - a[:, 0, 1])
                  - (a[:, 3, 0] - a[:, 0, 0]) * (a[:, 1, 1] - a[:, 0, 1]))
    Q[area < 0] = Q[area < 0][:, ::-1]
    return P, Q


def _extrude(P: np.ndarray, Q: np.ndarray, z_bot, z_top, layers: int):
    """Hexahedra between z_bot(x, y) and z_top(x, y): nodes, cells, top and bottom quads, bottom nodes."""
    n2 = len(P)
    zb, zt = z_bot(P[:, 0], P[:, 1]), z_top(P[:, 0], P[:, 1])
    nodes = np.concatenate([np.column_stack([P, zb + (zt - zb) * (layer / layers)]) for layer in range(layers + 1)])
    cells = np.concatenate([np.column_stack([Q + layer * n2, Q + (layer + 1) * n2]) for layer in range(layers)])
    top = Q + layers * n2
    bottom = Q[:, ::-1]
    return nodes, cells, top, bottom, np.arange(n2)


def _tibial_cartilage(c: Compartment, h: float, layers: int):
    r_mean = 0.5 * (c.plateau_a + c.plateau_b)
    n_core = _n(0.9 * r_mean, h, 2)
    n_ring = _n(0.55 * r_mean, h, 2)
    P, Q = _ogrid_disk(n_core, n_ring)
    P = np.column_stack([c.cx + c.plateau_a * P[:, 0], c.centre_y + c.plateau_b * P[:, 1]])
    return _extrude(P, Q, lambda x, y: np.zeros_like(x), c.tibial_top, layers)


# ---- menisci --------------------------------------------------------------------------------------
_RIM = 0.97  # the meniscal rim, as a fraction of the footprint: inside the cartilage's edge


def _meniscus_arc(c: Compartment) -> tuple[float, float]:
    """Start and end angles (rad) of the meniscus, counter-clockwise, leaving the gap on the notch side."""
    notch = np.pi if c.side > 0 else 0.0  # the intercondylar side: -x for medial, +x for lateral
    half = np.radians(c.meniscus_gap) / 2
    return notch + half, notch + 2 * np.pi - half


def _meniscus_point(c: Compartment, S, T, R, rho_in: float, t_extra=None):
    th0, th1 = _meniscus_arc(c)
    th = th0 + S * (th1 - th0)
    rho = rho_in + T * (_RIM - rho_in)
    x = c.cx + c.plateau_a * rho * np.cos(th)
    y = c.centre_y + c.plateau_b * rho * np.sin(th)
    zb, zt = c.tibial_top(x, y), c.condyle_bottom(x, y)
    return np.stack([x, y, zb + R * (zt - zb)], -1), th


def _meniscus(c: Compartment, h: float, layers: int, spring_length: float):
    th0, th1 = _meniscus_arc(c)
    r_mean = 0.5 * (c.plateau_a + c.plateau_b)
    ns = _n((th1 - th0) * r_mean * (1 + c.meniscus_inner) / 2, h, 4)
    nt = _n((1.0 - c.meniscus_inner) * min(c.plateau_a, c.plateau_b), h, 2)
    blk = mapped_block(lambda S, T, R: _meniscus_point(c, S, T, R, c.meniscus_inner)[0], (ns, nt, layers), "meniscus")
    x = blk.nodes[blk.cells]  # (m, 8, 3); corners 0->1, 3->2, 4->5, 7->6 run along s (circumferential)
    fib = (x[:, 1] - x[:, 0]) + (x[:, 2] - x[:, 3]) + (x[:, 5] - x[:, 4]) + (x[:, 6] - x[:, 7])
    if np.any(np.einsum("ij,ij->i", fib, fib) <= 0):
        raise ValueError("meniscus fibres: a degenerate element")
    fib /= np.linalg.norm(fib, axis=1, keepdims=True)

    def ring(S, T, R):  # anchor ring outside the rim, at the rim's heights
        p, th = _meniscus_point(c, S, np.ones_like(T), R, c.meniscus_inner)
        d = np.stack([np.cos(th) / c.plateau_a, np.sin(th) / c.plateau_b, np.zeros_like(th)], -1)  # ellipse normal
        d /= np.linalg.norm(d, axis=-1, keepdims=True)
        return p + (spring_length + T)[..., None] * d

    anchor = mapped_block(ring, (ns, 1, layers), "meniscus_anchor")
    i, k = np.meshgrid(np.arange(ns + 1), np.arange(layers + 1), indexing="ij")
    rim = blk.node_index(i.ravel(), nt, k.ravel())
    anc = anchor.node_index(i.ravel(), 0, k.ravel())
    horns = np.concatenate([blk.node_index(0 * i.ravel() + e, j, k.ravel())
                            for e in (0, ns) for j in range(nt + 1)])
    return blk, fib, anchor, rim, anc, np.unique(horns)


# ---- femoral cartilage and femur ------------------------------------------------------------------
def _condyle_ranges(c: Compartment) -> tuple[float, float]:
    phi = np.arcsin(min(0.95, (c.plateau_b + 3.0) / c.condyle_sagittal))
    psi = np.arcsin(min(0.95, (c.plateau_a + 2.5) / c.condyle_frontal))
    return phi, psi


def _femoral_cartilage(c: Compartment, h: float, layers: int, extra_posterior: float = 0.0):
    phi, psi = _condyle_ranges(c)
    lo = -phi - extra_posterior  # posterior end (phi < 0 is posterior)
    ns = _n((phi - lo) * c.condyle_sagittal, h, 4)
    nt = _n(2 * psi * c.condyle_frontal, h, 4)
    r0 = c.condyle_frontal - c.femoral_cartilage

    def fn(S, T, R):
        return c.condyle_point(lo + (phi - lo) * S, -psi + 2 * psi * T, r0 + R * c.femoral_cartilage)

    return mapped_block(fn, (ns, nt, layers), "femoral_cartilage")


def _condyle_bone(c: Compartment, h: float, depth: float = 10.0):
    phi, psi = _condyle_ranges(c)
    phi, psi = 0.97 * phi, 0.97 * psi  # grid lines off the cartilage's, so no node coincides with it
    r1 = c.condyle_frontal - c.femoral_cartilage
    ns, nt, nr = _n(2 * phi * c.condyle_sagittal, h, 3), _n(2 * psi * c.condyle_frontal, h, 3), _n(depth, h, 1)
    blk = mapped_block(lambda S, T, R: c.condyle_point(-phi + 2 * phi * S, -psi + 2 * psi * T, r1 - depth * (1 - R)),
                       (ns, nt, nr), "condyle")
    return blk.nodes, split_tets(blk.cells, blk.nodes)


# ---- ligaments ------------------------------------------------------------------------------------
def _ligament(lig, geom: KneeGeometry, h: float):
    pt = np.asarray(lig.tibial, float)
    pf = geom.femur_point(lig.femoral)
    axis = pf - pt
    length = float(np.linalg.norm(axis))
    axis /= length
    w = np.asarray(lig.width_dir, float)
    w = w - w.dot(axis) * axis
    if np.linalg.norm(w) < 1e-6:
        raise ValueError(f"ligament '{lig.name}': width_dir is along the ligament")
    w /= np.linalg.norm(w)
    d = np.cross(axis, w)
    nw, nd, nl = _n(lig.width, h, 2), _n(lig.thickness, h, 2), _n(length, 1.25 * h, 6)

    def fn(S, T, R):
        return (pt + R[..., None] * (pf - pt) + ((S - 0.5) * lig.width)[..., None] * w
                + ((T - 0.5) * lig.thickness)[..., None] * d)

    blk = mapped_block(fn, (nw, nd, nl), lig.name)
    i, j = np.meshgrid(np.arange(nw + 1), np.arange(nd + 1), indexing="ij")
    tib = blk.node_index(i.ravel(), j.ravel(), 0)
    fem = blk.node_index(i.ravel(), j.ravel(), nl)
    return blk, tib, fem, length, axis


def _bone_interfaces(mesh: Mesh, geom: KneeGeometry) -> None:
    """Surfaces and sets that tie deformable bones: tibial plateau, tibia-fibula faces, distal tibia."""
    x = mesh.nodes
    tol = 1e-6
    w = geom.plateau_half_width

    def faces(part: str, name: str, keep) -> None:
        b = mesh.boundary_surface(part)
        sel = np.all(keep(x[b.facets]), axis=1)
        mesh.add_surface(b.subset(sel, name))

    faces("tibia", "tibia_plateau", lambda p: np.abs(p[..., 2]) < tol)
    faces("tibia", "tibia_fibular_facet", lambda p: np.abs(p[..., 0] + w) < tol)
    faces("fibula", "fibula_tibial_facet",
          lambda p: (np.abs(p[..., 0] + w) < tol) & (p[..., 2] > -geom.proximal_tibia_height - tol))
    mesh.add_surface(mesh.boundary_surface("tibia", "tibia_surface"))
    mesh.add_surface(mesh.boundary_surface("fibula", "fibula_surface"))
    tib = mesh.part_nodes("tibia")
    mesh.add_node_set("tibia_distal", tib[np.abs(x[tib, 2] + geom.truncation) < tol])


def build_knee_mesh(geom: KneeGeometry | None = None, settings: KneeMeshSettings | None = None) -> KneeMesh:
    """Mesh the parametric knee; see the module docstring for the parts, sets and surfaces."""
    geom = geom or KneeGeometry()
    st = settings or KneeMeshSettings()
    h = st.element_size
    asm = Assembly()
    fibres, springs, info = {}, {}, {"ligament_length_mm": {}}

    # femoral cartilage (both condyles, one part) and the femur
    fem_nodes, fem_cells, fem_off = [], [], 0
    extra = np.radians(geom.femoral_cartilage_extra_posterior_deg)
    blocks = [_femoral_cartilage(c, h, st.cartilage_layers, extra) for c in geom.compartments]
    n_acc = 0
    cells, nodes, outer, inner = [], [], [], []
    for b in blocks:
        nodes.append(b.nodes)
        cells.append(b.cells + n_acc)
        outer.append(b.sides["r1"] + n_acc)
        inner.append(np.unique(b.sides["r0"]) + n_acc)
        n_acc += len(b.nodes)
    off = asm.add_part("femoral_cartilage", np.concatenate(nodes), np.concatenate(cells))
    asm.add_surface("femoral_cartilage_articular", "femoral_cartilage", np.concatenate(outer), off)
    asm.add_node_set("femoral_cartilage_bone", np.concatenate(inner), off)

    for c in geom.compartments:
        bn, bc = _condyle_bone(c, st.bone_size / 2)
        fem_nodes.append(bn)
        fem_cells.append(bc + fem_off)
        fem_off += len(bn)
    # femoral shaft, built at full extension and rotated to the flexion angle
    sw = geom.shaft_width / 2
    zc = float(geom.flexion_axis_point[2])
    sn, sc = _voxel_tets(_axis(-sw, sw, st.bone_size), _axis(-sw, sw, st.bone_size),
                         _axis(zc + 8.0, geom.truncation, st.bone_size), lambda x, y, z: np.ones_like(x, bool))
    sn = geom.femur_point(sn + np.array([0.0, geom.knee_centre[1], 0.0]))
    fem_nodes.append(sn)
    fem_cells.append(sc + fem_off)
    # intercondylar block joining the condyles to the shaft
    e = geom.epicondyle_half_width - 8.0
    bn, bc = _voxel_tets(_axis(-e, e, st.bone_size), _axis(-12.0, 12.0, st.bone_size),
                         _axis(zc - 4.0, zc + 8.0, st.bone_size), lambda x, y, z: np.ones_like(x, bool))
    bn = geom.femur_point(bn + np.array([0.0, geom.knee_centre[1], 0.0]))
    fem_nodes.append(bn)
    fem_cells.append(bc + fem_off + len(sn))
    fn_all = np.concatenate(fem_nodes)
    asm.add_part("femur", fn_all, np.concatenate(fem_cells), "tetra")

    # tibial cartilage
    for c in geom.compartments:
        name = ("lateral", "medial")[c.side > 0]
        nodes, cells, top, bottom, bot_nodes = _tibial_cartilage(c, h, st.cartilage_layers)
        off = asm.add_part(f"{name}_tibial_cartilage", nodes, cells)
        asm.add_surface(f"{name}_tibial_cartilage_top", f"{name}_tibial_cartilage", top, off)
        asm.add_surface(f"{name}_tibial_cartilage_bottom", f"{name}_tibial_cartilage", bottom, off)
        asm.add_node_set("tibial_cartilage_bone", bot_nodes, off)

    # menisci and their anchor rings
    for c in geom.compartments:
        name = ("lateral", "medial")[c.side > 0]
        blk, fib, anchor, rim, anc, horns = _meniscus(c, h, st.meniscus_layers, geom.rim_spring_length)
        off = asm.add_part(f"{name}_meniscus", blk.nodes, blk.cells)
        asm.add_surface(f"{name}_meniscus_top", f"{name}_meniscus", blk.sides["r1"], off)
        asm.add_surface(f"{name}_meniscus_bottom", f"{name}_meniscus", blk.sides["r0"], off)
        asm.add_node_set(f"{name}_meniscus_horns", horns, off)
        asm.add_node_set("meniscal_horns", horns, off)
        fibres[f"{name}_meniscus"] = fib
        aoff = asm.add_part(f"{name}_meniscus_anchor", anchor.nodes, anchor.cells)
        springs[f"{name}_meniscus_rim"] = (rim + off, anc + aoff)

    # ligaments
    for lig in geom.ligaments:
        blk, tib, fem, length, axis = _ligament(lig, geom, st.ligament_size)
        off = asm.add_part(lig.name, blk.nodes, blk.cells)
        fibres[lig.name] = np.tile(axis, (len(blk.cells), 1))
        asm.add_node_set(f"{lig.name}_tibial_insertion", tib, off)
        asm.add_node_set(f"{lig.name}_femoral_insertion", fem, off)
        asm.add_node_set("ligament_tibial_insertions" if not lig.on_fibula else "ligament_fibular_insertions", tib, off)
        asm.add_node_set("ligament_femoral_insertions", fem, off)
        info["ligament_length_mm"][lig.name] = length

    # tibia and fibula
    w, d = geom.plateau_half_width, geom.plateau_ap / 2
    y0 = geom.knee_centre[1]
    ht = geom.proximal_tibia_height
    hb = st.bone_size

    def tibia_inside(x, y, z):
        prox = z > -ht
        shaft = (np.abs(x) < geom.shaft_width / 2) & (np.abs(y - y0) < geom.shaft_width / 2)
        return prox | shaft

    xs = np.unique(np.concatenate([_axis(-w, -geom.shaft_width / 2, hb),
                                   _axis(-geom.shaft_width / 2, geom.shaft_width / 2, hb),
                                   _axis(geom.shaft_width / 2, w, hb)]))
    ys = np.unique(np.concatenate([_axis(y0 - d, y0 - geom.shaft_width / 2, hb),
                                   _axis(y0 - geom.shaft_width / 2, y0 + geom.shaft_width / 2, hb),
                                   _axis(y0 + geom.shaft_width / 2, y0 + d, hb)]))
    zs = np.unique(np.concatenate([_axis(-geom.truncation, -ht, hb), _axis(-ht, 0.0, hb)]))
    tn, tc = _voxel_tets(xs, ys, zs, tibia_inside)
    asm.add_part("tibia", tn, tc, "tetra")
    fw = geom.fibula_width
    fx = -w
    fnodes, fcells = _voxel_tets(_axis(fx - fw, fx, fw / 3), _axis(y0 - d + 2.0, y0 - d + 2.0 + fw, fw / 3 + 0.1),
                                 _axis(-geom.truncation, -0.45 * ht, hb), lambda x, y, z: np.ones_like(x, bool))
    asm.add_part("fibula", fnodes, fcells, "tetra")

    mesh = asm.mesh()
    _bone_interfaces(mesh, geom)
    info["n_elements"] = {p: b.n_elements for p, b in mesh.blocks.items()}
    return KneeMesh(mesh, fibres, springs, geom.landmarks(), geom, st, info)
