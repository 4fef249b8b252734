"""Parametric left knee: every dimension a field with its source.

Frame (:mod:`tiknee.conventions`): the tibial frame of a LEFT knee, x medial, y anterior,
z proximal, origin on the tibial subchondral plateau midway between the compartments. The
tibial subchondral plateau is the plane z = 0; the knee centre is on the joint line above it.
The femur is placed at the paper's 20 degrees of flexion by rotating its proximal geometry
(shaft, femoral ligament insertions, epicondyles) about the flexion axis; the condyles are tori
about axes parallel to it through their sagittal centres, and the default flexion axis runs
midway between those (the medial centre is 3.5 mm higher than the lateral), so the articular
surfaces are those of a femur turned about its condyles.

Lever arms of the paper's own frontal statics (Mootanah et al. 2014, Figure 13, measured on
the specimen's MRI): plateau ends 40 mm medial and lateral of the knee centre, collateral
ligaments 45 mm from it, condylar contact about 20 mm from it. Values marked "typical" are
typical adult male values from the literature cited on the field, rounded; they are not the
specimen's, which are not published.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


def _positive(owner: str, **values: float) -> None:
    for k, v in values.items():
        if not (np.isfinite(v) and v > 0):
            raise ValueError(f"{owner}.{k} = {v!r}: expected a finite length > 0 mm")


@dataclass(frozen=True)
class Compartment:
    """One tibiofemoral compartment (medial or lateral); lengths in mm.

    Attributes
    ----------
    side : +1 medial, -1 lateral (the sign of x)
    centre_x : condylar contact distance from the knee centre (paper, Figure 13: about 20 mm)
    centre_y : antero-posterior position of the contact at 20 deg flexion (slightly posterior of
        the plateau centre; typical, Iwaki et al. 2000, J Bone Joint Surg Br 82:1189)
    plateau_a, plateau_b : semi-axes (medio-lateral, antero-posterior) of the tibial cartilage
        footprint; the medial plateau is longer antero-posteriorly than the lateral: 46 and 40 mm
        here (medial and lateral antero-posterior dimensions of the proximal tibia 47.1 and 42.9 mm,
        Liu et al. 2013, J Arthroplasty 28:778; 49.2 and 43.6 mm, Thai population, J Exp Orthop
        2021, doi:10.1186/s40634-021-00429-9), 30 mm wide each (the dry-bone plateaus measure 26-27 mm,
        Murlimanju et al., Ital J Anat Embryol, fupress.net article 20275)
    tibial_cartilage : thickness (typical 2-3 mm, Shepherd and Seedhom 1999, Ann Rheum Dis 58:27)
    tibial_radius : radius of the tibial articular dish, concave > 0 (typical: medial concave,
        lateral near flat, Hashemi et al. 2008, J Bone Joint Surg Am 90:2724, who found the lateral
        subchondral bone mostly flat in the articulation region; a large radius is near flat)
    condyle_frontal : frontal radius of the femoral articular surface (typical about 20-25 mm,
        Kurosawa et al. 1985, J Biomech 18:487)
    condyle_sagittal : sagittal radius of the distal-posterior condyle in the contact range at
        20 deg flexion (typical 30-40 mm distal, 20 mm posterior, Kurosawa et al. 1985; Iwaki 2000)
    femoral_cartilage : thickness (typical 2-2.5 mm, Shepherd and Seedhom 1999)
    meniscus_inner : inner rim of the meniscus, as a fraction of the footprint semi-axes (the
        menisci cover about 60 % of the plateau: Fukubayashi and Kurosawa 1980, Acta Orthop Scand 51:871)
    meniscus_gap : the open arc between the horns (deg), centred on the intercondylar side:
        C-shaped medial (wide), near O-shaped lateral (narrow) (typical, Fox et al. 2012, Sports Health 4:340)
    """

    side: int
    centre_x: float = 20.0
    centre_y: float = -2.0
    plateau_a: float = 15.0
    plateau_b: float = 22.0
    tibial_cartilage: float = 2.5
    tibial_radius: float = 80.0
    condyle_frontal: float = 22.0
    condyle_sagittal: float = 34.0
    femoral_cartilage: float = 2.2
    meniscus_inner: float = 0.6
    meniscus_gap: float = 70.0

    def __post_init__(self) -> None:
        owner = "Compartment(side=%r)" % self.side
        if self.side not in (1, -1):
            raise ValueError(f"{owner}.side: expected +1 (medial) or -1 (lateral)")
        _positive(owner, centre_x=self.centre_x, plateau_a=self.plateau_a, plateau_b=self.plateau_b,
                  tibial_cartilage=self.tibial_cartilage, tibial_radius=self.tibial_radius,
                  condyle_frontal=self.condyle_frontal, condyle_sagittal=self.condyle_sagittal,
                  femoral_cartilage=self.femoral_cartilage)
        if not self.condyle_frontal < self.tibial_radius or not self.condyle_sagittal < self.tibial_radius:
            raise ValueError(f"{owner}: the condyle radii ({self.condyle_frontal}, {self.condyle_sagittal} mm) must be "
                             f"below the tibial dish radius {self.tibial_radius} mm, or the surfaces touch at more "
                             "than one point")
        if not 0.3 <= self.meniscus_inner < 0.9:
            raise ValueError(f"{owner}.meniscus_inner = {self.meniscus_inner}: expected a fraction in [0.3, 0.9)")
        if not 5.0 <= self.meniscus_gap <= 150.0:
            raise ValueError(f"{owner}.meniscus_gap = {self.meniscus_gap}: expected 5..150 deg")
        if self.plateau_a + 2.0 >= self.condyle_frontal:
            raise ValueError(f"{owner}: plateau_a + 2 mm must stay below the frontal condyle radius")

    @property
    def cx(self) -> float:
        """x of the compartment centre (mm)."""
        return self.side * self.centre_x

    def tibial_top(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """z (mm) of the tibial articular surface (the dish)."""
        return self.tibial_cartilage + ((x - self.cx) ** 2 + (y - self.centre_y) ** 2) / (2.0 * self.tibial_radius)

    @property
    def axis_z(self) -> float:
        """Height of the condyle's sagittal centre: its lowest point touches the tibial surface."""
        return self.tibial_cartilage + self.condyle_sagittal

    def condyle_bottom(self, x: np.ndarray, y: np.ndarray, offset: float = 0.0) -> np.ndarray:
        """z (mm) of the lower femoral articular surface (torus), moved inwards by ``offset``."""
        rf = self.condyle_frontal - offset
        rho = (self.condyle_sagittal - self.condyle_frontal) + np.sqrt(np.maximum(rf ** 2 - (x - self.cx) ** 2, 0.0))
        return self.axis_z - np.sqrt(np.maximum(rho ** 2 - (y - self.centre_y) ** 2, 0.0))

    def condyle_point(self, phi: np.ndarray, psi: np.ndarray, r: np.ndarray) -> np.ndarray:
        """Torus point at sagittal angle phi (0 down, > 0 anterior), frontal angle psi (> 0 +x), tube radius r."""
        big = self.condyle_sagittal - self.condyle_frontal
        c, s = np.cos(phi), np.sin(phi)
        x = self.cx + r * np.sin(psi)
        y = self.centre_y + (big + r * np.cos(psi)) * s
        z = self.axis_z - (big + r * np.cos(psi)) * c
        return np.stack([x, y, z], axis=-1)


@dataclass(frozen=True)
class Ligament:
    """A ligament as a solid bundle of rectangular section between two insertion centres (mm).

    ``femoral`` is given in the femur's frame at full extension and moved with the femur to the
    flexion angle; ``tibial`` is in the tibial frame. ``width_dir`` orients the section's width.
    The defaults and their sources are in :func:`_default_ligaments`: insertions after Girgis et
    al. 1975 (cruciates) and the paper's 45 mm lever arms (collaterals), sections after Harner et
    al. 1995, LaPrade et al. 2007 and Meister et al. 2000.
    """

    name: str
    femoral: tuple[float, float, float]
    tibial: tuple[float, float, float]
    width: float
    thickness: float
    width_dir: tuple[float, float, float] = (0.0, 1.0, 0.0)
    on_fibula: bool = False

    def __post_init__(self) -> None:
        _positive(f"Ligament({self.name!r})", width=self.width, thickness=self.thickness)
        if np.linalg.norm(np.subtract(self.femoral, self.tibial)) < 5.0:
            raise ValueError(f"Ligament({self.name!r}): insertions closer than 5 mm")


def _default_ligaments() -> tuple[Ligament, ...]:
    # Insertions: collaterals on the paper's 45 mm lever arms (Figure 13); cruciates in the notch
    # (tibial insertions: typical positions, Girgis et al. 1975, Clin Orthop 106:216). Sections: ACL
    # about 45 mm^2, PCL about 60 mm^2 (Harner et al. 1995, Arthroscopy 11:526), superficial MCL
    # about 10 mm wide (LaPrade et al. 2007, J Bone Joint Surg Am 89:2000), LCL about 4-5 mm across
    # (Meister et al. 2000, Am J Sports Med 28:869).
    # Femoral insertions are placed for their function in flexion, relative to the model's flexion
    # axis (the condyles' sagittal centre, 34.75 mm above the plateau for the default condyles):
    # the collaterals' origins are the epicondyles on that axis, so a rigid flexion about it keeps
    # them isometric (the collaterals' middle fibres change length least in flexion: in vivo lunge,
    # PMC4368498); the cruciates' centres lie 6-7 mm from it, so that from 0 to 65 deg the ACL
    # shortens and the PCL lengthens by about 12-15 % (the directions measured: the ACL is longest
    # near extension, e.g. doi:10.1186/s12891-020-03560-3; the PCL's anterolateral fibres lengthen
    # in passive flexion, Hosseini Nasab et al. 2016, PLoS ONE 11:e0167106); the rule is tested in
    # tests/test_knee.py. Lengths at 20 deg: ACL 33.8, PCL 46.9, MCL 83.1, LCL 62.9 mm (Girgis
    # et al. 1975 measured both cruciates about 38 mm long). The PCL here is longer than a knee's:
    # the model's tibia has no posterior intercondylar slope, so the PCL's tibial insertion sits
    # 6 mm below the plateau on the posterior face, and its femoral centre is placed for the
    # lengthening in flexion above. The collaterals' lengths follow from the paper's 45 mm lever
    # arms and the insertion heights.
    return (
        Ligament("mcl", femoral=(45.0, -2.0, 34.75), tibial=(44.5, 6.0, -48.0), width=10.0, thickness=2.5),
        Ligament("lcl", femoral=(-45.0, -2.0, 34.75), tibial=(-45.5, -14.0, -27.0), width=4.5, thickness=4.5,
                 on_fibula=True),
        Ligament("acl", femoral=(-7.0, -6.8, 30.4), tibial=(3.0, 10.0, 0.5), width=7.5, thickness=6.0,
                 width_dir=(1.0, 0.0, 0.0)),
        Ligament("pcl", femoral=(7.0, 2.0, 29.6), tibial=(0.0, -24.0, -6.0), width=10.0, thickness=6.0,
                 width_dir=(1.0, 0.0, 0.0)),
    )


@dataclass(frozen=True)
class KneeGeometry:
    """The parametric left knee (mm, degrees).

    Attributes
    ----------
    medial, lateral : the compartments
    plateau_half_width : tibial plateau ends, medial and lateral of the knee centre (paper, Fig. 13: 40 mm)
    plateau_ap : antero-posterior depth of the proximal tibia. Measured at the resection level
        of knee arthroplasty, 46-47 mm (Kwak D.S. et al. 2007, The Knee 14:295: 47.3 mm; males
        46.9 mm, J Orthop Surg Res 2021, doi:10.1186/s13018-021-02708-8); 52 mm here, so that the
        block surrounds the 46 mm medial cartilage footprint with a margin
    proximal_tibia_height : height of the wide proximal (metaphyseal) block below the plateau; a
        modelling choice, not a measurement: it carries no contact, and only deformable bones feel it
    truncation : bones truncated this far from the joint (paper: 15 cm)
    shaft_width : tibial and femoral shaft width; a modelling choice of the order of a shaft's
        diameter (25-30 mm), not from a source: bones are rigid by default, and with deformable
        bones it sets the shaft's bending stiffness
    fibula_width : fibular section; a modelling choice like ``shaft_width`` (the fibula only
        carries the LCL's insertion)
    flexion_deg : the femur's flexion relative to the tibia (paper: 20 deg)
    flexion_axis_z : height of the flexion (transepicondylar) axis above the plateau; None (the
        default) puts it through the condyles' sagittal centres (the mean of the two compartments'
        ``axis_z``), about which the tibia turns while it keeps contact with both condyles
    epicondyle_half_width : epicondyles medial and lateral of the centre (the collateral origins, 45 mm)
    meniscus_rim_spring : stiffness (N/mm) of the rim attachment of EACH meniscus in all, shared by its
        rim nodes (tension-only). The paper gives no value. 100 N/mm is an assumption of the order of
        one capsular bundle of knee models (e.g. 1000 N/mm for each of two medial capsule bundles in
        FE knee models such as that of Kamiya et al. 2022, J Exp Orthop 9:57, Table 2) scaled down for
        the thin coronary attachment; it is a parameter.
    rim_spring_length : distance from the meniscus rim to its anchor ring on the tibia (a
        modelling choice: the springs' stiffness, not their length, sets the restraint)
    femoral_cartilage_extra_posterior_deg : extends the femoral cartilage posteriorly over the
        condyles by this angle, for motions that roll the contact back (passive flexion); a
        modelling option, not anatomy
    ligaments : the four ligaments
    """

    medial: Compartment = field(default_factory=lambda: Compartment(side=1, plateau_b=23.0, tibial_cartilage=2.5,
                                                                     tibial_radius=80.0, meniscus_gap=70.0))
    lateral: Compartment = field(default_factory=lambda: Compartment(side=-1, plateau_b=20.0, tibial_cartilage=3.0,
                                                                      tibial_radius=150.0, condyle_sagittal=30.0,
                                                                      meniscus_gap=30.0))
    plateau_half_width: float = 40.0
    plateau_ap: float = 52.0
    proximal_tibia_height: float = 50.0
    truncation: float = 150.0
    shaft_width: float = 28.0
    fibula_width: float = 12.0
    flexion_deg: float = 20.0
    flexion_axis_z: float | None = None
    epicondyle_half_width: float = 45.0
    meniscus_rim_spring: float = 100.0
    rim_spring_length: float = 2.0
    femoral_cartilage_extra_posterior_deg: float = 0.0
    ligaments: tuple[Ligament, ...] = field(default_factory=_default_ligaments)

    def __post_init__(self) -> None:
        _positive("KneeGeometry", plateau_half_width=self.plateau_half_width, plateau_ap=self.plateau_ap,
                  truncation=self.truncation, shaft_width=self.shaft_width, fibula_width=self.fibula_width,
                  rim_spring_length=self.rim_spring_length, proximal_tibia_height=self.proximal_tibia_height)
        if self.medial.side != 1 or self.lateral.side != -1:
            raise ValueError("KneeGeometry: medial needs side=+1 and lateral side=-1")
        if self.flexion_axis_z is not None and not np.isfinite(self.flexion_axis_z):
            raise ValueError(f"KneeGeometry.flexion_axis_z = {self.flexion_axis_z!r}: expected a finite height (mm) "
                             "or None")
        if not 0.0 <= self.flexion_deg <= 120.0:
            raise ValueError(f"KneeGeometry.flexion_deg = {self.flexion_deg}: expected 0..120")
        for c in (self.medial, self.lateral):
            if c.centre_x + c.plateau_a > self.plateau_half_width:
                raise ValueError(f"KneeGeometry: the {('lateral', 'medial')[c.side > 0]} cartilage footprint "
                                 f"reaches past the plateau end ({self.plateau_half_width} mm)")
        if self.meniscus_rim_spring < 0:
            raise ValueError("KneeGeometry.meniscus_rim_spring must be >= 0 N/mm")
        names = [lig.name for lig in self.ligaments]
        if len(set(names)) != len(names):
            raise ValueError(f"KneeGeometry.ligaments: duplicate names {names}")

    @property
    def compartments(self) -> tuple[Compartment, Compartment]:
        return (self.medial, self.lateral)

    @property
    def knee_centre(self) -> np.ndarray:
        """(3,) mm: midway between the compartments, on the mean tibial articular level."""
        z = 0.5 * (self.medial.tibial_cartilage + self.lateral.tibial_cartilage)
        return np.array([0.0, 0.5 * (self.medial.centre_y + self.lateral.centre_y), z])

    @property
    def flexion_axis_point(self) -> np.ndarray:
        """(3,) mm: where the flexion axis (along x) crosses the sagittal plane x = 0."""
        z = self.flexion_axis_z
        if z is None:
            z = 0.5 * (self.medial.axis_z + self.lateral.axis_z)
        return np.array([0.0, self.knee_centre[1], z])

    def femur_rotation(self) -> np.ndarray:
        """(3, 3) rotation of the femur from full extension to the flexion angle, about +x.

        With the tibia fixed, flexing the knee tilts the femoral shaft posteriorly: R_x(+angle)
        takes the proximal direction (0, 0, 1) to (0, -sin, cos).
        """
        a = np.radians(self.flexion_deg)
        return np.array([[1.0, 0.0, 0.0], [0.0, np.cos(a), -np.sin(a)], [0.0, np.sin(a), np.cos(a)]])

    def femur_point(self, p_extension) -> np.ndarray:
        """A femoral point given at full extension, at the model's flexion angle."""
        c = self.flexion_axis_point
        return c + (np.asarray(p_extension, float) - c) @ self.femur_rotation().T

    def landmarks(self) -> dict[str, np.ndarray]:
        """Grood-Suntay landmarks in the reference pose (mm)."""
        e = self.epicondyle_half_width
        c = self.flexion_axis_point
        return {
            "medial_epicondyle": c + np.array([e, 0.0, 0.0]),
            "lateral_epicondyle": c + np.array([-e, 0.0, 0.0]),
            "femoral_shaft_point": self.femur_point(c + np.array([0.0, 0.0, self.truncation - c[2]])),
            "medial_tibial_condyle": np.array([self.medial.cx, self.medial.centre_y, 0.0]),
            "lateral_tibial_condyle": np.array([self.lateral.cx, self.lateral.centre_y, 0.0]),
            "distal_posterior_tibia": np.array([0.0, -0.5 * self.shaft_width, -self.truncation]),
        }
