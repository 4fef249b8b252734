"""The FEBio 4 export (``tiknee.io.febio_export``, ``tiknee.knee.febio``).

FEBio is not run here (CI has none). Instead each file is checked against the FEBio 4 format as
FEBio 4.11's reader defines it (the section and tag names its ``FEBioXML/*Section4`` parsers
accept, the type names its classes are registered under, their parameter names), every id a
file references is checked to exist, and the problems are checked by reading the file back:
a uniaxially loaded block whose answer under the file's material law has a closed form, the
meniscus law against FEBio's ``orthotropic elastic`` stress formula, the knee's loads, moduli
and fibres against the scenario.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET

import numpy as np
import pytest
from scipy.optimize import fsolve

from tiknee.io.febio_export import FebioExportError, LoadProgram, write_febio
from tiknee.materials import NeoHookean, TransverselyIsotropic
from tiknee.mesh import box_hex
from tiknee.solver import FixedDofs, LoadStep, Model, RigidBody, Solver, Springs

# FEBio 4.11's vocabulary (FEBioXML/FEBioImport.cpp's version-4 section map; FEBioMeshSection4,
# FEBioMeshDomainsSection4, FEBioMeshDataSection4, FEBioRigidSection4, FEBioContactSection4,
# FEBioDiscreteSection, FEBioLoadsSection3, FEBioBoundarySection3; FEBioMechModule.cpp's
# registered class names and each class' ADD_PARAMETER names)
SECTIONS = {"Module", "Control", "Globals", "Material", "Mesh", "MeshDomains", "MeshData", "Boundary", "Loads",
            "Contact", "Discrete", "Constraints", "Rigid", "LoadData", "Output", "Step", "Initial", "Include"}
CHILDREN = {
    "Mesh": {"Nodes", "Elements", "NodeSet", "Surface", "Edge", "ElementSet", "PartList", "SurfacePair",
             "DiscreteSet"},
    "MeshDomains": {"SolidDomain", "ShellDomain", "BeamDomain"},
    "MeshData": {"NodeData", "SurfaceData", "ElementData"},
    "Boundary": {"bc"},
    "Loads": {"nodal_load", "surface_load", "edge_load", "body_load"},
    "Contact": {"contact"},
    "Rigid": {"rigid_bc", "rigid_ic", "rigid_load", "rigid_connector"},
    "Discrete": {"spring", "rigid_axial_force", "discrete_material", "discrete"},
    "LoadData": {"load_controller"},
    "Output": {"logfile", "plotfile"},
}
ELEMENT_NODES = {"hex8": 8, "tet4": 4}
FACET_NODES = {"quad4": 4, "tri3": 3}
TYPES = {
    "material": {"neo-Hookean", "Mooney-Rivlin", "isotropic elastic", "orthotropic elastic", "rigid body"},
    "bc": {"zero displacement", "prescribed displacement", "rigid"},
    "nodal_load": {"nodal_force"},
    "contact": {"sliding-elastic", "tied-elastic"},
    "rigid_bc": {"rigid_fixed"},
    "rigid_load": {"rigid_force", "rigid_moment"},
    "discrete_material": {"linear spring", "tension-only linear spring"},
    "load_controller": {"loadcurve"},
}
PARAMETERS = {
    "neo-Hookean": {"density", "E", "v"},
    "Mooney-Rivlin": {"density", "c1", "c2", "k", "pressure_model"},
    "isotropic elastic": {"density", "E", "v"},
    "orthotropic elastic": {"density", "E1", "E2", "E3", "G12", "G23", "G31", "v12", "v23", "v31", "mat_axis"},
    "rigid body": {"density", "E", "v", "center_of_mass"},
    "zero displacement": {"x_dof", "y_dof", "z_dof"},
    "rigid": {"rb", "clamp_shells"},
    "nodal_force": {"value", "shell_bottom"},
    "sliding-elastic": {"laugon", "tolerance", "gaptol", "penalty", "auto_penalty", "update_penalty", "two_pass",
                        "knmult", "search_tol", "symmetric_stiffness", "search_radius", "seg_up", "tension", "minaug",
                        "maxaug", "node_reloc", "fric_coeff", "smooth_aug", "flip_primary", "flip_secondary",
                        "offset"},
    "tied-elastic": {"laugon", "tolerance", "gaptol", "penalty", "auto_penalty", "update_penalty", "two_pass",
                     "knmult", "search_tol", "symmetric_stiffness", "search_radius", "minaug", "maxaug"},
    "rigid_fixed": {"rb", "Rx_dof", "Ry_dof", "Rz_dof", "Ru_dof", "Rv_dof", "Rw_dof"},
    "rigid_force": {"rb", "dof", "value", "load_type", "relative"},
    "rigid_moment": {"rb", "dof", "value", "load_type", "relative"},
    "linear spring": {"E"},
    "tension-only linear spring": {"E"},
    "loadcurve": {"interpolate", "extend", "points"},
}
PLOT_VARIABLES = {"displacement", "stress", "strain energy density", "contact pressure", "contact gap",
                  "contact force", "rigid force", "rigid torque", "reaction forces", "velocity", "relative volume",
                  "Lagrange strain", "fiber vector", "contact traction", "element strain energy"}
CONTROL = {"analysis", "time_steps", "step_size", "plot_zero_state", "plot_range", "plot_level", "output_level",
           "plot_stride", "output_stride", "adaptor_re_solve", "time_stepper", "solver"}
TIME_STEPPER = {"max_retries", "opt_iter", "dtmin", "dtmax", "aggressiveness", "cutback", "dtforce"}


def _ints(text: str) -> np.ndarray:
    return np.array([int(v) for v in text.split(",")], dtype=np.int64)


def _floats(text: str) -> np.ndarray:
    return np.array([float(v) for v in text.split(",")])


def validate(path) -> dict:
    """Check a .feb file against FEBio 4's format and its own references; returns what it holds."""
    root = ET.parse(path).getroot()
    assert root.tag == "febio_spec" and root.get("version") == "4.0"
    assert {c.tag for c in root} <= SECTIONS, {c.tag for c in root} - SECTIONS
    assert root.find("Module").get("type") == "solid"
    for sec, allowed in CHILDREN.items():
        for s in root.findall(sec):
            assert {c.tag for c in s} <= allowed, (sec, {c.tag for c in s} - allowed)
    for var in root.iter("var"):
        assert var.get("type") in PLOT_VARIABLES, var.get("type")  # FEBio stops at an unknown one
    control = root.find("Control")
    assert {c.tag for c in control} <= CONTROL
    assert {c.tag for c in control.find("time_stepper")} <= TIME_STEPPER
    for tag, types in TYPES.items():
        for e in root.iter(tag):
            assert e.get("type") in types, (tag, e.get("type"))
            params = PARAMETERS.get(e.get("type"))
            if params is not None:
                assert {c.tag for c in e} <= params, (e.get("type"), {c.tag for c in e} - params)
    mesh = root.find("Mesh")
    node_ids = [int(n.get("id")) for n in mesh.find("Nodes")]
    n_nodes = len(node_ids)
    assert node_ids == list(range(1, n_nodes + 1))
    nodes = np.array([_floats(n.text) for n in mesh.find("Nodes")])

    def check_nodes(ids, where):
        assert ids.min() >= 1 and ids.max() <= n_nodes, where

    parts, elem_ids = {}, []
    for el in mesh.findall("Elements"):
        k = ELEMENT_NODES[el.get("type")]
        conn = np.array([_ints(e.text) for e in el])
        assert conn.shape[1] == k
        check_nodes(conn, el.get("name"))
        elem_ids += [int(e.get("id")) for e in el]
        parts[el.get("name")] = (el.get("type"), conn - 1)
    assert elem_ids == list(range(1, len(elem_ids) + 1))
    node_sets = {s.get("name"): _ints(s.text) - 1 for s in mesh.findall("NodeSet")}
    for name, ids in node_sets.items():
        check_nodes(ids + 1, name)
    surfaces = {}
    for s in mesh.findall("Surface"):
        facets = [_ints(f.text) for f in s]
        assert all(len(f) == FACET_NODES[c.tag] for f, c in zip(facets, s))
        assert facets, f"surface {s.get('name')} names no facets"
        check_nodes(np.concatenate(facets), s.get("name"))
        surfaces[s.get("name")] = facets
    pairs = {}
    for p in mesh.findall("SurfacePair"):
        pairs[p.get("name")] = (p.find("primary").text, p.find("secondary").text)
        assert set(pairs[p.get("name")]) <= set(surfaces)
    dsets = {}
    for d in mesh.findall("DiscreteSet"):
        dsets[d.get("name")] = np.array([_ints(e.text) for e in d]) - 1
        check_nodes(dsets[d.get("name")] + 1, d.get("name"))
    materials = {m.get("name"): m for m in root.find("Material")}
    assert [int(m.get("id")) for m in root.find("Material")] == list(range(1, len(materials) + 1))
    rigid = {n for n, m in materials.items() if m.get("type") == "rigid body"}
    domains = {d.get("name"): d.get("mat") for d in root.find("MeshDomains")}
    assert set(domains) == set(parts) and set(domains.values()) <= set(materials)
    for data in root.iter("ElementData"):
        assert data.get("elem_set") in parts
        lids = [int(e.get("lid")) for e in data]
        assert sorted(lids) == list(range(1, len(parts[data.get("elem_set")][1]) + 1))
    for bc in root.iter("bc"):
        assert bc.get("node_set") in node_sets
        if bc.get("type") == "rigid":
            assert bc.find("rb").text in rigid
    for load in root.iter("nodal_load"):
        assert load.get("node_set") in node_sets
    for c in root.iter("contact"):
        assert c.get("surface_pair") in pairs
    for e in list(root.iter("rigid_bc")) + list(root.iter("rigid_load")):
        assert e.find("rb").text in rigid
    n_dmat = len(root.findall("Discrete/discrete_material"))
    for d in root.iter("discrete"):
        assert 1 <= int(d.get("dmat")) <= n_dmat and d.get("discrete_set") in dsets
    curves = {}
    for k, lc in enumerate(root.find("LoadData"), start=1):
        assert int(lc.get("id")) == k
        pts = np.array([_floats(p.text) for p in lc.find("points")])
        assert np.all(np.diff(pts[:, 0]) > 0)
        curves[k] = pts
    for e in root.iter():
        if e.get("lc") is not None:
            assert int(e.get("lc")) in curves, (e.tag, e.get("lc"))
    return {"root": root, "nodes": nodes, "parts": parts, "node_sets": node_sets, "surfaces": surfaces,
            "pairs": pairs, "discrete_sets": dsets, "materials": materials, "domains": domains, "curves": curves}


def at(feb: dict, element: ET.Element, t: float) -> np.ndarray:
    """The value of a parameter element at time t (its text times its load curve there)."""
    value = _floats(element.text)
    lc = element.get("lc")
    if lc is None:
        return value
    pts = feb["curves"][int(lc)]
    return value * np.interp(t, pts[:, 0], pts[:, 1])


# ------------------------------------------------------------------------- the block


def _block():
    mesh = box_hex((2, 2, 4), (2.0, 2.0, 4.0), part="block")
    corner = np.flatnonzero(np.all(mesh.nodes == 0.0, axis=1))
    edge = np.flatnonzero((mesh.nodes[:, 0] == 0.0) & (mesh.nodes[:, 2] == 0.0))
    fixed = [FixedDofs("zmin", (2,)), FixedDofs(corner, (0, 1)), FixedDofs(edge, (0,))]
    return mesh, fixed


def _uniaxial(stress_of, force: float, area0: float) -> tuple[float, float]:
    """(axial, lateral) stretch of a homogeneous uniaxial state: lateral stress 0, axial stress
    times the deformed area = force; stress_of(la, lt) -> (axial, lateral) Cauchy stress."""
    def eqs(x):
        la, lt = x
        sa, sl = stress_of(la, lt)
        return [sa * lt * lt * area0 - force, sl]
    return tuple(fsolve(eqs, [1.01, 0.997], xtol=1e-14))


def _abaqus_stress(c1: float, k: float):
    """Mooney-Rivlin (c2 = 0) with U = k/2 (J - 1)^2: sigma = 2 c1 / J dev(bbar) + k (J - 1) I."""
    def stress(la, lt):
        J = la * lt * lt
        b = np.array([la * la, lt * lt]) * J ** (-2.0 / 3.0)
        tr = b[0] + 2 * b[1]
        return tuple(2 * c1 / J * (b - tr / 3.0) + k * (J - 1.0))
    return stress


def _febio_neo_hookean_stress(E: float, v: float):
    """FEBio's neo-Hookean: sigma = mu/J (b - I) + lambda ln J / J I."""
    mu, lam = E / (2 * (1 + v)), E * v / ((1 + v) * (1 - 2 * v))

    def stress(la, lt):
        J = la * lt * lt
        return tuple(mu / J * (np.array([la * la, lt * lt]) - 1.0) + lam * np.log(J) / J)
    return stress


@pytest.fixture(scope="module")
def block_solution():
    """tiknee's own solve of the block: 0.8 N on the top, the axial stretch of its elements."""
    mesh, fixed = _block()
    model = Model.from_mesh(mesh, {"block": NeoHookean(E=10.0, nu=0.3, density=1e-9)}, fixed=fixed)
    control = model.control().add_traction(mesh.surfaces["zmax"], mesh.nodes, np.array([0.0, 0.0, 0.2]))
    res = Solver(model).solve_step(LoadStep("pull", control, tol_force=1e-9, tol_disp=1e-11, ramp_steps=50))
    top = mesh.node_sets["zmax"]
    return {"mesh": mesh, "fixed": fixed, "node_force": control.node_force.copy(),
            "stretch": 1.0 + res.u[top, 2].mean() / 4.0, "lateral": np.ptp(mesh.nodes[top, 0] + res.u[top, 0]) / 2.0}


@pytest.mark.parametrize("isotropic", ["abaqus", "neo-Hookean"])
def test_block_file_reads_back_to_its_closed_form(tmp_path, block_solution, isotropic):
    """The file of the block, read back: the same nodes, cells, supports and 0.8 N; the closed form
    of the file's law under that load. With the default mapping (Abaqus' neo-Hookean as FEBio's
    Mooney-Rivlin with the Abaqus pressure) it is tiknee's own answer to the solve's tolerance
    (1e-9 N on 0.8 N); with FEBio's neo-Hookean it differs at second order in the 2 % strain."""
    mesh, fixed = block_solution["mesh"], block_solution["fixed"]
    material = NeoHookean(E=10.0, nu=0.3, density=1e-9)
    program = LoadProgram(times=[1.0], node_force=block_solution["node_force"][None])
    path = tmp_path / "block.feb"
    write_febio(path, mesh, {"block": material}, program, fixed=fixed, isotropic=isotropic)
    feb = validate(path)
    np.testing.assert_array_equal(feb["nodes"], mesh.nodes)  # written with 17 digits: bit for bit
    np.testing.assert_array_equal(feb["parts"]["block"][1], mesh.blocks["block"].conn)
    fixed_read = {}
    for bc in feb["root"].iter("bc"):
        dofs = tuple(k for k, tag in enumerate(("x_dof", "y_dof", "z_dof")) if bc.find(tag).text == "1")
        fixed_read[dofs] = sorted(feb["node_sets"][bc.get("node_set")].tolist())
    assert fixed_read == {tuple(f.dofs): sorted(np.atleast_1d(mesh.node_sets[f.nodes] if isinstance(f.nodes, str)
                                                              else f.nodes).tolist()) for f in fixed}
    force = np.zeros_like(mesh.nodes)
    for load in feb["root"].iter("nodal_load"):
        force[feb["node_sets"][load.get("node_set")]] += at(feb, load.find("value"), 1.0)
    np.testing.assert_allclose(force, block_solution["node_force"], rtol=1e-15, atol=1e-17)
    m = feb["materials"]["block"]
    if isotropic == "abaqus":
        assert m.get("type") == "Mooney-Rivlin" and m.find("pressure_model").text == "Abaqus"
        stress = _abaqus_stress(float(m.find("c1").text), float(m.find("k").text))
    else:
        stress = _febio_neo_hookean_stress(float(m.find("E").text), float(m.find("v").text))
    la, lt = _uniaxial(stress, float(force[:, 2].sum()), 4.0)
    strain = block_solution["stretch"] - 1.0
    assert 0.015 < strain < 0.025
    if isotropic == "abaqus":
        assert la == pytest.approx(block_solution["stretch"], rel=1e-8)
        assert lt == pytest.approx(block_solution["lateral"], rel=1e-8)
    else:
        diff = abs(la - block_solution["stretch"])
        assert 1e-6 < diff < 0.05 * strain  # the laws part at second order in the strain


def test_orthotropic_elastic_is_the_transversely_isotropic_law(tmp_path):
    """FEBio's orthotropic elastic stress (FEOrthoElastic::Stress, written out below from its
    formula) with the parameters and axis the file gives equals tiknee's law at a finite strain."""
    mesh = box_hex((1, 1, 1), (1.0, 1.0, 1.0), part="m")
    mat = TransverselyIsotropic(density=1e-9)
    fibre = np.array([[0.6, 0.8, 0.0]])
    path = tmp_path / "m.feb"
    write_febio(path, mesh, {"m": mat}, LoadProgram(times=[1.0]), fibres={"m": fibre},
                fixed=[FixedDofs("zmin")])
    feb = validate(path)
    m = feb["materials"]["m"]
    p = {c.tag: float(c.text) for c in m if c.tag != "density"}
    e = feb["root"].find("MeshData/ElementData/elem")
    a, d = _floats(e.find("a").text), _floats(e.find("d").text)
    e1 = a / np.linalg.norm(a)
    e2 = d - d.dot(e1) * e1
    e2 /= np.linalg.norm(e2)
    Q = np.stack([e1, e2, np.cross(e1, e2)], axis=1)
    F = np.array([[1.1, 0.05, -0.03], [0.02, 0.93, 0.04], [-0.01, 0.06, 1.05]])
    J = np.linalg.det(F)
    C, b = F.T @ F, F @ F.T
    mu = [p["G12"] + p["G31"] - p["G23"], p["G12"] - p["G31"] + p["G23"], -p["G12"] + p["G31"] + p["G23"]]
    S = np.array([[1 / p["E1"], -p["v12"] / p["E1"], -p["v31"] / p["E3"]],
                  [-p["v12"] / p["E1"], 1 / p["E2"], -p["v23"] / p["E2"]],
                  [-p["v31"] / p["E3"], -p["v23"] / p["E2"], 1 / p["E3"]]])
    lam = np.linalg.inv(S) - 2 * np.diag(mu)
    K, A = [], []
    for i in range(3):
        a0 = Q[:, i]
        K.append(a0 @ C @ a0)
        ai = F @ a0 / np.sqrt(K[i])
        A.append(np.outer(ai, ai))
    sigma = np.zeros((3, 3))
    for i in range(3):
        AB = A[i] @ (b - np.eye(3))
        sigma += 0.5 * (AB + AB.T) * 2 * mu[i] * K[i]
        for j in range(3):
            sigma += lam[i, j] * ((K[i] - 1) * K[j] * A[j] + (K[j] - 1) * K[i] * A[i]) / 2
    sigma /= 2 * J
    ours = mat.pk1_np(F, fibre[0] / np.linalg.norm(fibre[0])) @ F.T / J
    np.testing.assert_allclose(sigma, ours, rtol=1e-12, atol=1e-12 * np.abs(ours).max())


def test_unexportable_items_are_refused_by_name(tmp_path):
    mesh, fixed = _block()
    mat = {"block": NeoHookean(E=10.0, nu=0.3, density=1e-9)}
    prog = LoadProgram(times=[1.0])
    with pytest.raises(FebioExportError, match="RigidBody 'ref' has no part"):
        write_febio(tmp_path / "a.feb", mesh, mat, prog, bodies=[RigidBody("ref", nodes="zmax")])
    with pytest.raises(FebioExportError, match="Springs 'ground'.*ground"):
        write_febio(tmp_path / "b.feb", mesh, mat, prog, springs=[Springs("ground", np.array([0]), 1.0)])
    with pytest.raises(FebioExportError, match=r"parts \['block'\] have no material"):
        write_febio(tmp_path / "c.feb", mesh, {}, prog)
    with pytest.raises(FebioExportError, match="increasing times"):
        LoadProgram(times=[1.0, 0.5])
    assert not any(tmp_path.iterdir())  # nothing half-written


# ------------------------------------------------------------------------- the knee


@pytest.fixture(scope="module")
def knee_file(tmp_path_factory):
    from tiknee.knee.febio import export_knee_febio
    from tiknee.knee.scenario import SweepScenario

    scenario = SweepScenario(element_size=3.0, moments_nm=(0.0, 5.0, 10.0, -5.0, -10.0), load_offset_ml=2.0)
    path = tmp_path_factory.mktemp("knee") / "knee.feb"
    done = export_knee_febio(scenario, path)
    return scenario, done, validate(path)


def test_knee_file_holds_the_knee_mesh(knee_file):
    from tiknee.knee.model import TIBIA_PARTS

    scenario, done, feb = knee_file
    mesh = done["mesh"]
    np.testing.assert_array_equal(feb["nodes"], mesh.nodes)
    assert list(feb["parts"]) == list(mesh.blocks)
    for part, block in mesh.blocks.items():
        np.testing.assert_array_equal(feb["parts"][part][1], block.conn)
    rigid = {p for p, m in feb["domains"].items() if feb["materials"][m].get("type") == "rigid body"}
    assert rigid == {"femur", *TIBIA_PARTS}
    assert feb["domains"]["fibula"] == feb["domains"]["tibia"] == "tibia"  # one rigid body
    com = _floats(feb["materials"]["tibia"].find("center_of_mass").text)
    from tiknee.geometry.knee_mesh import build_knee_mesh
    km = build_knee_mesh(scenario.geometry, scenario.mesh_settings())
    np.testing.assert_array_equal(com, km.geometry.knee_centre)
    # the horns and insertions follow the tibia: all in its rigid node set
    attached = set(feb["node_sets"]["tibia_attached"].tolist())
    for name in ("meniscal_horns", "ligament_tibial_insertions", "tibial_cartilage_bone"):
        assert set(mesh.node_sets[name].tolist()) <= attached, name
    # the rim springs: tension-only, the stiffness per spring of the geometry's total
    for name, (a, b) in km.springs.items():
        np.testing.assert_array_equal(feb["discrete_sets"][name], np.column_stack([a, b]))
        m = next(d for d in feb["root"].iter("discrete_material") if d.get("name") == name)
        assert m.get("type") == "tension-only linear spring"
        assert float(m.find("E").text) == pytest.approx(km.geometry.meniscus_rim_spring / len(a), rel=1e-15)
    # the menisci's fibre axes
    for side in ("medial", "lateral"):
        data = next(d for d in feb["root"].iter("ElementData") if d.get("elem_set") == f"{side}_meniscus")
        a = np.array([_floats(e.find("a").text) for e in data])
        f = km.fibres[f"{side}_meniscus"]
        np.testing.assert_allclose(a, f / np.linalg.norm(f, axis=1)[:, None], rtol=0, atol=1e-15)
    # the contact pairs: their primary surfaces are the slave surfaces of the solver's passes
    n_top = sum(mesh.surfaces[s].n_facets for s in ("medial_tibial_cartilage_top", "lateral_tibial_cartilage_top",
                                                    "medial_meniscus_top", "lateral_meniscus_top"))
    assert len(feb["surfaces"][feb["pairs"]["femur"][0]]) == n_top
    assert feb["pairs"]["femur"][1] == "femoral_cartilage_articular"


def test_knee_file_holds_the_sweeps_loads_and_moduli(knee_file):
    from tiknee.conventions import MEDIAL_AXIS, PROXIMAL_AXIS, varus_moment_vector
    from tiknee.knee.scenario import LIGAMENTS
    from tiknee.materials import c10_d1_from_e_nu

    scenario, done, feb = knee_file
    root = feb["root"]
    assert done["state_times"] == [1.0, 2.0, 3.0, 5.0, 6.0]  # t = 4 returns to 0 N m before valgus
    loads = {ld.find("dof").text: ld for ld in root.iter("rigid_load") if ld.find("rb").text == "tibia"}
    force = scenario.axial_n * PROXIMAL_AXIS
    for t, m in zip(done["state_times"], scenario.moments_nm):
        f = np.array([at(feb, loads[d].find("value"), t)[0] if d in loads else 0.0 for d in ("Rx", "Ry", "Rz")])
        np.testing.assert_allclose(f, force, atol=1e-12)
        expected = varus_moment_vector(m * 1000.0) + np.cross(scenario.load_offset_ml * MEDIAL_AXIS, force)
        expected[0] = 0.0  # the flexion rotation is held (rigid_fixed Ru), so no moment about x is written
        mom = np.array([at(feb, loads[d].find("value"), t)[0] if d in loads else 0.0 for d in ("Ru", "Rv", "Rw")])
        np.testing.assert_allclose(mom, expected, atol=1e-9)
        for name in LIGAMENTS:
            law = feb["materials"][name]
            E = scenario.model.materials.ligament(name, m, scenario.model.tuned_ligaments).E
            c10, d1 = c10_d1_from_e_nu(E, scenario.model.materials.ligament_nu)
            assert at(feb, law.find("c1"), t)[0] == pytest.approx(c10, rel=1e-14)
            assert at(feb, law.find("k"), t)[0] == pytest.approx(2.0 / d1, rel=1e-14)
    fix = {b.find("rb").text: [b.find(f"{d}_dof").text for d in ("Rx", "Ry", "Rz", "Ru", "Rv", "Rw")]
           for b in root.iter("rigid_bc")}
    assert fix == {"femur": ["1"] * 6, "tibia": ["0", "0", "0", "1", "0", "0"]}
    # every state time is a must point (a point of the dtmax curve), so FEBio plots each state
    must = feb["curves"][int(root.find("Control/time_stepper/dtmax").get("lc"))][:, 0]
    assert set(done["state_times"]) <= set(must.tolist())


def test_the_command_writes_a_valid_file_and_prints_the_state_times(tmp_path, capsys):
    from tiknee.cli import main

    path = tmp_path / "knee.feb"
    assert main(["export", "--febio", str(path), "--element-size", "3", "--febio-law", "neo-Hookean"]) == 0
    printed = capsys.readouterr().out
    assert "states at t = 1 (+0 N m), 2 (+1 N m)" in printed and "18 (-1 N m)" in printed
    feb = validate(path)
    assert feb["materials"]["mcl"].get("type") == "neo-Hookean"
    assert not (tmp_path / "knee.feb.part").exists()
