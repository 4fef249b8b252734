"""The Mootanah 2014 knee as a solver model: materials, bodies, ties, contacts, springs, loads, outputs.

Interactions (the paper's Figure 6 and "Boundary conditions"):

* cartilage-bone and ligament-bone attachments: with rigid bones (the default) the attached
  nodes are slaved to the bone's rigid body, which is the tie to a rigid surface; tibia, fibula
  and the meniscal anchor rings form one rigid body (tibia-fibula tied). With deformable bones
  (``KneeModelSettings.rigid_bones = False``) the tibial cartilage and the fibula are tied to
  the tibia by dual mortar, the insertions, horns and anchor rings by node ties;
* frictionless sliding contact, the tibial cartilage articular surfaces (slave) against the
  femoral cartilage and against the underside of the meniscus, and the top of each meniscus
  (slave) against the femoral cartilage; the edges of each meniscus' underside are also slaves
  against the tibial cartilage (``KneeModelSettings.meniscus_two_pass``);
* meniscal horns fixed to the tibial plateau: with rigid bones their end-face nodes follow the
  tibia across the tibial axis and slide freely along it (``KneeModelSettings.horns_slide``), so
  that the horns anchor the menisci's hoop tension and the femur's push on them reaches the tibia
  through the tibial cartilage, as the menisci's does; fully slaved, the end faces (which span
  the meniscus' height, up to the femoral cartilage) took 110 of the 374 N at 0 N m straight
  into the bone;
* the peripheral rim of each meniscus on tension-only springs to an anchor ring on the tibia
  (:attr:`tiknee.geometry.knee.KneeGeometry.meniscus_rim_spring`).

Boundary conditions and loads: the femur is fixed in 6 DOF; the tibia's reference node sits at
the knee centre, free in 5 DOF with the rotation about the flexion (x) axis held, so the
flexion stays at the modelled 20 degrees. The axial load (374 N) acts along the tibial axis
through the knee centre, pressing the tibia onto the femur, and the frontal moment is
:func:`tiknee.conventions.varus_moment_vector`. Loads are fixed in direction (the tibial axis
of the reference pose); the tibia turns by a few degrees under the largest moments.
"""

from __future__ import annotations


import numpy as np

from ..conventions import MEDIAL_AXIS, NM_TO_NMM, PROXIMAL_AXIS, varus_moment_vector
from ..geometry.grood_suntay import FemurLandmarks, TibiaLandmarks, joint_kinematics, rigid_motion
from ..geometry.knee_mesh import KneeMesh
from ..solver import ContactPair, Model, RigidBody, Springs, Tie
from . import materials as mats
from .scenario import LIGAMENTS, KneeModelSettings

TIBIA_PARTS = ("tibia", "fibula", "medial_meniscus_anchor", "lateral_meniscus_anchor")


TIBIAL_TOPS = ("medial_tibial_cartilage_top", "lateral_tibial_cartilage_top")
MENISCUS_TOPS = ("medial_meniscus_top", "lateral_meniscus_top")
MENISCUS_BOTTOMS = ("medial_meniscus_bottom", "lateral_meniscus_bottom")

CONTACTS = (
    # name, slave surfaces, master surfaces. One pass per master surface, both compartments
    # together: a pass costs mostly its kernel launches, so few large passes beat many small ones.
    ("femur", TIBIAL_TOPS + MENISCUS_TOPS, ("femoral_cartilage_articular",)),
    ("tibia_meniscus", TIBIAL_TOPS, MENISCUS_BOTTOMS),
)

OUTPUT_PASSES = (
    # reported pass: (solver pass, its slave surfaces, master surfaces, slaves are tibial cartilage
    # and count toward the compartment forces)
    ("tibia_femur", "femur", TIBIAL_TOPS, ("femoral_cartilage_articular",), True),
    ("tibia_meniscus", "tibia_meniscus", TIBIAL_TOPS, MENISCUS_BOTTOMS, True),
    ("meniscus_femur", "femur", MENISCUS_TOPS, ("femoral_cartilage_articular",), False),
    # only with KneeModelSettings.meniscus_two_pass: the edge nodes of the meniscus' inferior
    # surface against the tibial cartilage (their reactions are already in "tibia_meniscus")
    ("meniscus_tibia", "tibia_meniscus:reverse", MENISCUS_BOTTOMS, TIBIAL_TOPS, False),
)


def model_inputs(km: KneeMesh, st: KneeModelSettings) -> dict:
    """The keyword arguments of :meth:`Model.from_mesh` that make the knee of ``km`` (materials,
    fibres, bodies, springs, contacts, ties, time-step and element settings); Taichi-free, so an
    exporter (:mod:`tiknee.knee.febio`) describes the very model the solver builds. With
    deformable bones it adds the ``tibial_attachments`` node set to ``km.mesh``."""
    mesh = km.mesh
    tissue = st.materials
    unknown = sorted(set(LIGAMENTS) - set(tissue.ligament_moduli))
    if unknown:
        raise KeyError(f"KneeModelSettings.materials.ligament_moduli lacks ligaments {unknown}")
    materials = {"femoral_cartilage": tissue.cartilage()}
    for side in ("medial", "lateral"):
        materials[f"{side}_tibial_cartilage"] = tissue.tibial_cartilage(side)
        materials[f"{side}_meniscus"] = tissue.meniscus(side)
    materials.update({name: tissue.stiffest_ligament(name) for name in LIGAMENTS})
    sets = mesh.node_sets
    knee_centre = km.geometry.knee_centre
    anchors = np.concatenate([mesh.part_nodes(p) for p in TIBIA_PARTS[2:]])  # the anchor rings' nodes
    fem_nodes = np.concatenate([sets["femoral_cartilage_bone"], sets["ligament_femoral_insertions"]])
    bodies = [RigidBody("femur", part="femur", nodes=fem_nodes, fixed_dofs=(0, 1, 2, 3, 4, 5),
                        density=tissue.bone_density)]
    ties = []
    if st.rigid_bones:
        tib_nodes = [sets["tibial_cartilage_bone"], sets["ligament_tibial_insertions"],
                     sets["ligament_fibular_insertions"]]
        slid = None
        if st.horns_slide:
            slid = sets["meniscal_horns"]
        else:
            tib_nodes.append(sets["meniscal_horns"])
        bodies.append(RigidBody("tibia", part=TIBIA_PARTS, nodes=np.concatenate(tib_nodes),
                                ref_point=tuple(knee_centre), fixed_dofs=(3,), density=st.tibia_density,
                                slide_nodes=slid, slide_axis=tuple(PROXIMAL_AXIS)))
    else:
        materials.update({p: tissue.bone() for p in TIBIA_PARTS})
        # The anchor rings stand for the rim springs' far ends only. Their nodes follow the tibial
        # surface through node ties, which pass translations and forces but not the moment of a
        # force about a tie point up to 11 mm away; as stiff bone the tied rings strained under
        # the bone's rotation and their offset forces took 5.6 N m of a 15 N m varus moment out of
        # the balance (the femur received 8.1 N m). A negligible stiffness leaves them the spring
        # ends they are meant to be.
        materials.update({p: mats.ANCHOR_PLACEHOLDER for p in TIBIA_PARTS[2:]})
        # the LCL's fibular insertion follows the tibia next to it: a node tie to the fibula would
        # chain onto the fibula-tibia tie (not supported); the tied fibula barely moves relative to it
        mesh.add_node_set("tibial_attachments", np.concatenate(
            [sets["ligament_tibial_insertions"], sets["ligament_fibular_insertions"], sets["meniscal_horns"],
             anchors]), replace=True)
        ties = [Tie("medial_cartilage_tibia", "medial_tibial_cartilage_bottom", "tibia_plateau"),
                Tie("lateral_cartilage_tibia", "lateral_tibial_cartilage_bottom", "tibia_plateau"),
                Tie("fibula_tibia", "fibula_tibial_facet", "tibia_fibular_facet"),
                Tie("tibial_attachments", "tibial_attachments", "tibia_surface", tolerance=15.0, method="node")]
        bodies.append(RigidBody("tibia", nodes="tibia_distal", ref_point=tuple(knee_centre), fixed_dofs=(3,)))
    k_total = km.geometry.meniscus_rim_spring
    springs = [Springs(name, nodes_a=a, nodes_b=b, stiffness=k_total / len(a), tension_only=True)
               for name, (a, b) in km.springs.items()]
    contacts = [ContactPair(name, slave, master, multiplier_step=st.contact_multiplier_step,
                             penalty=st.contact_penalty,
                             damping=st.contact_damping, extension=st.contact_extension,
                             two_pass="boundary" if st.meniscus_two_pass and name == "tibia_meniscus" else False)
                for name, slave, master in CONTACTS]
    extra = {} if st.soft_formulation == "h8" else {
        "formulations": {p: "h8r" for p in materials if mesh.blocks[p].cell_type == "hexahedron"}}
    return {"materials": materials, "fibres": km.fibres, "bodies": bodies, "springs": springs,
            "contacts": contacts, "ties": ties, "dt_target_factor": st.dt_target_factor, **extra}


class KneeModel:
    """A built knee: the solver :class:`~tiknee.solver.Model` plus what the scenario reads from it."""

    def __init__(self, km: KneeMesh, settings: KneeModelSettings | None = None):
        self.km = km
        self.settings = st = settings or KneeModelSettings()
        mesh = km.mesh
        missing = [p for p in ("femur", "femoral_cartilage", *TIBIA_PARTS, *LIGAMENTS) if p not in mesh.blocks]
        if missing:
            raise KeyError(f"knee mesh lacks parts {missing}; it has {sorted(mesh.blocks)}")
        self.model = Model.from_mesh(mesh, **model_inputs(km, st))
        self.knee_centre = km.geometry.knee_centre
        self._anchors = np.concatenate([mesh.part_nodes(p) for p in TIBIA_PARTS[2:]])  # the anchor rings' nodes
        self.tibia = self.model.body_names.index("tibia")
        self.femur = self.model.body_names.index("femur")
        self._femur_ref = np.asarray(self.model.bodies.rb_X.to_numpy()[self.femur], float)  # fixed: it stays there
        sets = mesh.node_sets
        self._lig_nodes = {name: sets[f"{name}_tibial_insertion"] for name in LIGAMENTS}
        self._horns = sets["meniscal_horns"]
        lm = km.landmarks
        self.femur_landmarks = FemurLandmarks(lm["medial_epicondyle"], lm["lateral_epicondyle"],
                                              lm["femoral_shaft_point"])
        self.tibia_landmarks = TibiaLandmarks(lm["medial_tibial_condyle"], lm["lateral_tibial_condyle"],
                                              lm["distal_posterior_tibia"])
        self.kinematics_reference = joint_kinematics(self.femur_landmarks, self.tibia_landmarks)

    # -- loads --------------------------------------------------------------------------------
    def control(self, axial_n: float, moment_nm: float, load_offset_ml: float = 0.0):
        """The Control of a state: axial load (N, compressive) and frontal moment (N m, varus > 0),
        with the ligaments' Table 4 moduli at that moment (:meth:`ligament_materials`).

        ``load_offset_ml`` (mm, medial > 0) moves the axial load's line off the knee centre: the
        tibia's reference node then carries the load and its moment about the centre,
        r x F with r = offset * medial axis (a medial offset is a varus moment of F * offset; the
        ligament moduli stay those of the applied ``moment_nm``, as the robot's moment sets them)."""
        for name, v in (("axial_n", axial_n), ("moment_nm", moment_nm), ("load_offset_ml", load_offset_ml)):
            if not np.isfinite(v):
                raise ValueError(f"KneeModel.control: {name} = {v!r} is not finite")
        force = axial_n * PROXIMAL_AXIS
        moment = varus_moment_vector(moment_nm * NM_TO_NMM) + np.cross(load_offset_ml * MEDIAL_AXIS, force)
        ctrl = self.model.control().set_body_load("tibia", force=force, moment=moment)
        ctrl.materials.update(self.ligament_materials(moment_nm))
        return ctrl

    def ligament_materials(self, moment_nm: float) -> dict:
        """The ligaments' materials at a moment (ligament part -> material): Table 4's moment-dependent
        moduli, or the untuned ones (``KneeModelSettings.tuned_ligaments``)."""
        return {name: self.settings.materials.ligament(name, moment_nm, self.settings.tuned_ligaments)
                for name in LIGAMENTS}

    # -- outputs ------------------------------------------------------------------------------
    def passes_info(self) -> dict:
        """The reported contact passes: slave nodes and areas, surface names, tibial flag, the
        solver pass and slave mask each is cut from, and, where that pass has a reverse pass,
        ``reverse_master``: the slaves' indices among its master nodes and whether each is one."""
        if getattr(self, "_passes", None) is None:
            passes = {p.name: p for p in self.model.contacts}
            mesh = self.km.mesh
            self._passes = {}
            for name, solver_pass, slaves, masters, tibial in OUTPUT_PASSES:
                if solver_pass not in passes:  # a reverse pass of a one-pass pair
                    continue
                p = passes[solver_pass]
                mask = np.isin(p.slave_nodes, np.concatenate([mesh.surfaces[n].nodes for n in slaves]))
                self._passes[name] = {"slave_nodes": p.slave_nodes[mask], "slave_area": p.slave_area[mask],
                                      "slave_surfaces": slaves, "master_surfaces": masters, "tibial": tibial,
                                      "pass": solver_pass, "mask": mask}
                rev = passes.get(solver_pass + ":reverse")
                if rev is not None:  # where the reported slaves sit among the reverse pass' masters
                    nodes = self._passes[name]["slave_nodes"]
                    idx = np.minimum(np.searchsorted(rev.master_nodes, nodes), len(rev.master_nodes) - 1)
                    self._passes[name]["reverse_master"] = (idx, rev.master_nodes[idx] == nodes)
        return self._passes

    def outputs(self, solver, result) -> dict:
        """Per-state outputs for the run file: contact, ligament and attachment forces, kinematics, balance."""
        f_int = solver.state.node_f.to_numpy()
        contact = {}
        total_tibial = np.zeros(3)
        for name, info in self.passes_info().items():
            res, mask = result.contact[info["pass"]], info["mask"]
            fn, gap = res["normal_force"][mask], res["gap"][mask]
            if info["tibial"]:
                total_tibial += res["force"][mask].sum(axis=0)  # fn n: the push on the tibial slaves
            if "reverse_master" in info:
                # the reverse pass pushes on the same nodes as its masters: its reactions join
                # the slaves' normal forces (frictionless, so a reaction is normal to the
                # meniscus; its magnitude is counted). Its own slaves are reported as a pass of
                # their own (OUTPUT_PASSES), not counted again.
                idx, found = info["reverse_master"]
                react = np.where(found[:, None], result.contact[info["pass"] + ":reverse"]["master_force"][idx], 0.0)
                fn = fn + np.linalg.norm(react, axis=1)
                if info["tibial"]:
                    total_tibial += react.sum(axis=0)
            contact[name] = {"fn": fn, "pressure": fn / info["slave_area"], "gap": gap}
        # the force a ligament exerts on the tibia is minus its internal force at the slaved insertion nodes
        lig = np.array([-f_int[self._lig_nodes[n]].sum(axis=0) for n in LIGAMENTS])
        attach = -f_int[self._horns].sum(axis=0)
        if self.model.springs.n:
            # every node of the anchor rings: with deformable bones the rings are elements tied to
            # the tibia, whose own forces cancel only over all their nodes (the spring ends alone
            # gave 35 N too much); with rigid bones only the spring ends carry force
            attach = attach - f_int[self._anchors].sum(axis=0)
        body = result.body
        # what the tissues exert on the fixed femur (its body residual), the moment taken about
        # the knee centre: the load path's check, as it must balance the load on the tibia
        res_f = np.asarray(body["residual"][self.femur], float)
        arm = self._femur_ref - self.knee_centre
        femur_load = np.concatenate([res_f[:3], res_f[3:] + np.cross(arm, res_f[:3])])
        R, u_ref = body["R"][self.tibia], body["u"][self.tibia]
        motion = rigid_motion(R, self.knee_centre, u_ref)
        kin = joint_kinematics(self.femur_landmarks, motion.landmarks(self.tibia_landmarks)).relative_to(
            self.kinematics_reference)
        return {"contact": contact, "ligament_force": lig, "attachment_force": attach,
                "tibial_contact_force": total_tibial, "kinematics": kin.as_array(),
                "spring_force": np.asarray(result.spring_force, float), "femur_load": femur_load}
