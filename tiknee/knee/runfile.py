"""The knee's extension of the run file (:mod:`tiknee.io.runfile` is the generic layout).

A knee run adds to the generic layout::

    /model                   attrs: knee_centre (3,), medial_axis (3,), anterior_axis (3,),
                             proximal_axis (3,) (unit vectors; reference frame, mm),
                             n_soft_hexahedra
    /model/contact/<pass>    attr tibial (bool: the slave nodes are tibial-cartilage nodes and
                             count toward the compartment forces)
    /model/ligaments         attr names = ("mcl", "lcl", "acl", "pcl")
    /states/<i>              attrs: moment_Nm (varus positive), axial_N; tol_force (sweeps);
                             prescribed_flexion_deg (passive flexion)
        ligament_force       (n_lig, 3) force each ligament exerts on the tibia, N
        kinematics           (6,) attr names = (flexion_deg, varus_deg, internal_rotation_deg,
                             medial_mm, anterior_mm, distraction_mm)
        attachment_force     (3,) meniscal horn + rim spring force on the tibia, N
        ligament_modulus     (n_lig,) the ligaments' Young's moduli at this state, MPa (sweeps)
        tibial_contact_force (3,) N, tibia_rotation (3,) rad and tibia_u (3,) mm of the tibia's
                             reference node, femur_load (6,): the force, N, and the moment about
                             the knee centre, N mm, that the tissues exert on the fixed femur

The post-processor (:mod:`tiknee.post`) reads these. This module imports neither Taichi nor the
solver.
"""

from __future__ import annotations

from ..io.runfile import MODEL_AXES

KNEE_MODEL_ATTRS = MODEL_AXES
"""Model attrs a knee run must carry (checked by the writer)."""

KNEE_STATE_ATTRS = ("moment_Nm", "axial_N")
"""State attrs a knee run must carry besides the generic ones (checked by the writer)."""
